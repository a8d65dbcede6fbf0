"""Method 1, the speed filter's front end and the filter (Eq. 16-17): steps, DVL pings at the reference point, levelled accelerations. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np
from numba import njit

from nav import speed_kf
from nav.complementary import _run as _complementary_run
from nav.complementary import complementary_roll_pitch
from nav.dvl_mount import dvl_velocity_at_reference
from nav.method1.state import P_PACKED, State


_RATE_HALF_NS = 50_000_000     # the body rate at a DVL ping is the mean over +/- 50 ms (nav.dvl_mount.rate_at)


def _steps(r: State) -> None:
    """The speed filter's steps: every ``per_step``-th IMU sample (and the last one at the end), with the means of
    the bias-corrected rate and of the specific force over each step's samples (previous step end, this step end]."""
    n = len(r.imu_t_g)
    done = len(r.step_idx)
    first = 0 if done == 0 else int(r.step_idx.view()[-1]) + 1
    start = -(-first // r.per_step) * r.per_step
    new = np.arange(start, n, r.per_step, dtype=np.int64)
    if r.finished and n and (len(new) == 0 or new[-1] != n - 1) and (done == 0 or r.step_idx.view()[-1] != n - 1):
        new = np.append(new, n - 1)
    if not len(new):
        return
    prev = np.concatenate([[r.step_idx.view()[-1] if done else -1], new[:-1]])
    cnt = (new - prev)[:, None]
    for cs, out in ((r.cs_omega, r.w_k), (r.cs_f, r.f_k)):
        lo = np.where((prev >= 0)[:, None], cs.at(np.where(prev >= 0, prev, cs.base)), 0.0)
        out.extend((cs.at(new) - lo) / cnt, fresh=True)
    r.step_idx.extend(new)
    r.step_t_g.extend(r.imu_t[new])


def _dvl_pings(r: State) -> None:
    """Bottom-lock changes (events) and each valid ping at the reference point, once the IMU covers its rate window."""
    t, lock, v = r.dvl_raw_t.a, r.dvl_raw_lock.a, r.dvl_raw_v.a
    i0 = r.n_dvl_raw_done
    if i0 < len(t):
        new = lock[i0:]
        before = np.concatenate([[new[0] if r.lock_prev is None else r.lock_prev], new[:-1]])
        if r.lock_prev is None and not new[0]:
            r.trace.event(int(t[i0]), "bottom-lock-lost", "DVL has no bottom lock", "warning")
        for i in np.flatnonzero(new != before) + i0:
            if lock[i]:
                r.trace.event(int(t[i]), "bottom-lock-regained", "DVL bottom lock regained")
            else:
                r.trace.event(int(t[i]), "bottom-lock-lost",
                              "DVL bottom lock lost: speed filter coasting on the accelerometers", "warning")
        r.lock_prev = bool(new[-1])
        valid = np.flatnonzero(new & np.all(np.isfinite(v[i0:]), axis=1)) + i0
        r.dvl_pending.extend(valid.tolist())
    r.n_dvl_raw_done = len(t)
    if not r.dvl_pending or not len(r.imu_t_g):
        return
    imu_t = r.imu_t
    pend = np.asarray(r.dvl_pending)
    ready = pend if r.finished else pend[t[pend] + _RATE_HALF_NS <= imu_t[-1]]
    if not len(ready):
        return
    r.dvl_pending = r.dvl_pending[len(ready):]
    tp = t[ready]
    r.dvl_t_g.extend(tp)
    r.v_ref_g.extend(dvl_velocity_at_reference(v[ready], _rate_at(r, tp), r.C_bd, r.r_dvl), fresh=True)


def _rate_at(r: State, t_ns: np.ndarray) -> np.ndarray:
    """The bias-corrected body rate at times ``t_ns``: the mean over +/- 50 ms (the nearest sample if none there),
    from the running sums (:func:`nav.dvl_mount.rate_at` on the samples)."""
    imu_t, cs = r.imu_t, r.cs_omega
    lo = imu_t.searchsorted(t_ns - _RATE_HALF_NS, "left")
    hi = imu_t.searchsorted(t_ns + _RATE_HALF_NS, "right")
    near = np.clip(imu_t.searchsorted(t_ns), 0, len(imu_t) - 1)

    cnt = hi - lo
    used = cnt > 0     # the mean over the window; else the nearest sample (each read only where it is taken)

    def below(i, where):      # the sum of the samples before i
        take = where & (i > 0)
        return np.where(take[:, None], cs.at(np.where(take, i - 1, cs.base)), 0.0)
    inside = (cs.at(np.where(used, hi - 1, cs.base)) - below(lo, used)) / np.maximum(cnt, 1)[:, None]
    return np.where(used[:, None], inside, cs.at(np.where(used, cs.base, near)) - below(near, ~used))


def _dvl_at_steps(r: State) -> None:
    """The DVL velocity at each step, interpolated between the pings either side (held over a gap longer than
    ``dvl_interp_max_gap_s``, and beyond the last ping): a step waits for its next ping, or for the gap to pass."""
    k0, k1 = len(r.v_k), len(r.step_idx)
    if k0 == k1 or not len(r.dvl_t_g):
        return
    pt, pv = r.dvl_t_g.a, r.v_ref_g.a
    t_k = r.step_t_g.view()[k0:k1]
    jq = np.searchsorted(pt, t_k, "right")
    gap_ns = int(float(r.cfg["dvl_interp_max_gap_s"]) * 1e9)
    if not r.finished:
        # a ping within the gap would be here by now (a block brings the DVL rows up to its end)
        waited = (jq > 0) & (pt[np.maximum(jq - 1, 0)] + gap_ns + _RATE_HALF_NS <= r.imu_t[-1])
        ok = (jq < len(pt)) | waited
        cut = int(np.argmin(ok)) if not ok.all() else len(ok)
        t_k, jq = t_k[:cut], jq[:cut]
    if not len(t_k):
        return
    v = np.zeros((len(t_k), 3))
    v[:, 0] = np.interp(t_k, pt, pv[:, 0])
    v[:, 1] = np.interp(t_k, pt, pv[:, 1])
    jp = jq - 1
    hold = (jp >= 0) & ((jq >= len(pt)) | (pt[np.minimum(jq, len(pt) - 1)] - pt[np.maximum(jp, 0)] > gap_ns))
    v[hold, :2] = pv[jp[hold], :2]
    r.v_k.extend(v, fresh=True)
    r.measured_k.extend((jp >= 0) & ~hold)     # the step lies between two pings no more than the gap apart


def _calibration_ready(r: State) -> bool:
    """The leg's steps have their DVL velocity up to the first step after the outage's first IMU sample."""
    if r.i0 is None or not len(r.v_k):
        return False
    if r.finished:
        return len(r.v_k) == len(r.step_idx)
    return int(r.step_t_g.view()[len(r.v_k) - 1]) > int(r.imu_t[r.i0])


def _front_end(r: State) -> None:
    """x, y acceleration at the steps that have their DVL velocity: the specific force, with gravity taken out by
    the IMU's own complementary filter levelled on the specific force less the ship's acceleration (if configured)."""
    k0, k1 = len(r.a_k), len(r.v_k)
    if k0 == k1:
        return
    cfg = r.cfg
    f_k, v_k = r.f_k.view(), r.v_k.view()
    a = np.ascontiguousarray(f_k[k0:k1, :2])
    if cfg["gravity_compensation"]:
        idx = np.arange(k0, k1)
        f_level = f_k[k0:k1].copy()
        if r.lag:
            # levelling sees gravity only once the ship's own acceleration (the DVL's velocity change over
            # the last levelling_accel_s, causal) is taken out of the specific force
            j = np.where(idx >= r.lag, idx - r.lag, 0)
            f_level[:, 0] -= (v_k[idx, 0] - v_k[j, 0]) / r.lag_s
            f_level[:, 1] -= (v_k[idx, 1] - v_k[j, 1]) / r.lag_s
        w_level = r.w_k.view()[k0:k1] - r.w_level_bias        # x, y gyro bias: the mean roll and pitch rate over the leg
        if r.f_level_bias is None:
            r.f_level_bias = _levelling_bias(r, k0, f_level, w_level, v_k[k0:k1]) if cfg["levelling_bias"] else np.zeros(3)
        f_level -= r.f_level_bias
        step_t = r.step_t_g.view()
        t0 = step_t[0]
        t_s = (step_t[k0:k1] - t0) * 1e-9
        if k0 == 0:
            rp = complementary_roll_pitch(t_s, w_level, f_level, gain=r.gain, v_b=v_k[k0:k1],
                                          n_level=max(1, round(r.step_rate)))
        else:   # resumed from the last step's roll and pitch
            prev = k0 - 1
            t_p = (step_t[prev] - t0) * 1e-9
            rp = np.empty((k1 - k0 + 1, 2))
            _complementary_run(np.concatenate([[t_p], t_s]), np.vstack([np.zeros((1, 3)), w_level]),
                               np.vstack([np.zeros((1, 3)), f_level]), np.vstack([np.zeros((1, 3)), v_k[k0:k1]]),
                               float(r.gain), float(r.roll_pitch[0]), float(r.roll_pitch[1]), rp)
            rp = rp[1:]
        r.roll_pitch = rp[-1].copy()
        _add_gravity(a, rp, r.g)
    r.a_k.extend(a, fresh=True)


def _levelling_bias(r: State, k0: int, f_level: np.ndarray, w_level: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """The x, y accelerometer bias the levelling takes out: the mean over the GNSS leg's steps of the specific
    force less the ship's acceleration and the centripetal part ``omega x v_b`` (gravity's horizontal part
    averages to the ship's mean trim and list, taken as level).

    Levelled on the bare accelerometers, Table 1's y bias (0.518 m/s^2) reads as 3 deg of roll. That is
    harmless while the ship goes straight (the same roll puts it back in as gravity), but in a turn the
    filter's Euler rates turn the yaw rate through that roll into a pitch rate (``-r sin(roll)``, 0.13 deg/s at
    2.5 deg/s): the levelling tilts 1.3 deg in pitch (its 10 s time constant), and gravity, 0.2 m/s^2, leaks
    into x: the speed filter was 1 m/s slow in every turn on tokyo-bay.
    """
    t_k = r.step_t_g.view()[k0:k0 + len(f_level)]
    pre = t_k < r.outage_start_ns
    if not pre.any():
        return np.zeros(3)
    w, v = w_level[pre], v_b[pre]
    f = f_level[pre, :2] - np.column_stack([w[:, 1] * v[:, 2] - w[:, 2] * v[:, 1], w[:, 2] * v[:, 0] - w[:, 0] * v[:, 2]])
    return np.array([*f.mean(axis=0), 0.0])


def _leg_offset(r: State) -> None:
    """The accelerometer offset: the observed acceleration's mean over the GNSS leg's steps (bias, levelling residue)."""
    t_k = r.step_t_g.a[: len(r.a_k)]
    pre_k = t_k < r.outage_start_ns
    a_obs_pre = r.a_k.a[pre_k]
    if r.cfg["accel_rotation_terms"]:
        w_k, v_k = r.w_k.a[: len(pre_k)], r.v_k.a[: len(pre_k)]
        a_obs_pre = a_obs_pre + np.column_stack([w_k[pre_k, 2] * v_k[pre_k, 1], -w_k[pre_k, 2] * v_k[pre_k, 0]])
    r.acc_offset = a_obs_pre.mean(axis=0) if pre_k.any() else np.zeros(2)


def _speed(r: State) -> None:
    """The speed filter (Eq. 16-17) over the steps that have their accelerations, resumed from its last state."""
    k0, k1 = len(r.kf_xs), len(r.a_k)
    if k0 == k1:
        return
    cfg = r.cfg
    steps = r.step_t_g.view()
    t_first = steps[0]
    t_blk = steps[k0:k1]
    pt, pv = r.dvl_t_g.a, r.v_ref_g.a
    j0 = r.n_dvl_kf
    if k0 == 0:
        j0 = int(np.searchsorted(pt, t_first, "left"))       # pings before the first step are not used
    j1 = int(np.searchsorted(pt, t_blk[-1], "right"))
    j1 = max(j1, j0)
    if r.kf_x is None:
        r.kf_x = np.zeros(4)
        if j0 < len(pt):
            r.kf_x[:2] = pv[j0, :2]
        r.kf_P = np.diag([1.0, 1.0, 0.1, 0.1])
    t_s = (t_blk - t_first) * 1e-9
    t_prev = (steps[k0 - 1] - t_first) * 1e-9 if k0 else 0.0
    dvl_step = np.searchsorted(t_blk, pt[j0:j1], "left").astype(np.int64)
    xs, Ps, inno, S, used = speed_kf._speed_block(
        t_s, np.ascontiguousarray(r.a_k.view()[k0:k1] - r.acc_offset), np.ascontiguousarray(r.w_k.view()[k0:k1, 2]), dvl_step,
        np.ascontiguousarray(pv[j0:j1, :2]), r.kf_x, r.kf_P, t_prev, k0 > 0,
        float(cfg["speed_kf_jerk_psd"]), float(cfg["dvl_sd_mps"]) ** 2, float(cfg["accel_sd_mps2"]) ** 2,
        float(cfg["dvl_gate_sigma"]), bool(cfg["accel_rotation_terms"]), float(cfg["accel_sd_interval_s"]))
    r.kf_xs.extend(xs, fresh=True)
    r.kf_Ps.extend(Ps[:, P_PACKED[0], P_PACKED[1]], fresh=True)
    r.kf_dvl_t.extend(pt[j0:j1])
    r.kf_inno.extend(inno, fresh=True)
    r.kf_S.extend(S, fresh=True)
    r.kf_used.extend(used, fresh=True)
    r.n_dvl_kf = j1


@njit(cache=True, nogil=True)
def _add_gravity(a_xy, roll_pitch, g):
    """a_b = f_b + g_b with g_b = g [-sin(pitch), sin(roll) cos(pitch), ...] (Groves Eq. 5.xx), x and y, in place."""
    for k in range(a_xy.shape[0]):
        r, p = roll_pitch[k, 0], roll_pitch[k, 1]
        a_xy[k, 0] -= g * np.sin(p)
        a_xy[k, 1] += g * np.sin(r) * np.cos(p)
