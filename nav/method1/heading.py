"""Method 1, heading: the direction filter on the GNSS leg (Eq. 1-11), the alignment at the outage, DZUPT integration (Eq. 12-14). See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np

from nav import direction_kf, dzupt
from nav.dvl_mount import rate_at
from nav.earth import wrap_pi
from nav.method1.config import DEG
from nav.method1.state import State, _step_fill
from nav.mounting import device_mounting


def _direction_stage(r: State, imu_t: np.ndarray, omega_b: np.ndarray) -> None:
    """1. The direction filter on the GNSS leg (Eq. 1-11; ``imu_t`` (M,), ``omega_b`` (M, 3) the IMU before the
    outage) and the yaw-rate bias at the outage."""
    cfg, trace, outage_start_ns = r.cfg, r.trace, r.outage_start_ns
    course, speed_g = _gnss_velocity_at_reference(r.trial, r.gvel, imu_t, omega_b, cfg)
    init_bias = cfg["initial_bias_rad_s"]
    d = direction_kf.run_direction_kf(r.gvel.t_ns, course, speed_g, imu_t, omega_b[:, 2], cfg,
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
    """3. Heading at the outage: the direction carried to the outage by the gyro, less the DVL's drift angle."""
    d, imu_t, i0, outage_start_ns = r.d, r.imu_t, r.i0, r.outage_start_ns
    s_t, s_x = r.kf_t, r.kf_xs.a
    last_dir = int(np.flatnonzero(np.isfinite(d.x[:, 0]))[-1])
    j_dir = int(np.searchsorted(imu_t, int(d.t_ns[last_dir]), "right"))
    dt_imu = np.diff(imu_t[: i0 + 1], prepend=imu_t[0]) * 1e-9
    r.direction0 = float(wrap_pi(d.x[last_dir, 0] + np.sum((r.wz[j_dir:i0 + 1] - r.bias0) * dt_imu[j_dir:i0 + 1])))
    win = (s_t <= outage_start_ns) & (s_t > outage_start_ns - int(r.cfg["align_window_s"] * 1e9))
    if not win.any():
        win = s_t <= outage_start_ns
    drift_samples = np.arctan2(s_x[win, 1], s_x[win, 0])
    r.drift0 = float(np.arctan2(np.mean(np.sin(drift_samples)), np.mean(np.cos(drift_samples))))
    r.heading0 = float(wrap_pi(r.direction0 - r.drift0))


def _heading(r: State) -> None:
    """4. Heading integration with DZUPT (Eq. 12-14) over the outage samples not yet integrated (resumed loop)."""
    cfg, i0 = r.cfg, r.i0
    k0, k1 = i0 + len(r.psi_g), len(r.imu_t_g)
    if k0 >= k1:
        return
    t_ns = r.imu_t[k0:k1]
    t_s = (t_ns - r.imu_t[i0]) * 1e-9
    omega = np.ascontiguousarray(r.wz[k0:k1])
    r.cs_wz.extend_cumsum(omega)
    if r.smooth_w < 0:
        smooth = omega
    else:   # trailing mean over dzupt_smooth_s (direction_kf.trailing_mean, carried over the blocks)
        cs = r.cs_wz.a                     # cs[i]: the sum of the outage's samples 0..i
        idx = np.arange(k0 - i0 + 1, k1 - i0 + 1)
        if r.smooth_w > 0:
            lo = np.maximum(idx - r.smooth_w, 0)
        else:   # by time: searched among the samples of the last window only
            window_s = float(cfg["dzupt_smooth_s"])
            base = max(i0, int(np.searchsorted(r.imu_t, r.imu_t[k0] - int(window_s * 1e9) - 1_000_000, "left")))
            t_rel = (r.imu_t[base:k1] - r.imu_t[i0]) * 1e-9
            lo = base - i0 + np.searchsorted(t_rel, t_s - window_s, "right")
        smooth = (cs[idx - 1] - np.where(lo > 0, cs[np.maximum(lo - 1, 0)], 0.0)) / (idx - lo)
    psi, bias, rate, ws, we, wb, wp = dzupt._heading_loop(
        t_s, omega, np.ascontiguousarray(smooth, dtype=np.float64), r.dz_st, r.dz_sti,
        float(cfg["dzupt_threshold_rad_s"]), float(cfg["dzupt_window_s"]), bool(cfg["dzupt_enabled"]),
        dzupt.MAX_WINDOWS, cfg["dzupt_average"] == "leg")
    r.psi_g.extend(psi, fresh=True)
    r.heading_g.extend((psi + np.pi) % (2 * np.pi) - np.pi, fresh=True)    # as dzupt.integrate_heading wraps
    r.hbias_g.extend(bias, fresh=True)
    r.hrate_g.extend(rate, fresh=True)
    t_out = r.imu_t[i0:]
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
