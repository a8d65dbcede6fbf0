"""The trial's measurements in Method 2's time base, and the initial state (INS/GNSS alignment).

:func:`read_inputs` takes the IMU (non-finite samples dropped), GNSS fixes
and velocities before the cut, the DVL and the mountings; times are seconds
from the first IMU sample ``t0``. :func:`align` finds the initial state at
the first steady GNSS epoch (moving, turning at most 2 deg/s: in a fast turn
the course and the DVL's sideslip belong to different headings, and the
levelling sees the centripetal acceleration): roll and pitch from the mean
specific force, heading from the course minus the DVL's sideslip (or the
gyrocompass when the vessel is not moving), position moved from the antenna
to the IMU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nav import earth
from nav.measurements.dvl import misalignment_dcm
from nav.method2.config import Method2Config, Method2Error, _device_mounting
from nav.strapdown import euler_to_quat, quat_to_dcm


@dataclass
class Inputs:
    """A trial's arrays for Method 2: times in s from ``t0`` (ns), SI units."""

    t0: int
    imu_t: np.ndarray       # (n,)
    imu_w: np.ndarray       # (n, 3) rad/s
    imu_f: np.ndarray       # (n, 3) m/s^2
    dt_nom: float
    gp_t: np.ndarray        # GNSS fixes before the cut (quality > 0)
    gp_llh: np.ndarray      # (n, 3) rad, rad, m
    gp_sd: np.ndarray       # (n, 3) m
    gv_t: np.ndarray        # GNSS velocities before the cut
    gv_v: np.ndarray        # (n, 3) m/s
    gv_sd: np.ndarray       # (n, 3) m/s
    dv_t: np.ndarray        # DVL pings
    dv_v: np.ndarray        # (n, 3) m/s in d
    dv_ok: np.ndarray       # (n,) bottom lock and finite
    r_dvl: np.ndarray       # lever arm IMU to DVL in b, m
    mis_dvl: np.ndarray     # roll, pitch, yaw of d from b, rad
    r_ant: np.ndarray       # lever arm IMU to GNSS antenna in b, m


@dataclass
class Alignment:
    """The initial state, at IMU sample ``i0`` (time ``t_start`` s)."""

    i0: int
    t_start: float
    q0: np.ndarray
    v0: np.ndarray
    lat0: float
    lon0: float
    h0: float
    yaw0: float
    kp0: int                # the GNSS fix the position came from
    h_ref: float            # the sea surface's height (mean GNSS height of the leg, at the IMU)
    waited_s: float = 0.0   # how long after the first GNSS epoch the alignment waited for a steady one
    steady: bool = True     # a steady epoch (or a vessel at rest) was found; False: the steadiest of the wait
    yaw_rate_deg_s: float = 0.0   # the vertical turn rate around the alignment epoch
    sideslip_deg: float = 0.0     # the sideslip the DVL showed there (heading = course - sideslip)


def _rel(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0).astype(float) * 1e-9


def _level(f_b: np.ndarray) -> tuple[float, float]:
    fm = f_b.mean(axis=0)
    return float(np.arctan2(-fm[1], -fm[2])), float(np.arctan2(fm[0], np.hypot(fm[1], fm[2])))


def read_inputs(trial, cut_ns: int | None, config: Method2Config) -> Inputs:
    """The arrays of ``trial`` Method 2 uses, GNSS before ``cut_ns``; Method2Error when there is too little."""
    imu = trial.streams.get("imu")
    if imu is None or len(imu) < 200:
        raise Method2Error(f"{trial.path or 'trial'}: Method 2 needs an IMU stream (found {0 if imu is None else len(imu)} samples)")
    t0 = int(imu.t_ns[0])
    imu_t = _rel(imu.t_ns, t0)
    imu_w = np.ascontiguousarray(imu["omega_ib_b"], float)
    imu_f = np.ascontiguousarray(imu["f_ib_b"], float)
    if not (np.all(np.isfinite(imu_w)) and np.all(np.isfinite(imu_f))):
        good = np.isfinite(imu_w).all(axis=1) & np.isfinite(imu_f).all(axis=1)
        imu_t, imu_w, imu_f = imu_t[good], imu_w[good], imu_f[good]
    dt_nom = float(np.median(np.diff(imu_t)))

    fix = trial.streams.get("gnss_fix")
    vel = trial.streams.get("gnss_vel")
    if cut_ns is not None:
        fix = fix.between(None, cut_ns) if fix else fix
        vel = vel.between(None, cut_ns) if vel else vel
    if fix:
        fix = fix.slice(np.asarray(fix["quality"]) > 0)
    if not fix or not vel:
        raise Method2Error(f"{trial.path or 'trial'}: Method 2 aligns on GNSS and found no GNSS fix and velocity before the outage")
    gp_t, gp_llh, gp_sd = gnss_fix_rows(fix, t0, config)
    gv_t, gv_v, gv_sd = gnss_velocity_rows(vel, t0, config)

    r_dvl, mis_dvl = _device_mounting(trial, "dvl")
    r_ant, _ = _device_mounting(trial, "gnss")
    if config.dvl_lever_arm_m is not None:
        r_dvl = np.asarray(config.dvl_lever_arm_m, float)
    if config.dvl_misalignment_deg is not None:
        mis_dvl = np.deg2rad(np.asarray(config.dvl_misalignment_deg, float))
    if config.gnss_lever_arm_m is not None:
        r_ant = np.asarray(config.gnss_lever_arm_m, float)

    dv_t, dv_v, dv_ok = dvl_rows(trial.streams.get("dvl"), t0, config)
    return Inputs(t0, imu_t, imu_w, imu_f, dt_nom, gp_t, gp_llh, gp_sd, gv_t, gv_v, gv_sd,
                  dv_t, dv_v, dv_ok, r_dvl, mis_dvl, r_ant)


# the rows of each measurement stream as Inputs holds them (read_inputs, and live feeding block by block)

def gnss_fix_rows(fix, t0: int, config: Method2Config):
    """(t s, llh (n, 3), sd (n, 3) m) of the fixes with quality > 0 (sd floored, unknown sd 1 m)."""
    if fix:
        fix = fix.slice(np.asarray(fix["quality"]) > 0)
    if not fix:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    gp_sd = np.column_stack([fix["sd_n_m"], fix["sd_e_m"], fix["sd_d_m"]]).astype(float)
    gp_sd = np.where(np.isfinite(gp_sd), np.maximum(gp_sd, config.gnss_position_sd_min_m), 1.0)
    return (_rel(fix.t_ns, t0), np.column_stack([fix["lat_rad"], fix["lon_rad"], fix["height_m"]]).astype(float), gp_sd)


def gnss_velocity_rows(vel, t0: int, config: Method2Config):
    """(t s, v_n (n, 3) m/s, sd (n, 3) m/s) of the GNSS velocities."""
    if not vel:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    gv_t = _rel(vel.t_ns, t0)
    return gv_t, np.ascontiguousarray(vel["v_n"], float), np.full((len(gv_t), 3), config.gnss_velocity_sd_mps)


def dvl_rows(dvl, t0: int, config: Method2Config):
    """(t s, v_d (n, 3) m/s, ok (n,): bottom lock and the used axes finite) of the DVL pings."""
    if not dvl:
        return np.zeros(0), np.zeros((0, 3)), np.zeros(0, bool)
    dv_v = np.ascontiguousarray(dvl["v_d"], float)
    dv_ok = np.asarray(dvl["bottom_lock"], bool) & np.isfinite(dv_v[:, : config.dvl_axes]).all(axis=1)
    return _rel(dvl.t_ns, t0), dv_v, dv_ok


def _turn_rate(inp: Inputs, a: float, b: float) -> float:
    """Mean absolute turn rate about the vertical (rad/s) over [a, b] s: the gyro along the gravity direction."""
    lo, hi = np.searchsorted(inp.imu_t, [a, b])
    if hi - lo < 2:
        return 0.0
    f = inp.imu_f[lo:hi].mean(axis=0)
    down = -f / max(float(np.linalg.norm(f)), 1e-9)
    return float(np.mean(np.abs(inp.imu_w[lo:hi] @ down)))


def _steady_epoch(inp: Inputs, t_first: float, max_rate_rad_s: float, max_wait_s: float) -> tuple[float, bool]:
    """The first GNSS velocity epoch from ``t_first`` at which course and sideslip can be taken together.

    Usable: moving (over 0.5 m/s) and turning at most ``max_rate_rad_s`` from a
    second before the epoch to a second after the DVL ping it pairs with; a
    fast turn makes the course and the ping's sideslip belong to different
    headings. Waits at most ``max_wait_s`` (then the steadiest epoch seen); a
    vessel not moving is left to the heading reference. Returns the epoch and
    whether it is steady (False: the steadiest seen, the wait over or the data ended).
    """
    best, best_rate = t_first, np.inf
    for k in range(int(np.searchsorted(inp.gv_t, t_first)), len(inp.gv_t)):
        t = float(inp.gv_t[k])
        if t > t_first + max_wait_s:
            break
        if float(np.hypot(*inp.gv_v[k, :2])) <= 0.5:
            if k == int(np.searchsorted(inp.gv_t, t_first)):
                return t_first, True     # not moving at the start: the heading reference aligns
            continue
        kd = int(np.searchsorted(inp.dv_t, t))
        t_ping = float(inp.dv_t[kd]) if kd < len(inp.dv_t) else t
        rate = _turn_rate(inp, t - 1.0, t_ping + 1.0)
        if rate <= max_rate_rad_s:
            return t, True
        if rate < best_rate:
            best, best_rate = t, rate
    return best, False


def align(inp: Inputs, heading, max_turn_rate_deg_s: float = 2.0, max_wait_s: float = 60.0) -> Alignment:
    """The initial state at the first steady GNSS epoch (:func:`_steady_epoch`); ``heading`` the /heading stream or None."""
    imu_t = inp.imu_t
    t_first = max(inp.gp_t[0], inp.gv_t[0], imu_t[0] + 1.0)
    t_steady, steady = _steady_epoch(inp, t_first, np.radians(max_turn_rate_deg_s), max_wait_s)
    t_start = max(t_first, t_steady)
    i0 = int(np.searchsorted(imu_t, t_start))
    if i0 >= len(imu_t) - 10:
        raise Method2Error("no IMU data after the first GNSS epoch: cannot align")
    t_start = imu_t[i0]
    n_lev = max(10, round(10.0 / inp.dt_nom))
    lo = max(0, i0 - n_lev)
    roll0, pitch0 = _level(inp.imu_f[lo:i0 + 1] if i0 - lo >= 10 else inp.imu_f[i0:i0 + n_lev])
    kv0 = min(int(np.searchsorted(inp.gv_t, t_start)), len(inp.gv_t) - 1)
    v0 = inp.gv_v[kv0].copy()
    slip = 0.0
    if float(np.hypot(v0[0], v0[1])) > 0.5:
        yaw0 = float(np.arctan2(v0[1], v0[0]))
        kd0 = int(np.searchsorted(inp.dv_t, t_start))
        for k in range(kd0, min(kd0 + 5, len(inp.dv_t))):
            if inp.dv_ok[k]:
                C_bd, _ = misalignment_dcm(*inp.mis_dvl)
                v_b = C_bd @ inp.dv_v[k]
                slip = float(np.arctan2(v_b[1], v_b[0]))
                yaw0 -= slip  # course minus sideslip
                break
    elif heading:
        kh0 = min(int(np.searchsorted(heading.t_ns, inp.t0 + int(t_start * 1e9))), len(heading) - 1)
        yaw0 = float(heading["heading_rad"][kh0])
    else:
        raise Method2Error("cannot align heading: the vessel is not moving at the start and there is no heading reference")
    q0 = euler_to_quat(roll0, pitch0, yaw0)
    C0 = quat_to_dcm(q0)
    kp0 = min(int(np.searchsorted(inp.gp_t, t_start)), len(inp.gp_t) - 1)
    lat0, lon0, h0 = inp.gp_llh[kp0]
    # from the antenna to the IMU
    la = C0 @ inp.r_ant
    R_N, R_E = earth.radii(lat0)
    lat0 = lat0 - la[0] / (R_N + h0)
    lon0 = lon0 - la[1] / ((R_E + h0) * np.cos(lat0))
    h0 = h0 + la[2]
    h_ref = float(np.median(inp.gp_llh[:, 2]) + np.median(la[2])) if len(inp.gp_llh) else h0
    rate = _turn_rate(inp, t_start - 1.0, t_start + 1.0)
    return Alignment(i0, float(t_start), q0, v0, float(lat0), float(lon0), float(h0), yaw0, kp0, h_ref,
                     float(t_start - t_first), steady, float(np.degrees(rate)), float(np.degrees(slip)))
