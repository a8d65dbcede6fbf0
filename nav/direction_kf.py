"""Method 1, first stage: the direction Kalman filter and the yaw-rate bias on the GNSS leg.

Paper section 2, Eq. 1-11. While GNSS is available, a two-state linear
Kalman filter runs at the GNSS rate (dt = 0.2 s) on

    state        x = [psi, omega]'      direction (rad), yaw rate (rad/s)
    model        psi_k = psi_k-1 + omega_k-1 dt,  omega_k = omega_k-1      (Eq. 1)
                 F = [[1, dt], [0, 1]]
    observation  z = [GNSS direction, bias-corrected gyro yaw rate]'       (Eq. 3)
                 H = I
    noise        R = diag((1.0 deg)^2, (0.02 deg/s)^2),  Q = 1e-4 I,
                 P0 = diag(10, 10)

The paper states Q and P0 without units; its sd are in degrees, so Q and P0
are read in degree units (deg^2, (deg/s)^2) and converted to radians here:
running the filter in degrees or in radians then gives the same estimates.

Choices where the paper is terse (a navigator's reading):

- "GNSS direction" is course over ground (COG), not heading: on a straight
  leg it differs from the heading by the drift (crab) angle from current and
  any residual sideslip. This filter estimates COG; Method 1 converts it to a
  heading at the outage with the DVL's drift angle (:mod:`nav.method1`).
- The bias. With the paper's parameters the filter's yaw-rate state follows
  the gyro (steady-state gain ~0.998), so a gyro bias b cannot be read off
  the filter's own yaw rate: instead it shifts the filtered direction by
  about 18 b (deg, with b in deg/s). The yaw-rate observation must therefore
  be bias-corrected *before* the filter, as the paper's wording says. The
  bias is estimated at every *gated* epoch (below) over the trailing 60 s
  window as

      b = mean(omega_gyro) - d(COG)/dt                               (cf. Eq. 13)

  i.e. the DZUPT mean of Eq. 13 with the (small) least-squares course trend
  of the GNSS direction over the window removed. Between gated epochs it is
  held. The z gyro also senses the earth rate (-Omega sin(lat), about
  -0.0024 deg/s at Tokyo) and the vertical part of the transport rate: both
  are absorbed in this bias, as they are in the paper's.
- Gate (both conditions, each over the trailing 60 s): (1) the bias-corrected
  yaw rate, averaged over ``yaw_rate_smooth_s`` (wave-induced yaw is not a
  turn), stays within 0.0025 rad/s; (2) the standard deviation of the GNSS
  direction stays within 1 deg (and the speed over ground above
  ``min_speed_mps``, below which COG means nothing). Before any bias exists,
  condition (1) cannot be judged: the first window that meets (2) bootstraps
  the bias, and condition (1) applies from then on.
- The filter's direction state is wrapped to [-pi, pi); direction innovations
  are wrapped before the update.

Outputs (:class:`DirectionResult`): the filter state and covariance at every
GNSS epoch, innovations, the gate, the bias history; and at the outage the
initial direction and the initial yaw-rate bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nav import kf_small

DEG = np.pi / 180.0

#: the paper's parameters (Eq. 1-11), SI and radians; Q and P0 read in degree units
DEFAULTS = {
    "dt_s": 0.2,            # the paper's GNSS step; the filter and its gate use the epochs' own times
    "direction_sd_deg": 1.0,
    "yaw_rate_sd_deg_s": 0.02,
    "q_deg_units": 1e-4,
    "p0_deg_units": 10.0,
    "gate_yaw_rate_rad_s": 0.0025,
    "gate_direction_sd_deg": 1.0,
    "gate_window_s": 60.0,
    "yaw_rate_smooth_s": 10.0,
    "min_speed_mps": 1.0,
}


@dataclass
class DirectionResult:
    """What the direction filter leaves at each GNSS epoch (N of them) and at the outage.

    t_ns : (N,) int64 GNSS epochs used
    x : (N, 2) filtered [direction rad, yaw rate rad/s]
    P : (N, 2, 2) filtered covariance
    innovation : (N, 2) z - H x_prior (direction wrapped), NaN where not observed
    gated : (N,) bool, both gate conditions held (bias updated)
    bias_rad_s : (N,) yaw-rate bias in use at each epoch (NaN before the first)
    direction0_rad, bias0_rad_s : at the last epoch before the outage (bias NaN if never gated)
    last_gated_ns : time of the last gated epoch (None if none)
    """

    t_ns: np.ndarray
    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    gated: np.ndarray
    bias_rad_s: np.ndarray
    direction0_rad: float
    bias0_rad_s: float
    last_gated_ns: int | None


def interval_means(t_ns: np.ndarray, values: np.ndarray, edges_ns: np.ndarray) -> np.ndarray:
    """Mean of ``values`` over the samples with edges[k-1] < t <= edges[k]; NaN where empty.

    The first interval is (edges[0] - (edges[1] - edges[0]), edges[0]].
    """
    c = np.concatenate([[0.0], np.cumsum(values)])
    lo_edges = np.empty_like(edges_ns)
    lo_edges[1:] = edges_ns[:-1]
    lo_edges[0] = edges_ns[0] - (edges_ns[1] - edges_ns[0] if len(edges_ns) > 1 else 200_000_000)
    lo = np.searchsorted(t_ns, lo_edges, "right")
    hi = np.searchsorted(t_ns, edges_ns, "right")
    n = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (c[hi] - c[lo]) / np.maximum(n, 1), np.nan)


def trailing_mean(t_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """Causal moving average over the trailing ``window_s`` seconds (time-based; by sample count when regular)."""
    n = len(t_s)
    c = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, n + 1)
    if n > 2:
        dt = (t_s[-1] - t_s[0]) / (n - 1)
        if dt > 0 and abs((t_s[-1] - t_s[0]) - dt * (n - 1)) < 0.5 * dt and np.all(np.diff(t_s[:: max(1, n // 1000)]) > 0):
            regular = abs(float(np.max(np.diff(t_s))) - dt) < 0.01 * dt
            if regular:
                w = max(1, int(np.floor(window_s / dt + 1e-9)))
                lo = np.maximum(idx - w, 0)
                return (c[idx] - c[lo]) / (idx - lo)
    lo = np.searchsorted(t_s, t_s - window_s, "right")
    return (c[idx] - c[lo]) / (idx - lo)


def window_starts(t_s: np.ndarray, window_s: float) -> tuple[np.ndarray, float]:
    """First index of each epoch's trailing window of ``window_s`` seconds, and the epochs' median interval.

    Epoch k's window holds the epochs j with ``t_k - t_j < window_s - dt/2``
    (dt the median interval): the epochs that cover ``window_s`` of time, 300
    at 5 Hz and 60 at 1 Hz for 60 s, whatever the receiver's rate.
    """
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    return np.searchsorted(t_s, t_s - (window_s - 0.5 * dt), "left"), dt


@njit(cache=True, nogil=True)
def _window_max_min(values, lo):
    n = values.shape[0]
    vmax = np.empty(n)
    vmin = np.empty(n)
    for k in range(n):
        a = values[lo[k]]
        b = a
        for j in range(lo[k] + 1, k + 1):
            a = max(a, values[j])
            b = min(b, values[j])
        vmax[k] = a
        vmin[k] = b
    return vmax, vmin


def _rolling_window_stats(t_s, cog_unwrapped, omega, lo, complete):
    """Trailing-window statistics (window k = epochs lo[k]..k): mean omega, LS slope and sd of COG, max/min omega, span.

    NaN where the window is not ``complete``.
    """
    n = len(t_s)
    idx = np.arange(1, n + 1)
    count = idx - lo
    tt = t_s - t_s[0]

    def rsum(a):
        c = np.concatenate([[0.0], np.cumsum(a)])
        return c[idx] - c[lo]
    s_t, s_y, s_tt, s_ty, s_yy = rsum(tt), rsum(cog_unwrapped), rsum(tt * tt), rsum(tt * cog_unwrapped), rsum(cog_unwrapped**2)
    with np.errstate(invalid="ignore", divide="ignore"):
        var_t = s_tt - s_t**2 / count
        cov_ty = s_ty - s_t * s_y / count
        var_y = np.maximum(s_yy - s_y**2 / count, 0.0)
        stats = {"slope": cov_ty / np.where(var_t > 0, var_t, np.nan), "cog_sd": np.sqrt(var_y / (count - 1)),
                 "omega_mean": rsum(omega) / count}
    stats["omega_max"], stats["omega_min"] = _window_max_min(np.ascontiguousarray(omega, dtype=np.float64), lo)
    stats["span"] = t_s - t_s[lo]
    return {k: np.where(complete, v, np.nan) for k, v in stats.items()}


@njit(cache=True, nogil=True)
def _direction_loop(t_s, cog, yaw_rate, geom_ok, w_mean, slope, w_max, w_min, thr, R, Q, P0, bias_init):
    n = cog.shape[0]
    xs = np.full((n, 2), np.nan)
    Ps = np.full((n, 2, 2), np.nan)
    inno = np.full((n, 2), np.nan)
    gated = np.zeros(n, dtype=np.bool_)
    bias_hist = np.full(n, np.nan)
    x = np.zeros(2)
    P = P0.copy()
    t_last = 0.0
    have_bias = not np.isnan(bias_init)
    bias = bias_init
    started = False
    for k in range(n):
        if geom_ok[k]:
            if not have_bias:
                bias = w_mean[k] - slope[k]       # bootstrap from the first steady window
                have_bias = True
            if max(w_max[k] - bias, bias - w_min[k]) < thr:
                bias = w_mean[k] - slope[k]       # cf. Eq. 13: window mean minus course trend
                gated[k] = True
        bias_hist[k] = bias if have_bias else np.nan
        z_dir = cog[k]
        z_rate = yaw_rate[k] - (bias if have_bias else 0.0)
        if np.isnan(z_dir):
            continue
        dt = t_s[k] - t_last                                               # 0.2 s at 5 Hz
        t_last = t_s[k]
        if not started:
            x[0] = z_dir
            x[1] = 0.0 if np.isnan(z_rate) else z_rate
            started = True
        else:
            # Eq. 1-2: x = F x, P = F P F' + Q with F = [[1, dt], [0, 1]]
            x[0] += x[1] * dt
            p00, p01, p11 = P[0, 0], P[0, 1], P[1, 1]
            P[0, 0] = p00 + 2.0 * dt * p01 + dt * dt * p11 + Q[0, 0]
            P[0, 1] = p01 + dt * p11 + Q[0, 1]
            P[1, 0] = P[0, 1]
            P[1, 1] = p11 + Q[1, 1]
            # Eq. 3-11 with H = I and diagonal R: the direction, then the yaw rate (the same as the joint update)
            y0 = (z_dir - x[0] + np.pi) % (2.0 * np.pi) - np.pi
            inno[k, 0] = y0
            if not np.isnan(z_rate):
                inno[k, 1] = z_rate - x[1]
            kf_small.update_component(x, P, kf_small.I0, y0, R[0, 0])
            if not np.isnan(z_rate):
                kf_small.update_component(x, P, kf_small.I1, z_rate - x[1], R[1, 1])
            x[0] = (x[0] + np.pi) % (2.0 * np.pi) - np.pi
        # element by element: a slice assignment here costs numba seconds of compile time
        xs[k, 0] = x[0]
        xs[k, 1] = x[1]
        Ps[k, 0, 0] = P[0, 0]
        Ps[k, 0, 1] = P[0, 1]
        Ps[k, 1, 0] = P[1, 0]
        Ps[k, 1, 1] = P[1, 1]
    return xs, Ps, inno, gated, bias_hist


def run_direction_kf(gnss_t_ns, course_rad, speed_mps, imu_t_ns, omega_z, params: dict | None = None,
                     bias_init_rad_s: float = np.nan) -> DirectionResult:
    """Run the direction filter over the GNSS-available epochs.

    Parameters
    ----------
    gnss_t_ns : (N,) int64 GNSS velocity epochs (strictly before the outage)
    course_rad : (N,) course over ground, rad (any wrap)
    speed_mps : (N,) speed over ground, m/s
    imu_t_ns : (M,) int64 IMU sample times
    omega_z : (M,) raw z (down) gyro rate, rad/s
    params : overrides of :data:`DEFAULTS`
    bias_init_rad_s : a bias known beforehand (NaN: bootstrap it from the data)
    """
    p = {**DEFAULTS, **(params or {})}
    gnss_t_ns = np.asarray(gnss_t_ns, dtype=np.int64)
    n = len(gnss_t_ns)
    if n < 2:
        raise ValueError("the direction filter needs at least two GNSS velocity epochs")
    t_s = (gnss_t_ns - gnss_t_ns[0]) * 1e-9
    imu_t_s = (np.asarray(imu_t_ns, dtype=np.int64) - gnss_t_ns[0]) * 1e-9
    # gyro yaw rate averaged over each GNSS interval, and smoothed against wave yaw
    yaw_rate = interval_means(np.asarray(imu_t_ns), omega_z, gnss_t_ns)
    smooth = trailing_mean(imu_t_s, omega_z, p["yaw_rate_smooth_s"])
    yaw_smooth = np.interp(t_s, imu_t_s, smooth, left=np.nan, right=np.nan)
    cog = np.where(speed_mps >= p["min_speed_mps"], course_rad, np.nan)
    cog_unwrapped = np.unwrap(np.where(np.isnan(cog), np.nan_to_num(course_rad), cog))
    # the gate's windows in seconds (issue 10: counted in samples of a fixed 0.2 s, 1 Hz GNSS never gated)
    window_s = float(p["gate_window_s"])
    lo, dt = window_starts(t_s, window_s)
    count = np.arange(1, n + 1) - lo
    # a window is complete when the data reach back over all of it and it has no gap of more than a second
    complete = ((t_s >= window_s - 1.5 * dt) & (count >= 2)
                & (np.abs(count * dt - window_s) <= max(1.0, 2 * dt)))
    st = _rolling_window_stats(t_s, cog_unwrapped, np.nan_to_num(yaw_smooth, nan=1e9), lo, complete)
    c_slow = np.concatenate([[0], np.cumsum(speed_mps < p["min_speed_mps"])])
    slow = (c_slow[1:] - c_slow[lo]) > 0
    c = np.concatenate([[0.0], np.cumsum(np.nan_to_num(yaw_rate))])
    win_mean_rate = np.where(complete, (c[1:] - c[lo]) / count, np.nan)
    geom_ok = complete & ~slow & (st["cog_sd"] <= p["gate_direction_sd_deg"] * DEG) & np.isfinite(win_mean_rate)
    geom_ok &= np.isfinite(st["omega_max"]) & (st["omega_max"] < 1e8)
    R = np.diag([(p["direction_sd_deg"] * DEG) ** 2, (p["yaw_rate_sd_deg_s"] * DEG) ** 2])
    Q = p["q_deg_units"] * DEG**2 * np.eye(2)
    P0 = p["p0_deg_units"] * DEG**2 * np.eye(2)
    xs, Ps, inno, gated, bias_hist = _direction_loop(
        t_s, cog.astype(np.float64), yaw_rate.astype(np.float64), geom_ok,
        np.nan_to_num(win_mean_rate), np.nan_to_num(st["slope"]), np.nan_to_num(st["omega_max"]),
        np.nan_to_num(st["omega_min"]), float(p["gate_yaw_rate_rad_s"]), R, Q, P0, float(bias_init_rad_s))
    valid = np.flatnonzero(np.isfinite(xs[:, 0]))
    if len(valid) == 0:
        raise ValueError("no usable GNSS direction before the outage (speed over ground too low?)")
    last = valid[-1]
    gi = np.flatnonzero(gated)
    return DirectionResult(
        t_ns=gnss_t_ns, x=xs, P=Ps, innovation=inno, gated=gated, bias_rad_s=bias_hist,
        direction0_rad=float(xs[last, 0]),
        bias0_rad_s=float(bias_hist[-1]) if len(gi) else float("nan"),
        last_gated_ns=int(gnss_t_ns[gi[-1]]) if len(gi) else None,
    )
