"""Method 1, third stage: the speed Kalman filter on DVL velocity and IMU acceleration (paper Eq. 16-17).

A four-state linear filter in the body frame b (at the IMU, the reference
point):

    state        x = [Vx, Vy, ax, ay]'   velocity over ground (m/s) and its rate (m/s^2), in b
    model        V_k = V_k-1 + a_k-1 dt,  a_k = a_k-1 + w                 (Eq. 16)
                 F = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]
    observation  DVL:  z = [Vx, Vy]   H = [I 0]   R = (0.11 m/s)^2 I     (Eq. 17), at 1 Hz
                 IMU:  z = [ax, ay]   H = [0 I]   R = (0.06 m/s^2)^2 I (for a 1 s step), every step

Choices where the paper is terse (a navigator's reading):

- Process noise: the paper gives R but not Q. Q is the discretized white-jerk
  (constant-acceleration) model per axis, ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``
  (Bar-Shalom, Groves section 3.2.4 style), with the jerk PSD ``q`` in
  (m/s^3)^2/Hz from the config (``speed_kf_jerk_psd``).
- The filter runs at ``speed_kf_rate_hz`` (10 Hz default; the paper's
  dt_S is the DVL's 1 s, the ``paper`` preset's rate): the 100 Hz
  accelerometer samples are averaged over each step. The paper's R for the
  accelerometer is for its 1 s step: a step of dt takes
  ``R_a = accel_sd^2 * accel_sd_interval_s / dt`` (a white error's 1/dt
  law; ``accel_sd_interval_s = 0``: R per step as given), so that the
  accelerometers weigh as much per second as in the paper's filter whatever
  the step rate. Unscaled, 10 Hz steps weighed them ten times more: through a
  turn Vy followed the y accelerometer's centripetal and heel terms (which
  Eq. 16 does not hold) to +/-3 m/s while the DVL read 0 (tokyo-bay, the
  paper preset's speed error sd 0.29 m/s against the paper's 0.09).
  A DVL ping is applied at the first step at or after its time.
- What the accelerometer observes. The state's (ax, ay) is the rate of change
  of the *body-frame* velocity. For a turning ship that is not the specific
  force: ``dv_b/dt = f_b + g_b - omega_ib_b x v_b`` (Groves Eq. 5.x resolved
  in b, earth rate neglected); in a turn ``omega_z V`` is the centripetal
  acceleration (0.2 m/s^2 at 2.5 deg/s and 9 kn). So the observation is
  ``a_x = f_x + g_x + omega_z Vy``, ``a_y = f_y + g_y - omega_z Vx`` with V
  from the predicted state. The caller (:mod:`nav.method1`) passes
  ``f + g_b`` (gravity through the IMU's own roll and pitch) less its mean
  over the GNSS leg (the accelerometer bias and what the levelling leaves);
  this module adds the rotating-frame terms.
- DVL epochs without bottom lock or with a non-finite velocity are skipped
  (the filter coasts on the accelerometers). An optional innovation gate
  (``dvl_gate_sigma``, off by default as in the paper) rejects pings whose
  normalized innovation exceeds it.

The state, the covariance (all 10 distinct entries) and the DVL innovations
with their covariance are kept for the trace.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nav.kalman import joseph_update_scalar

DEFAULTS = {
    "dvl_sd_mps": 0.11,
    "accel_sd_mps2": 0.06,
    "speed_kf_rate_hz": 10.0,
    "speed_kf_jerk_psd": 1e-4,
    "dvl_gate_sigma": 0.0,      # 0: no gating (the paper)
    "accel_rotation_terms": True,
    "accel_sd_interval_s": 1.0,  # the accelerometer sd is of 1 s means (the paper's step, dt_S = 1 s)
}


@dataclass
class SpeedResult:
    """Speed filter output.

    t_ns : (K,) step times
    x : (K, 4) [Vx, Vy, ax, ay] in b
    P : (K, 4, 4)
    dvl_t_ns : (D,) DVL epochs the filter saw (finite, bottom lock)
    dvl_innovation : (D, 2) z - H x_prior, m/s
    dvl_S : (D, 2, 2) innovation covariance
    dvl_used : (D,) bool, applied (False when gated out or S not positive definite)
    """

    t_ns: np.ndarray
    x: np.ndarray
    P: np.ndarray
    dvl_t_ns: np.ndarray
    dvl_innovation: np.ndarray
    dvl_S: np.ndarray
    dvl_used: np.ndarray


#: the axes and observed components of :func:`_axis_predict` and :func:`_axis_update`, passed as int64 values: a
#: literal argument would compile one specialization of each per value (numba types a constant as its literal)
X_AXIS, Y_AXIS = np.int64(0), np.int64(1)
OBS_V, OBS_A = np.int64(0), np.int64(1)


@njit(cache=True)
def _axis_predict(st, P, ax, dt, q):
    """Per-axis [V, a] block of Eq. 16: x = F x, P = F P F' + Q (white jerk), in place."""
    v, a = st[ax], st[ax + 2]
    st[ax] = v + a * dt
    p00, p01, p11 = P[ax, ax], P[ax, ax + 2], P[ax + 2, ax + 2]
    n00 = p00 + 2.0 * dt * p01 + dt * dt * p11 + q * dt**3 / 3.0
    n01 = p01 + dt * p11 + q * dt**2 / 2.0
    n11 = p11 + q * dt
    P[ax, ax], P[ax, ax + 2], P[ax + 2, ax], P[ax + 2, ax + 2] = n00, n01, n01, n11


@njit(cache=True)
def _axis_update(st, P, ax, which, y, r):
    """Scalar Joseph-form update of one axis, observing V (which=0) or a (which=1): nav.kalman's one scalar update."""
    return joseph_update_scalar(st, P, ax if which == 0 else ax + 2, y, r)


@njit(cache=True, nogil=True)
def _speed_loop(t_s, acc, omega_z, dvl_step, dvl_v, x0, P0, q, r_dvl, r_acc, gate, rot_terms, acc_interval):
    """The whole filter from (x0, P0) (:func:`_speed_block` over one block)."""
    x = x0.copy()
    P = P0.copy()
    return _speed_block(t_s, acc, omega_z, dvl_step, dvl_v, x, P, 0.0, False, q, r_dvl, r_acc, gate, rot_terms,
                        acc_interval)


@njit(cache=True, nogil=True)
def _speed_block(t_s, acc, omega_z, dvl_step, dvl_v, x, P, t_prev, resumed, q, r_dvl, r_acc, gate, rot_terms,
                 acc_interval):
    """The filter of Eq. 16-17 over one block of steps, resumable: ``x``, ``P`` (updated in place) are the
    state after the step at ``t_prev`` (``resumed``; else x, P are the prior at the first step).
    ``dvl_step`` (D,) is each ping's step in the block. F, Q, H and R are block-diagonal per axis
    (x, y) and P0 is diagonal, so each axis is a [V, a] filter of its own and the 4x4 covariance stays
    block-diagonal: the steps are written per axis, without temporaries (the same numbers
    as the generic 4-state filter; tests/test_method1_kf.py checks it against filterpy).
    ``r_acc`` is the accelerometer's variance for a step of ``acc_interval`` s (0: for every step): a step of
    dt takes ``r_acc * acc_interval / dt`` (the first step of an unresumed run the second step's dt)."""
    n = t_s.shape[0]
    nd = dvl_step.shape[0]
    xs = np.empty((n, 4))
    Ps = np.empty((n, 4, 4))
    d_inno = np.full((nd, 2), np.nan)
    d_S = np.full((nd, 2, 2), np.nan)
    d_used = np.zeros(nd, dtype=np.bool_)
    j = 0
    for k in range(n):
        if k > 0 or resumed:
            dt = t_s[k] - (t_s[k - 1] if k > 0 else t_prev)
            _axis_predict(x, P, X_AXIS, dt, q)                             # Eq. 16
            _axis_predict(x, P, Y_AXIS, dt, q)
        else:
            dt = t_s[1] - t_s[0] if n > 1 else 0.0
        r_acc_k = r_acc * acc_interval / dt if acc_interval > 0.0 and dt > 0.0 else r_acc
        while j < nd and dvl_step[j] == k:                                 # Eq. 17, DVL
            y0 = dvl_v[j, 0] - x[0]
            y1 = dvl_v[j, 1] - x[1]
            s00 = P[0, 0] + r_dvl
            s11 = P[1, 1] + r_dvl
            d_inno[j, 0] = y0
            d_inno[j, 1] = y1
            d_S[j, 0, 0] = s00
            d_S[j, 1, 1] = s11
            d_S[j, 0, 1] = P[0, 1]
            d_S[j, 1, 0] = P[1, 0]
            ok = True
            if gate > 0.0:
                ok = (y0 * y0 / s00 + y1 * y1 / s11) <= gate * gate
            if ok:
                d_used[j] = _axis_update(x, P, X_AXIS, OBS_V, y0, r_dvl) and _axis_update(x, P, Y_AXIS, OBS_V, y1, r_dvl)
            j += 1
        if not np.isnan(acc[k, 0]):                                        # Eq. 17, accelerometer
            ax_obs = acc[k, 0]
            ay_obs = acc[k, 1]
            if rot_terms:
                ax_obs += omega_z[k] * x[1]
                ay_obs -= omega_z[k] * x[0]
            _axis_update(x, P, X_AXIS, OBS_A, ax_obs - x[2], r_acc_k)
            _axis_update(x, P, Y_AXIS, OBS_A, ay_obs - x[3], r_acc_k)
        for a in range(4):      # element by element (a slice assignment costs numba seconds of compile)
            xs[k, a] = x[a]
            for b in range(4):
                Ps[k, a, b] = P[a, b]
    return xs, Ps, d_inno, d_S, d_used


def step_grid(imu_t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices into the IMU samples that end each filter step (decimation by the nearest integer)."""
    if len(imu_t_ns) < 2:
        return np.arange(len(imu_t_ns))
    imu_rate = 1e9 * (len(imu_t_ns) - 1) / float(imu_t_ns[-1] - imu_t_ns[0])
    m = max(1, round(imu_rate / rate_hz))
    idx = np.arange(0, len(imu_t_ns), m)      # the first step is the first sample, so no DVL ping is left out
    if idx[-1] != len(imu_t_ns) - 1:
        idx = np.append(idx, len(imu_t_ns) - 1)
    return idx


def step_means(steps: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mean of ``values`` (M, ...) over each step's samples (previous step end, this step end]."""
    starts = np.concatenate([[0], steps[:-1] + 1])
    c = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
    cnt = (steps + 1 - starts).reshape((-1,) + (1,) * (values.ndim - 1))
    return (c[steps + 1] - c[starts]) / cnt


def run_speed_kf(imu_t_ns, f_xy_b, omega_z, dvl_t_ns, dvl_v_b, params: dict | None = None) -> SpeedResult:
    """Run the speed filter over a span of IMU samples.

    Parameters
    ----------
    imu_t_ns : (M,) int64 IMU sample times
    f_xy_b : (M, 2) body-frame x, y acceleration to observe (specific force plus gravity, less its mean), m/s^2
    omega_z : (M,) bias-corrected z rate, rad/s (for the rotating-frame terms)
    dvl_t_ns : (D,) int64 DVL ping times (only valid pings)
    dvl_v_b : (D, 2) DVL velocity at the reference point in b, m/s
    params : overrides of :data:`DEFAULTS`
    """
    p = {**DEFAULTS, **(params or {})}
    imu_t_ns = np.asarray(imu_t_ns, dtype=np.int64)
    if len(imu_t_ns) == 0:
        raise ValueError("no IMU samples for the speed filter")
    steps = step_grid(imu_t_ns, float(p["speed_kf_rate_hz"]))
    return run_speed_kf_steps(imu_t_ns[steps], step_means(steps, np.asarray(f_xy_b, float)),
                              step_means(steps, np.asarray(omega_z, float)), dvl_t_ns, dvl_v_b, p)


def run_speed_kf_steps(t_ns, acc, wz, dvl_t_ns, dvl_v_b, params: dict | None = None) -> SpeedResult:
    """The speed filter on inputs already averaged over its steps (``t_ns`` the step ends, ``acc`` (K, 2), ``wz`` (K,))."""
    p = {**DEFAULTS, **(params or {})}
    t_ns = np.asarray(t_ns, dtype=np.int64)
    dvl_t_ns = np.asarray(dvl_t_ns, dtype=np.int64)
    dvl_v_b = np.asarray(dvl_v_b, dtype=np.float64).reshape(-1, 2)
    keep = (dvl_t_ns >= t_ns[0]) & (dvl_t_ns <= t_ns[-1]) & np.all(np.isfinite(dvl_v_b), axis=1)
    dvl_t_ns, dvl_v_b = dvl_t_ns[keep], dvl_v_b[keep]
    dvl_step = np.searchsorted(t_ns, dvl_t_ns, "left").astype(np.int64)
    x0 = np.zeros(4)
    if len(dvl_v_b):
        x0[:2] = dvl_v_b[0]
    P0 = np.diag([1.0, 1.0, 0.1, 0.1])
    t_s = (t_ns - t_ns[0]) * 1e-9
    xs, Ps, inno, S, used = _speed_loop(
        t_s, np.ascontiguousarray(acc, dtype=np.float64), np.ascontiguousarray(wz, dtype=np.float64), dvl_step,
        np.ascontiguousarray(dvl_v_b), x0, P0,
        float(p["speed_kf_jerk_psd"]), float(p["dvl_sd_mps"]) ** 2, float(p["accel_sd_mps2"]) ** 2,
        float(p["dvl_gate_sigma"]), bool(p["accel_rotation_terms"]), float(p["accel_sd_interval_s"]))
    return SpeedResult(t_ns=t_ns, x=xs, P=Ps, dvl_t_ns=dvl_t_ns, dvl_innovation=inno, dvl_S=S, dvl_used=used)
