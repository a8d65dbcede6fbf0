"""Method 1: the slip (drift) angle from the yaw rate.

A turning ship does not move where its bow points: its velocity over ground
lies outside the turn, by a drift angle that grows with the rate of turn. The
paper observed a maximum of about 7 deg in a 180-degree turn and corrects the
direction of motion with a slip angle modelled from the yaw rate:

    beta = -k * omega_lp                (rad; omega_lp the low-passed, bias-corrected yaw rate)
    direction of motion = heading + beta

The sign: turning to starboard (omega > 0) the ship slides to port of its bow
(course over ground less than the heading), so ``beta < 0`` (``slip_sign``
-1, the physical convention; ``truth/sideslip`` in the simulator is course
minus heading with the same sign).

Scaling (the paper's "observed maximum"): a 180-degree turn is made at the
ship's full rate of turn ``omega_full``, and k is chosen so that the model's
slip angle at the end of such a turn is ``slip_max_deg`` (7 deg):
``k = slip_max / (omega_full (1 - exp(-pi / (omega_full lag))))``
(:func:`gain_for_half_turn`). ``omega_full`` is read from the data, as the
peak yaw rate (2 s average) over the turns of 90 degrees or more made while
GNSS was still available (:func:`calibrate_full_rate`), or taken from the
config (``slip_full_rate_deg_s``). The drift builds up with the ship's
dynamics, so the yaw rate is low-passed with a first-order lag ``slip_lag_s``
(15 s by default; 0 = an instantaneous model) before scaling.
"""

from __future__ import annotations

import numpy as np
from numba import njit

DEG = np.pi / 180.0

DEFAULTS = {
    "slip": True,
    "slip_max_deg": 7.0,
    "slip_sign": -1.0,
    "slip_lag_s": 15.0,
    "slip_full_rate_deg_s": None,
    "slip_min_turn_deg": 90.0,
}


@njit(cache=True, nogil=True)
def lowpass(t_s, x, tau_s):
    """First-order lag (exact discretization for a piecewise-constant input)."""
    y = np.empty_like(x)
    if x.shape[0] == 0:
        return y
    y[0] = x[0]
    if tau_s <= 0.0:
        return x.copy()
    for k in range(1, x.shape[0]):
        a = np.exp(-(t_s[k] - t_s[k - 1]) / tau_s)
        y[k] = a * y[k - 1] + (1.0 - a) * x[k]
    return y


@njit(cache=True, nogil=True)
def lowpass_block(t_s, x, tau_s, y_prev, t_prev):
    """:func:`lowpass` over one block, resumed after the output ``y_prev`` at ``t_prev`` (same numbers)."""
    if tau_s <= 0.0:
        return x.copy()
    y = np.empty_like(x)
    for k in range(x.shape[0]):
        a = np.exp(-(t_s[k] - (t_s[k - 1] if k > 0 else t_prev)) / tau_s)
        y[k] = a * (y[k - 1] if k > 0 else y_prev) + (1.0 - a) * x[k]
    return y


def turns(t_s: np.ndarray, rate: np.ndarray, threshold_rad_s: float = 0.3 * DEG):
    """Contiguous spans where |rate| exceeds the threshold: list of (i0, i1, heading change rad, peak |rate|)."""
    on = np.abs(rate) > threshold_rad_s
    if not on.any():
        return []
    d = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out = []
    dt = np.diff(t_s, prepend=t_s[0])
    for i0, i1 in zip(starts, ends):
        change = float(np.sum(rate[i0:i1] * dt[i0:i1]))
        out.append((int(i0), int(i1), change, float(np.max(np.abs(rate[i0:i1])))))
    return out


def calibrate_full_rate(t_s: np.ndarray, rate_lp: np.ndarray, min_turn_deg: float = 90.0) -> float | None:
    """Peak |rate_lp| (rad/s) over the turns of at least ``min_turn_deg``; None if there is none."""
    peaks = [peak for _, _, change, peak in turns(t_s, rate_lp) if abs(change) >= min_turn_deg * DEG]
    return max(peaks) if peaks else None


def gain_for_half_turn(full_rate_rad_s: float, max_rad: float, lag_s: float) -> float:
    """k (s) such that a 180-degree turn at the full rate peaks at ``max_rad``.

    A turn of pi rad at the rate w lasts pi / w; the first-order lag's output
    reaches ``w (1 - exp(-pi / (w lag)))`` at its end, the slip angle's peak.
    """
    w = float(full_rate_rad_s)
    reach = 1.0 - np.exp(-np.pi / (w * lag_s)) if lag_s > 0 else 1.0
    return float(max_rad) / (w * reach)


def slip_angle(rate_lp: np.ndarray, gain_s: float, sign: float = -1.0) -> np.ndarray:
    """beta = sign * gain * rate (rad), the slip-angle model."""
    return sign * gain_s * np.asarray(rate_lp)
