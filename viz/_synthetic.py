"""A synthetic trial and traces shaped like nav's, for viz's tests and benchmark.

Not a simulator (that is ``sim``): a smooth track off Haneda with turns, the
streams viz reads, and two methods whose errors grow after the outage, with the
kinds of intermediates nav hands over (states with ``_sd`` siblings, K-column
series with labels, boolean rejection flags, events). Seeded, deterministic.
"""

from __future__ import annotations

import numpy as np

from nav.dataset import Annotation, Stream, Trial
from nav.trace import Trace

T0_NS = 1_750_000_000_000_000_000  # 2025-06-15T15:06:40Z
_R_EARTH = 6_378_137.0


def _track(t_s: np.ndarray, outage_at_s: float):
    """Heading with turns (rad), speed (m/s), north/east (m) of a vessel at about 9 kn."""
    yaw_rate = np.zeros_like(t_s)
    # turns of 90..360 deg, 2 deg/s, some before the outage (alignment), most after
    turns = [(0.3, 90), (0.6, -180), (1.2, 360), (1.6, -90), (2.1, 180), (2.6, -270), (3.1, 90)]
    scale = max(t_s[-1], 1.0) / 3.6
    for frac, deg in turns:
        start = frac * 1000.0 * scale
        dur = abs(deg) / 2.0
        yaw_rate[(t_s >= start) & (t_s < start + dur)] = np.sign(deg) * np.deg2rad(2.0)
    dt = np.diff(t_s, prepend=t_s[0])
    yaw = np.deg2rad(30.0) + np.cumsum(yaw_rate * dt)
    speed = 4.6 + 0.2 * np.sin(2 * np.pi * t_s / 600.0)
    north = np.cumsum(speed * np.cos(yaw) * dt)
    east = np.cumsum(speed * np.sin(yaw) * dt)
    return yaw, yaw_rate, speed, north, east


def _latlon(north, east, lat0=np.deg2rad(35.55), lon0=np.deg2rad(139.80)):
    return lat0 + north / _R_EARTH, lon0 + east / (_R_EARTH * np.cos(lat0))


def synthetic_run(duration_s: float = 900.0, outage_at_s: float | None = None, seed: int = 0,
                  imu_hz: float = 100.0):
    """(trial, traces, summary) with the shapes nav.replay returns."""
    rng = np.random.default_rng(seed)
    outage_at_s = duration_s / 6.0 if outage_at_s is None else outage_at_s
    outage_ns = T0_NS + int(outage_at_s * 1e9)

    def times(hz):
        n = int(duration_s * hz)
        t_ns = T0_NS + (np.arange(n) * (1e9 / hz)).astype(np.int64)
        return t_ns, (t_ns - T0_NS) / 1e9

    # truth at the IMU rate
    t_ns, t_s = times(imu_hz)
    yaw, yaw_rate, speed, north, east = _track(t_s, outage_at_s)
    lat, lon = _latlon(north, east)
    roll = np.deg2rad(3.0) * np.sin(2 * np.pi * t_s / 8.0)
    pitch = np.deg2rad(1.0) * np.sin(2 * np.pi * t_s / 6.0)
    half = 0.5 * np.column_stack([roll, pitch, yaw])
    cr, cp, cy = np.cos(half).T
    sr, sp, sy = np.sin(half).T
    q_nb_wxyz = np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                                 cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
    v_n = np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros_like(speed)])
    truth = Stream(t_ns=t_ns, lat_rad=lat, lon_rad=lon, height_m=np.zeros_like(lat), q_nb_wxyz=q_nb_wxyz,
                   roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, v_n=v_n,
                   sideslip_rad=np.deg2rad(7.0) * yaw_rate / np.deg2rad(2.0))

    def at(hz):
        tt_ns, tt_s = times(hz)
        idx = np.minimum(np.searchsorted(t_ns, tt_ns), len(t_ns) - 1)
        return tt_ns, tt_s, idx

    g_ns, _, gi = at(5.0)
    gnss_fix = Stream(t_ns=g_ns, lat_rad=lat[gi] + rng.normal(0, 0.02 / _R_EARTH, gi.size),
                      lon_rad=lon[gi] + rng.normal(0, 0.02 / _R_EARTH, gi.size),
                      height_m=np.zeros(gi.size), quality=np.full(gi.size, 4))
    gnss_vel = Stream(t_ns=g_ns, v_n=v_n[gi] + rng.normal(0, 0.01, (gi.size, 3)),
                      speed_mps=speed[gi] + rng.normal(0, 0.01, gi.size), course_rad=yaw[gi])
    h_ns, _, hi = at(10.0)
    heading = Stream(t_ns=h_ns, heading_rad=np.mod(yaw[hi] + np.deg2rad(0.2) + rng.normal(0, np.deg2rad(0.1), hi.size),
                                                   2 * np.pi),
                     rot_rad_s=yaw_rate[hi], valid=np.ones(hi.size, bool))
    attitude_ref = Stream(t_ns=h_ns, roll_rad=roll[hi] + rng.normal(0, np.deg2rad(0.05), hi.size),
                          pitch_rad=pitch[hi] + rng.normal(0, np.deg2rad(0.05), hi.size))
    d_ns, d_s, di = at(1.0)
    v_b = np.column_stack([speed[di], np.zeros(di.size), np.zeros(di.size)])
    v_d = v_b + rng.normal(0, 0.11, (di.size, 3))
    v_d[rng.random(di.size) < 0.01, 0] += 0.8
    lock = np.ones(di.size, bool)
    lock[(d_s > 0.7 * duration_s) & (d_s < 0.72 * duration_s)] = False
    dvl = Stream(t_ns=d_ns, v_d=v_d, bottom_lock=lock, depth_m=np.full(di.size, 30.0))
    streams = {"truth": truth, "gnss_fix": gnss_fix, "gnss_vel": gnss_vel, "heading": heading,
               "attitude_ref": attitude_ref, "dvl": dvl, "imu": Stream(t_ns=np.zeros(0, np.int64))}
    info = {"scenario": "synthetic", "seed": seed, "vessel": {"name": "synthetic", "length_m": 50.0},
            "mounting": {"imu": {"lever_arm_m": [0.0, 0.0, 0.0], "misalignment_deg": [0.0, 0.0, 0.0]},
                         "dvl": {"lever_arm_m": [18.0, 0.0, 3.0], "misalignment_deg": [0.0, 0.0, 2.6]},
                         "gnss": {"lever_arm_m": [-5.0, 0.0, -12.0], "misalignment_deg": [0.0, 0.0, 0.0]}}}
    trial = Trial(streams=streams, info=info, path="synthetic.mcap",
                  annotations=[Annotation(outage_ns, outage_ns, "gnss-outage-start", "GNSS outage starts")])

    traces = {"method1": _method1(t_ns, t_s, outage_ns, yaw, yaw_rate, speed, north, east, d_ns, rng),
              "method2": _method2(t_ns, t_s, outage_ns, roll, pitch, yaw, speed, north, east, d_ns, rng)}
    methods = {}
    for name, tr in traces.items():
        h = tr["error/horizontal_m"].values
        methods[name] = {"max_horizontal_error_m": float(np.max(h)), "final_horizontal_error_m": float(h[-1]),
                         "p95_horizontal_error_m": float(np.percentile(h, 95)),
                         "final_north_error_m": float(tr["error/north_m"].values[-1]),
                         "final_east_error_m": float(tr["error/east_m"].values[-1]),
                         "max_heading_error_deg": float(np.rad2deg(np.max(np.abs(tr["error/heading_rad"].values)))),
                         "speed_error_sd_mps": 0.09 if name == "method1" else 0.05,
                         "dvl_speed_error_sd_mps": 0.11, "outage_s": duration_s - outage_at_s, "runtime_s": 0.1}
        tr.summary.update(methods[name])
    summary = {"dataset": trial.path, "outage_start_ns": outage_ns, "outage_s": duration_s - outage_at_s,
               "reference": "truth", "methods": methods}
    return trial, traces, summary


def _errors(tr: Trace, t_ns, t_s, outage_ns, north, east, en, ee, eh):
    out = t_ns >= outage_ns
    lat, lon = _latlon(north[out] + en[out], east[out] + ee[out])
    tr.add("solution/lat_rad", t_ns[out], lat, "rad")
    tr.add("solution/lon_rad", t_ns[out], lon, "rad")
    tr.add("error/north_m", t_ns[out], en[out], "m", role="error")
    tr.add("error/east_m", t_ns[out], ee[out], "m", role="error")
    tr.add("error/horizontal_m", t_ns[out], np.hypot(en[out], ee[out]), "m", role="error")
    tr.add("error/heading_rad", t_ns[out], eh[out], "rad", role="error")
    tr.event(outage_ns, "outage-start", "GNSS outage starts: dead reckoning from here")


def _method1(t_ns, t_s, outage_ns, yaw, yaw_rate, speed, north, east, d_ns, rng) -> Trace:
    tr = Trace("method1")
    tau = np.clip((t_ns - outage_ns) / 1e9, 0, None)
    eh = np.deg2rad(0.5) * np.sin(tau / 900.0) + np.deg2rad(0.002) * tau / 60
    en, ee = 0.25 * tau * np.sin(tau / 500.0) ** 2, -0.15 * tau * np.sin(tau / 700.0)
    _errors(tr, t_ns, t_s, outage_ns, north, east, en, ee, eh)
    out = t_ns >= outage_ns
    tr.add("solution/heading_rad", t_ns[out], np.mod(yaw[out] + eh[out], 2 * np.pi), "rad")
    tr.add("solution/speed_mps", t_ns[out], speed[out] + rng.normal(0, 0.09, out.sum()), "m/s")
    k = slice(None, None, 20)  # direction KF at 5 Hz
    tr.add("direction_kf/heading", t_ns[k], yaw[k], "rad")
    tr.add("direction_kf/heading_sd", t_ns[k], np.full(t_ns[k].size, np.deg2rad(0.3)), "rad", role="sd",
           of="direction_kf/heading")
    tr.add("direction_kf/bias", t_ns[k], np.deg2rad(0.01) + np.deg2rad(0.001) * np.sin(t_s[k] / 300), "rad/s",
           panel="bias")
    tr.add("direction_kf/bias_sd", t_ns[k], np.deg2rad(0.0005) * np.exp(-t_s[k] / 200) + np.deg2rad(1e-4), "rad/s",
           role="sd", of="direction_kf/bias")
    win = t_ns[::6000][1:]
    tr.add("dzupt/bias", win, np.deg2rad(0.01) + rng.normal(0, np.deg2rad(5e-4), win.size), "rad/s",
           of="direction_kf/bias", panel="bias")
    for t in win[win > outage_ns]:
        tr.event(int(t), "dzupt", "DZUPT: yaw-rate bias updated from the last 60 s")
    tr.add("slip/angle", t_ns, np.deg2rad(7.0) * yaw_rate / np.deg2rad(2.0), "rad")
    dv = d_ns
    state = np.column_stack([np.interp(dv, t_ns, speed), np.zeros(dv.size), np.zeros(dv.size), np.zeros(dv.size)])
    tr.add("speed_kf/state", dv, state, "m/s", labels=("vx", "vy", "ax", "ay"))
    tr.add("speed_kf/state_sd", dv, np.tile([0.05, 0.05, 0.02, 0.02], (dv.size, 1)), "m/s", labels=("vx", "vy", "ax", "ay"),
           role="sd", of="speed_kf/state")
    tr.add("speed_kf/innovation", dv, rng.normal(0, 0.11, (dv.size, 2)), "m/s", labels=("vx", "vy"))
    return tr


def _method2(t_ns, t_s, outage_ns, roll, pitch, yaw, speed, north, east, d_ns, rng) -> Trace:
    tr = Trace("method2")
    tau = np.clip((t_ns - outage_ns) / 1e9, 0, None)
    eh = np.deg2rad(0.3) * np.sin(tau / 1200.0)
    en, ee = 0.12 * tau * np.sin(tau / 600.0), 0.1 * tau * np.sin(tau / 900.0) ** 2
    _errors(tr, t_ns, t_s, outage_ns, north, east, en, ee, eh)
    out = t_ns >= outage_ns
    tr.add("solution/heading_rad", t_ns[out], np.mod(yaw[out] + eh[out], 2 * np.pi), "rad")
    tr.add("solution/roll_rad", t_ns[out], roll[out] + np.deg2rad(0.1), "rad")
    tr.add("solution/pitch_rad", t_ns[out], pitch[out] - np.deg2rad(0.05), "rad")
    tr.add("solution/speed_mps", t_ns[out], speed[out] + rng.normal(0, 0.05, out.sum()), "m/s")
    k = slice(None, None, 100)  # filter output at 1 Hz
    n = t_ns[k].size
    bg = np.deg2rad(0.01) + np.deg2rad(0.002) * np.sin(np.outer(t_s[k] / 400, [1, 2, 3]))
    tr.add("bias/gyro", t_ns[k], bg, "rad/s", labels=("x", "y", "z"), panel="bias")
    tr.add("bias/gyro_sd", t_ns[k], np.full((n, 3), np.deg2rad(0.001)), "rad/s", labels=("x", "y", "z"), role="sd",
           of="bias/gyro")
    tr.add("bias/accel", t_ns[k], np.full((n, 3), 0.002), "m/s^2", labels=("x", "y", "z"), panel="bias")
    tr.add("bias/accel_sd", t_ns[k], np.full((n, 3), 0.0005), "m/s^2", labels=("x", "y", "z"), role="sd",
           of="bias/accel")
    labels = ("att_n", "att_e", "att_d", "vel_n", "vel_e", "vel_d")
    tr.add("covariance/diag", t_ns[k], np.abs(rng.normal(1e-3, 1e-4, (n, 6))) * (1 + t_s[k, None] / 600), "",
           labels=labels)
    tr.add("dvl/innovation", d_ns, rng.normal(0, 0.11, (d_ns.size, 3)), "m/s", labels=("x", "y", "z"))
    nis = rng.chisquare(3, d_ns.size)
    nis[::97] += 30
    rejected = nis > 16.27
    tr.add("dvl/nis", d_ns, nis, "", role="statistic", bounds=(0.216, 9.348))  # chi-square 3, 2.5/97.5 %
    tr.add("dvl/rejected", d_ns, rejected, "", role="marker", of="dvl/nis")
    for t in d_ns[rejected]:
        tr.event(int(t), "dvl-rejected", "DVL update rejected by the chi-square gate", "warning")
    tr.add("consistency/nees", t_ns[k], rng.chisquare(9, n), "", role="statistic", bounds=(2.70, 19.02))
    return tr
