"""Method 1, second stage: heading integration with DZUPT bias updates (paper Eq. 12-14).

During the outage the heading is the integral of the bias-corrected z gyro at
the IMU rate (100 Hz):

    psi_k = psi_k-1 + (omega_z,k - b) dt_k                              (Eq. 12)

with ``dt_k = t_k - t_k-1`` (the sample at k stands for the interval that
ends at k), starting from the direction filter's heading at the outage.

DZUPT ("dynamic zero update", Eq. 13-14): a ship on a straight leg does not
turn, so whatever the gyro reads there is bias. When the bias-corrected yaw
rate stays below 0.0025 rad/s for a whole 60 s window, the window's mean raw
rate becomes the new bias,

    b = (1/N) sum_{i in window} omega_z,i                             (Eq. 13)
    omega_z,k - b  is used from the end of the window on              (Eq. 14)

Choices (documented for the navigator):

- "Yaw rate below 0.0025 rad/s" is judged on the bias-corrected rate averaged
  over the trailing ``smooth_s`` seconds, because the ship's wave-induced yaw
  (a few tenths of a degree at 5-10 s periods) makes single 100 Hz samples
  exceed the threshold on a perfectly straight leg.
- Windows do not overlap: after an update the next window starts afresh, so a
  long straight leg gives one update per minute. Any sample above the
  threshold restarts the window. The update is causal: the heading over the
  window itself was integrated with the old bias (a real-time navigator has
  no other), the new bias applies from the window's end.
- Which mean (``dzupt_average``). ``"window"``: the 60 s window's own mean,
  Eq. 13 read literally. ``"leg"`` (default): the mean over all the straight
  windows of the current leg so far (the first update of a leg is exactly the
  60 s mean; a sample above the threshold ends the leg). The ship's
  wave-induced yaw (0.1 deg at 9-14 s periods) does not average out in 60 s:
  a window's mean is off by up to (yaw change over the window) / 60 s, about
  0.004 deg/s, and that error is then integrated over the next turn, one to
  two minutes. A navigator averages the whole straight leg: on the default
  trial (seeds 1-5) this halves the heading error and the final horizontal
  error (docs/nav.md).
- DZUPT cannot tell a very slow steady turn (below 0.14 deg/s) from a bias:
  such a turn is absorbed into the bias, the known weakness of the method.

Everything runs in one compiled loop (numba) over the IMU samples, resumable over blocks
(:func:`new_state`: the state it carries in and out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

DEFAULTS = {
    "dzupt_threshold_rad_s": 0.0025,
    "dzupt_window_s": 60.0,
    "dzupt_smooth_s": 10.0,
    "dzupt_enabled": True,
    "dzupt_average": "leg",
}

#: most DZUPT windows one run can record (one a minute: 10 days)
MAX_WINDOWS = 16384


@dataclass
class HeadingResult:
    """Heading over the outage at the IMU rate and the DZUPT windows.

    heading_rad : (M,) wrapped to [-pi, pi)
    heading_unwrapped_rad : (M,) the same, continuous
    bias_rad_s : (M,) bias in use at each sample
    rate_rad_s : (M,) bias-corrected smoothed yaw rate that DZUPT judged
    windows_start_ns, windows_end_ns : (W,) int64
    windows_bias_rad_s : (W,) the new bias each window set (Eq. 13)
    windows_prev_bias_rad_s : (W,) the bias it replaced
    """

    heading_rad: np.ndarray
    heading_unwrapped_rad: np.ndarray
    bias_rad_s: np.ndarray
    rate_rad_s: np.ndarray
    windows_start_ns: np.ndarray
    windows_end_ns: np.ndarray
    windows_bias_rad_s: np.ndarray
    windows_prev_bias_rad_s: np.ndarray


def new_state(heading0_rad: float, bias0_rad_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The loop's state before the first sample: floats [psi, bias, window start time, window sum, leg sum,
    last sample time], ints [window start index, window count, leg count, samples seen, windows so far]."""
    return (np.array([float(heading0_rad), float(bias0_rad_s), 0.0, 0.0, 0.0, 0.0]),
            np.zeros(5, dtype=np.int64))


@njit(cache=True, nogil=True)
def _heading_loop(t_s, omega, smooth_raw, st, sti, thr, window_s, enabled, max_windows, leg_mean):
    """Eq. 12-14 over one block of samples, resumable: ``st``, ``sti`` (:func:`new_state`) are carried in
    and out in place. Window indices count samples from the first one ever given."""
    n = t_s.shape[0]
    psi = np.empty(n)
    bias = np.empty(n)
    rate = np.empty(n)
    w_start = np.empty(n, dtype=np.int64)
    w_end = np.empty(n, dtype=np.int64)
    w_bias = np.empty(n)
    w_prev = np.empty(n)
    nw = 0
    p, b, win_start_t, win_sum, leg_sum, t_prev = st[0], st[1], st[2], st[3], st[4], st[5]
    win_start, win_n, leg_n, seen, total = sti[0], sti[1], sti[2], sti[3], sti[4]
    for k in range(n):
        if seen + k > 0:
            p += (omega[k] - b) * (t_s[k] - (t_s[k - 1] if k > 0 else t_prev))   # Eq. 12
        psi[k] = p
        bias[k] = b
        r = smooth_raw[k] - b
        rate[k] = r
        if not enabled:
            continue
        if abs(r) < thr:
            if win_n == 0:
                win_start = seen + k
                win_start_t = t_s[k]
            win_sum += omega[k]
            win_n += 1
            if t_s[k] - win_start_t >= window_s and total < max_windows:
                w_start[nw] = win_start
                w_end[nw] = seen + k
                w_prev[nw] = b
                leg_sum += win_sum
                leg_n += win_n
                if leg_mean:
                    b = leg_sum / leg_n                             # Eq. 13 over the leg's windows
                else:
                    b = win_sum / win_n                             # Eq. 13
                w_bias[nw] = b
                nw += 1
                total += 1
                win_n = 0
                win_sum = 0.0
        else:
            win_n = 0
            win_sum = 0.0
            leg_sum = 0.0
            leg_n = 0
    st[0], st[1], st[2], st[3], st[4] = p, b, win_start_t, win_sum, leg_sum
    if n:
        st[5] = t_s[n - 1]
    sti[0], sti[1], sti[2], sti[3], sti[4] = win_start, win_n, leg_n, seen + n, total
    return psi, bias, rate, w_start[:nw], w_end[:nw], w_bias[:nw], w_prev[:nw]


def integrate_heading(t_ns, omega_z, heading0_rad: float, bias0_rad_s: float, params: dict | None = None) -> HeadingResult:
    """Integrate the z gyro from ``heading0_rad`` with DZUPT bias updates (Eq. 12-14).

    Parameters
    ----------
    t_ns : (M,) int64 IMU sample times over the outage (the first is the start)
    omega_z : (M,) raw z gyro rate, rad/s
    heading0_rad : heading at t_ns[0], rad
    bias0_rad_s : initial yaw-rate bias (from the direction filter stage), rad/s
    params : overrides of :data:`DEFAULTS`
    """
    from nav.direction_kf import trailing_mean

    p = {**DEFAULTS, **(params or {})}
    t_ns = np.asarray(t_ns, dtype=np.int64)
    omega_z = np.asarray(omega_z, dtype=np.float64)
    if len(t_ns) == 0:
        raise ValueError("no IMU samples over the outage")
    t_s = (t_ns - t_ns[0]) * 1e-9
    smooth = trailing_mean(t_s, omega_z, float(p["dzupt_smooth_s"])) if p["dzupt_smooth_s"] > 0 else omega_z
    st, sti = new_state(heading0_rad, bias0_rad_s)
    psi, bias, rate, ws, we, wb, wp = _heading_loop(
        t_s, omega_z, smooth, st, sti, float(p["dzupt_threshold_rad_s"]),
        float(p["dzupt_window_s"]), bool(p["dzupt_enabled"]), MAX_WINDOWS, p["dzupt_average"] == "leg")
    return HeadingResult(
        heading_rad=(psi + np.pi) % (2 * np.pi) - np.pi, heading_unwrapped_rad=psi, bias_rad_s=bias, rate_rad_s=rate,
        windows_start_ns=t_ns[ws], windows_end_ns=t_ns[we], windows_bias_rad_s=wb, windows_prev_bias_rad_s=wp)
