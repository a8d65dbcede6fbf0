"""Method 1, heading: the direction filter on the GNSS leg (Eq. 1-11), the alignment at the outage, DZUPT integration (Eq. 12-14). See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np
from numba import njit

from nav import direction_kf, dzupt
from nav.complementary import _step as _complementary_step
from nav.dvl_mount import rate_at
from nav.earth import wrap_pi
from nav.method1.config import DEG
from nav.method1.state import State, _step_fill
from nav.mounting import device_mounting


def _yaw_rate(r: State, t_ns: np.ndarray, omega_b: np.ndarray, f_b: np.ndarray) -> np.ndarray:
    """The rate of the heading at IMU samples, rad/s: the body z rate (``yaw_rate="body_z"``, the paper's),
    or the Euler yaw rate ``(omega_y sin(roll) + omega_z cos(roll)) / cos(pitch)`` (Groves Eq. 2.58,
    ``"euler"``, the default).

    A vehicle that pitches turns its heading with its y gyro too: an AUV with 4 deg of pitch and 2 deg of roll
    integrates the body z rate into 6 deg of heading error in 200 s on a FOG (A-KIT section 7) where the Euler
    rate gives 0.4. Roll and pitch come from a complementary filter on the IMU alone at its own rate
    (:mod:`nav.complementary`, gain ``complementary_gain`` per 1/100 s, a 10 s time constant, resumed over the
    blocks); its levelling is not corrected for the vehicle's acceleration (that needs the DVL, which lags): a
    ship's 0.2 m/s^2 in a turn tilts it 1.2 deg, which changes the Euler rate by ``omega_y`` times 2 %.
    """
    omega_b = np.ascontiguousarray(omega_b, float)
    if r.cfg["yaw_rate"] == "body_z" or not len(t_ns):
        return omega_b[:, 2].copy()
    f_b = np.ascontiguousarray(f_b, float)
    t_s = (np.asarray(t_ns, np.int64) - r.yr_t0) * 1e-9
    if r.yr_rp is None:
        m = max(1, min(len(f_b), round(r.imu_rate)))
        fm = f_b[:m].mean(axis=0)
        r.yr_rp = np.array([np.arctan2(-fm[1], -fm[2]), np.arctan2(fm[0], np.hypot(fm[1], fm[2]))])
        r.yr_t_prev = float(t_s[0])
    gain = 1.0 - (1.0 - float(r.cfg["complementary_gain"])) ** (100.0 / r.imu_rate)
    out = np.empty(len(t_s))
    st = np.array([r.yr_rp[0], r.yr_rp[1], r.yr_t_prev])
    _euler_yaw_rate(t_s, omega_b, f_b, gain, st, out)
    r.yr_rp, r.yr_t_prev = st[:2].copy(), float(st[2])
    return out


@njit(cache=True, nogil=True)
def _euler_yaw_rate(t_s, omega_b, f_b, gain, st, out):
    """:func:`_yaw_rate`'s loop: the complementary filter's sample (:func:`nav.complementary._step`, no
    acceleration correction) and the Euler yaw rate with its roll and pitch; ``st`` [roll, pitch, last time]
    carried in and out in place."""
    roll, pitch, t_prev = st[0], st[1], st[2]
    for i in range(t_s.shape[0]):
        p, q, r = omega_b[i, 0], omega_b[i, 1], omega_b[i, 2]
        roll, pitch = _complementary_step(roll, pitch, p, q, r, f_b[i, 0], f_b[i, 1], f_b[i, 2], 0.0, 0.0, 0.0,
                                          t_s[i] - t_prev, gain)
        t_prev = t_s[i]
        out[i] = (q * np.sin(roll) + r * np.cos(roll)) / np.cos(pitch)     # Groves Eq. 2.58, the yaw row
    st[0], st[1], st[2] = roll, pitch, t_prev


def _direction_stage(r: State, imu_t: np.ndarray, omega_b: np.ndarray, yaw_rate: np.ndarray) -> None:
    """1. The direction filter on the GNSS leg (Eq. 1-11; ``imu_t`` (M,), ``omega_b`` (M, 3) the IMU before the
    outage, ``yaw_rate`` (M,) the heading's rate, :func:`_yaw_rate`) and the yaw-rate bias at the outage."""
    cfg, trace, outage_start_ns = r.cfg, r.trace, r.outage_start_ns
    course, speed_g = _gnss_velocity_at_reference(r.trial, r.gvel, imu_t, omega_b, cfg)
    init_bias = cfg["initial_bias_rad_s"]
    r.g_course, r.g_speed = course, speed_g
    d = direction_kf.run_direction_kf(r.gvel.t_ns, course, speed_g, imu_t, yaw_rate, cfg,
                                      bias_init_rad_s=np.nan if init_bias is None else float(init_bias))
    bias0 = d.bias0_rad_s
    if not np.isfinite(bias0):
        bias0 = 0.0 if init_bias is None else float(init_bias)
        trace.event(outage_start_ns, "direction-kf",
                    "no straight, steady minute before the outage (both gate conditions): yaw-rate bias "
                    f"not estimated, {bias0 / DEG:.4f} deg/s used", "warning")
    else:
        age = (outage_start_ns - d.last_gated_ns) * 1e-9
        trace.event(d.last_gated_ns, "direction-kf",
                    f"last gated minute before the outage ({age:.0f} s before): yaw-rate bias {bias0 / DEG:.4f} deg/s")
    # bias in use over the whole trial: the direction stage's before the outage (DZUPT after, below)
    bias_pre = np.where(np.isfinite(d.bias_rad_s), d.bias_rad_s, bias0)
    r.d, r.bias0 = d, bias0
    r.bias_imu_pre = _step_fill(d.t_ns, bias_pre, imu_t, before=bias_pre[0])


def _gnss_velocity_at_reference(trial, gvel, imu_t, omega_b, cfg):
    """Course and speed over ground of the reference point from the GNSS velocity at the antenna.

    The antenna on a mast sways with the roll: 1.3 deg/s of roll rate at 9 m
    is 0.2 m/s sideways, 2-3 deg of course at 9 kn, more than the 1 deg gate.
    So the lever-arm velocity is removed, ``v_imu_n = v_ant_n - C_nb (omega_b x r)``,
    with the gyro rate of the moment and ``C_nb`` from the course itself (a
    level ship; the heading-course difference of a degree changes a 0.2 m/s
    correction by 4 mm/s).
    """
    v_n = np.asarray(gvel["v_n"], dtype=float)[:, :2].copy()
    course = np.asarray(gvel["course_rad"], dtype=float)
    speed = np.asarray(gvel["speed_mps"], dtype=float)
    bad = ~np.all(np.isfinite(v_n), axis=1)
    if bad.any():  # a receiver that sends only speed and course
        v_n[bad] = np.column_stack([speed[bad] * np.cos(course[bad]), speed[bad] * np.sin(course[bad])])
    r_ant = device_mounting(trial, cfg["gnss_device"]).lever_arm_b
    if np.any(r_ant):
        w = rate_at(imu_t, omega_b, gvel.t_ns, window_ns=20_000_000)
        wxr = np.cross(w, r_ant)
        psi = np.arctan2(v_n[:, 1], v_n[:, 0])
        c, s_ = np.cos(psi), np.sin(psi)
        v_n = v_n - np.column_stack([c * wxr[:, 0] - s_ * wxr[:, 1], s_ * wxr[:, 0] + c * wxr[:, 1]])
    return np.arctan2(v_n[:, 1], v_n[:, 0]), np.hypot(v_n[:, 0], v_n[:, 1])


def _alignment(r: State) -> None:
    """3. Heading at the outage, and the velocity the dead reckoning uses (``velocity``).

    ``alignment="direction"`` (the paper's): the direction filter's course carried to the outage by the gyro,
    less the drift angle at the outage (the mean over ``align_window_s``). The filter's direction follows
    the gyro between GNSS epochs and the course only slowly (its time constant is about 100 epochs at
    1 Hz), so in a turn with a changing sideslip it is neither the course nor the heading: on an AUV
    that turns at 0.9 deg/s with its sideslip growing from +6 to -7 deg over a minute it ends 7 deg from
    the course (A-KIT section 1), and the drift taken off then makes the heading 7 deg wrong.
    ``"epochs"`` (default): every GNSS epoch of the last ``align_epochs_s`` gives the heading of its own
    moment, its course over ground less the drift angle the velocity measures at that moment, carried to
    the outage by the gyro (less the leg's bias); their circular mean is the heading. No zero-slip
    assumption, and the course and the drift taken off are the same instant's.

    ``velocity``: the speed filter's (``"kf"``, the paper's), the DVL's own at the reference point
    (``"dvl"``), or ``"auto"`` (default): the one whose plain dead reckoning (gyro heading, the velocity's
    drift angle) holds the GNSS leg's displacements better (:func:`nav.method1.drift._leg_windows`), each
    with its own alignment; the speed filter only when it beats the DVL by ``ship_model_margin``, as the
    accelerometers it adds are parameters fitted on the same leg (their offset). Said in an event.
    """
    from nav.method1.drift import _leg_rms, _leg_windows

    cfg, d, imu_t, i0, outage_start_ns = r.cfg, r.d, r.imu_t, r.i0, r.outage_start_ns
    last_dir = int(np.flatnonzero(np.isfinite(d.x[:, 0]))[-1])
    j_dir = int(np.searchsorted(imu_t, int(d.t_ns[last_dir]), "right"))
    dt_imu = np.diff(imu_t[: i0 + 1], prepend=imu_t[0]) * 1e-9
    direction_kf0 = float(wrap_pi(d.x[last_dir, 0] + np.sum((r.wz[j_dir:i0 + 1] - r.bias0) * dt_imu[j_dir:i0 + 1])))
    candidates = ("kf", "dvl") if cfg["velocity"] == "auto" else (cfg["velocity"],)
    aligned, rms = {}, {}
    for v in candidates:
        r.velocity_model = v
        drift0 = _drift_at_outage(r)
        heading0 = None if cfg["alignment"] == "direction" else _epoch_heading(r)
        if heading0 is None:
            heading0 = float(wrap_pi(direction_kf0 - drift0))
            direction0 = direction_kf0
        else:
            direction0 = float(wrap_pi(heading0 + drift0))
        aligned[v] = (direction0, drift0, heading0)
        if len(candidates) > 1:
            w = _leg_windows(r, heading0)
            if w is not None:
                n = len(w["t_f"])
                rms[v] = _leg_rms(w, r.vel_xy, np.zeros(n), np.zeros(n), 2, np.zeros((1, 2)))
    choice = candidates[0]
    if len(candidates) > 1:
        margin = float(cfg["ship_model_margin"])
        if len(rms) == 2:
            choice = "kf" if rms["kf"] < (1.0 - margin) * rms["dvl"] else "dvl"
            said = (f"velocity: the speed filter's {rms['kf']:.2f} m RMS error over the GNSS leg's windows against the "
                    f"DVL's own {rms['dvl']:.2f} m (the filter must be {100 * margin:g} % better): the "
                    + ("speed filter's" if choice == "kf" else "DVL's") + " used")
        else:
            choice = "kf"
            said = "velocity: the GNSS leg is too short to compare the speed filter with the DVL on: the speed filter's used"
        r.trace.event(outage_start_ns, "velocity", said)
        r.velocity_fit = {"kf_rms_m": rms.get("kf"), "dvl_rms_m": rms.get("dvl")}
    r.velocity_model = choice
    r.direction0, r.drift0, r.heading0 = aligned[choice]


def _drift_at_outage(r: State) -> float:
    """The drift angle the velocity in use measures at the outage: its circular mean over ``align_window_s``, rad."""
    s_t, s_x = r.kf_t, r.vel_xy
    outage_start_ns = r.outage_start_ns
    win = (s_t <= outage_start_ns) & (s_t > outage_start_ns - int(r.cfg["align_window_s"] * 1e9))
    if not win.any():
        win = s_t <= outage_start_ns
    drift_samples = np.arctan2(s_x[win, 1], s_x[win, 0])
    return float(np.arctan2(np.mean(np.sin(drift_samples)), np.mean(np.cos(drift_samples))))


def _epoch_heading(r: State) -> float | None:
    """The heading at the outage from the GNSS epochs of the last ``align_epochs_s`` (see :func:`_alignment`), rad;
    None without such an epoch (moving at ``min_speed_mps`` or more, inside the speed filter's steps)."""
    from nav.method1.drift import _leg_heading

    t_out = int(r.imu_t[r.i0])
    gt = np.asarray(r.gvel.t_ns, np.int64)
    kt, vel = r.kf_t, r.vel_xy
    ok = ((gt < t_out) & (gt >= t_out - int(float(r.cfg["align_epochs_s"]) * 1e9)) & (gt >= kt[0])
          & np.isfinite(r.g_course) & (r.g_speed >= float(r.cfg["min_speed_mps"])))
    if not ok.any():
        return None
    tk = gt[ok]
    drift = np.arctan2(np.interp(tk, kt, vel[:, 1]), np.interp(tk, kt, vel[:, 0]))
    h = r.g_course[ok] - drift - _leg_heading(r, tk, 0.0)     # each epoch's heading, carried to the outage
    return float(np.arctan2(np.mean(np.sin(h)), np.mean(np.cos(h))))


def _heading(r: State) -> None:
    """4. Heading integration with DZUPT (Eq. 12-14) over the outage samples not yet integrated (resumed loop)."""
    cfg, i0 = r.cfg, r.i0
    k0, k1 = i0 + len(r.psi_g), len(r.imu_t_g)
    if k0 >= k1:
        return
    t_ns = r.imu_t[k0:k1]
    t_s = (t_ns - r.imu_t[i0]) * 1e-9
    omega = np.ascontiguousarray(r.wz_g.rows(k0)[: k1 - k0])
    r.cs_wz.extend_cumsum(omega)
    if r.smooth_w < 0:
        smooth = omega
    else:   # trailing mean over dzupt_smooth_s (direction_kf.trailing_mean, carried over the blocks)
        cs = r.cs_wz                       # cs.at(i): the sum of the outage's samples 0..i
        idx = np.arange(k0 - i0 + 1, k1 - i0 + 1)
        if r.smooth_w > 0:
            lo = np.maximum(idx - r.smooth_w, 0)
        else:   # by time: searched among the samples of the last window only
            window_s = float(cfg["dzupt_smooth_s"])
            base = max(i0, int(r.imu_t.searchsorted(r.imu_t[k0] - int(window_s * 1e9) - 1_000_000, "left")))
            t_rel = (r.imu_t[base:k1] - r.imu_t[i0]) * 1e-9
            lo = base - i0 + np.searchsorted(t_rel, t_s - window_s, "right")
        smooth = (cs.at(idx - 1) - np.where(lo > 0, cs.at(np.where(lo > 0, lo - 1, cs.base)), 0.0)) / (idx - lo)
    psi, bias, rate, ws, we, wb, wp = dzupt._heading_loop(
        t_s, omega, np.ascontiguousarray(smooth, dtype=np.float64), r.dz_st, r.dz_sti,
        float(cfg["dzupt_threshold_rad_s"]), float(cfg["dzupt_window_s"]), bool(cfg["dzupt_enabled"]),
        dzupt.MAX_WINDOWS, cfg["dzupt_average"] == "leg")
    r.psi_g.extend(psi, fresh=True)
    r.heading_g.extend((psi + np.pi) % (2 * np.pi) - np.pi, fresh=True)    # as dzupt.integrate_heading wraps
    r.hbias_g.extend(bias, fresh=True)
    r.hrate_g.extend(rate, fresh=True)
    t_out = r.t_out
    for a, b, b_new, b_old in zip(t_out[ws], t_out[we], wb, wp):
        r.windows.append((int(a), int(b), float(b_new), float(b_old)))
        r.trace.event(int(b), "dzupt", f"DZUPT: straight {1e-9 * (b - a):.0f} s, yaw-rate bias "
                      f"{b_old / DEG:+.4f} -> {b_new / DEG:+.4f} deg/s")


def _smoothing_window(imu_t: np.ndarray, window_s: float) -> int:
    """DZUPT's yaw-rate smoothing window in samples when the IMU is regular (as in :func:`direction_kf.trailing_mean`), else 0."""
    if window_s <= 0:
        return -1
    t_s = (imu_t - imu_t[0]) * 1e-9
    n = len(t_s)
    if n > 2:
        dt = (t_s[-1] - t_s[0]) / (n - 1)
        if dt > 0 and np.all(np.diff(t_s[:: max(1, n // 1000)]) > 0) and abs(float(np.max(np.diff(t_s))) - dt) < 0.01 * dt:
            return max(1, int(np.floor(window_s / dt + 1e-9)))
    return 0
