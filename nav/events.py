"""Events found in a trial's data, each with the evidence that found it.

    find_events(trial, gaps=None, config=None) -> list[Event]

Pure functions on a :class:`nav.dataset.Trial`'s arrays; ``seatrial events``
turns the result into annotations. The detectors, and what each reports as
evidence (``Event.evidence``, numbers in SI units and degrees where named):

- ``dvl-bottom-lock-lost``: a run of DVL pings without bottom lock, from the
  first unlocked ping to the next locked one (``pings``, ``duration_s``).
- ``dvl-jump``: a locked ping whose bottom-track velocity (x, y of d) is
  more than ``dvl_jump_mps`` from the median of the locked pings around it
  (``window`` each side) and more than ``dvl_jump_sigma`` times their robust
  spread (``jump_mps``, ``sd_mps``); consecutive pings make one event.
- ``gnss-fix-degraded``: fixes whose quality is below the trial's usual
  (most common) quality (``from_quality``, ``to_quality``, ``fixes``).
- ``gnss-position-jump``: a fix whose position is more than
  ``position_jump_m`` from where the previous two fixes put it (constant
  velocity), while the next fix agrees with it (a step, not an outlier
  that comes back) or not (``jump_m``, ``outlier``).
- ``turn``: heading changing faster than ``turn_rate_deg_s`` for at least
  ``turn_min_s`` and by at least ``turn_min_deg`` in total; the angle is the
  change of the mean heading over ``turn_settle_s`` before and after
  (``angle_deg``, positive to starboard; ``peak_rate_deg_s``). From the
  gyrocompass, else the IMU's yaw rate.
- ``device-gap``: the gaps ``seatrial info`` finds (passed in as ``gaps``).
- ``clock-step``: the recorder's clock model (``/recorder/clock``, passed in
  as ``clock``) jumping by more than ``clock_step_s`` from what its previous
  offset and drift predict (``step_s``, ``source``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

DEFAULTS = {
    "dvl_jump_mps": 0.55,
    "dvl_jump_sigma": 3.0,
    "dvl_window": 7,
    "position_jump_m": 10.0,
    "turn_rate_deg_s": 0.5,
    "turn_min_s": 10.0,
    "turn_min_deg": 20.0,
    "turn_join_s": 10.0,
    "turn_smooth_s": 5.0,
    "turn_settle_s": 5.0,
    "clock_step_s": 0.005,
}

EARTH_RADIUS_M = 6_371_000.0


@dataclass
class Event:
    """What was found, when (int ns UTC), a sentence for a person and the numbers behind it."""

    label: str
    start_ns: int
    end_ns: int
    text: str
    evidence: dict[str, Any] = field(default_factory=dict)


def find_events(trial, gaps: dict[str, list] | None = None, config: dict | None = None,
                clock: dict[str, np.ndarray] | None = None) -> list[Event]:
    """Every event of the trial, sorted by start time; see the module docstring.

    ``clock``: the ``/recorder/clock`` columns ``t_ns``, ``reference_monotonic_ns``,
    ``offset_ns``, ``drift_ppb``, ``source`` (arrays), when the file has them.
    """
    cfg = {**DEFAULTS, **(config or {})}
    out: list[Event] = []
    dvl = trial.streams.get("dvl")
    if dvl:
        out += bottom_lock_events(dvl["t_ns"], dvl["bottom_lock"])
        out += dvl_jumps(dvl["t_ns"], dvl["v_d"], dvl["bottom_lock"], cfg)
    fix = trial.streams.get("gnss_fix")
    if fix:
        out += fix_quality_events(fix["t_ns"], fix["quality"])
        out += position_jumps(fix["t_ns"], fix["lat_rad"], fix["lon_rad"], cfg)
    heading = trial.streams.get("heading")
    imu = trial.streams.get("imu")
    if heading and np.count_nonzero(heading["valid"]) > 10:
        ok = heading["valid"]
        out += turns(heading["t_ns"][ok], np.unwrap(heading["heading_rad"][ok]), cfg, source="gyrocompass")
    elif imu:
        t = imu["t_ns"]
        dt = np.diff(t) * 1e-9
        yaw = np.concatenate([[0.0], np.cumsum(imu["omega_ib_b"][1:, 2] * dt)])  # FRD z down: + to starboard
        out += turns(t, yaw, cfg, source="imu yaw rate")
    if clock is not None and len(clock["t_ns"]) > 1:
        out += clock_steps(clock, cfg)
    for topic, gs in (gaps or {}).items():
        for g in gs:
            out.append(Event("device-gap", int(g["start_ns"]), int(g["end_ns"]),
                             f"{topic}: no message for {g['duration_s']:.1f} s",
                             {"topic": topic, "duration_s": round(float(g["duration_s"]), 3)}))
    out.sort(key=lambda e: (e.start_ns, e.label))
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def bottom_lock_events(t_ns: np.ndarray, lock: np.ndarray) -> list[Event]:
    out = []
    for i, j in _runs(~np.asarray(lock, bool)):
        end = int(t_ns[j + 1]) if j + 1 < len(t_ns) else int(t_ns[j])
        regained = j + 1 < len(t_ns)
        dur = (end - int(t_ns[i])) * 1e-9
        text = (f"bottom lock lost for {dur:.1f} s ({j - i + 1} pings), regained" if regained
                else f"bottom lock lost ({j - i + 1} pings), not regained before the end")
        out.append(Event("dvl-bottom-lock-lost", int(t_ns[i]), end, text,
                         {"pings": int(j - i + 1), "duration_s": round(dur, 3), "regained": bool(regained)}))
    return out


def dvl_jumps(t_ns, v_d, lock, cfg) -> list[Event]:
    idx = np.flatnonzero(np.asarray(lock, bool))
    if idx.size < 2 * cfg["dvl_window"] + 1:
        return []
    v = np.asarray(v_d)[idx, :2]
    w = int(cfg["dvl_window"])
    n = len(idx)
    flag = np.zeros(n, bool)
    size = np.zeros(n)
    spread = np.zeros(n)
    for k in range(n):
        lo, hi = max(0, k - w), min(n, k + w + 1)
        nb = np.concatenate([v[lo:k], v[k + 1:hi]])
        med = np.median(nb, axis=0)
        resid = np.linalg.norm(nb - med, axis=1)
        sd = np.median(resid) / math.sqrt(2 * math.log(2))  # median of a 2-D normal residual (Rayleigh) -> per-axis sd
        d = float(np.linalg.norm(v[k] - med))
        size[k], spread[k] = d, sd
        flag[k] = d > cfg["dvl_jump_mps"] and d > cfg["dvl_jump_sigma"] * sd
    out = []
    for i, j in _runs(flag):
        a, b = idx[i], idx[j]
        peak = float(size[i:j + 1].max())
        out.append(Event("dvl-jump", int(t_ns[a]), int(t_ns[b]),
                         f"bottom-track velocity off its neighbours by {peak:.2f} m/s ({j - i + 1} pings)",
                         {"jump_mps": round(peak, 3), "sd_mps": round(float(np.median(spread[i:j + 1])), 3),
                          "pings": int(j - i + 1)}))
    return out


def fix_quality_events(t_ns, quality) -> list[Event]:
    q = np.asarray(quality, np.int64)
    if q.size == 0:
        return []
    usual = int(np.bincount(q).argmax())
    rank = _quality_rank(q)
    worse = rank < _quality_rank(np.array([usual]))[0]
    out = []
    for i, j in _runs(worse):
        end = int(t_ns[j + 1]) if j + 1 < len(t_ns) else int(t_ns[j])
        low = int(q[i:j + 1][np.argmin(rank[i:j + 1])])
        out.append(Event("gnss-fix-degraded", int(t_ns[i]), end,
                         f"fix quality {_QUALITY_NAMES.get(usual, usual)} -> {_QUALITY_NAMES.get(low, low)} "
                         f"for {(end - int(t_ns[i])) * 1e-9:.1f} s ({j - i + 1} fixes)",
                         {"from_quality": usual, "to_quality": low, "fixes": int(j - i + 1)}))
    return out


#: FixQuality values, best last (RTK fixed > float > DGPS > PPS/SPS > dead reckoning > none)
_QUALITY_ORDER = {0: 0, 6: 1, 1: 2, 3: 2, 2: 3, 5: 4, 4: 5}
_QUALITY_NAMES = {0: "none", 1: "SPS", 2: "DGPS", 3: "PPS", 4: "RTK fixed", 5: "RTK float", 6: "dead reckoning"}


def _quality_rank(q: np.ndarray) -> np.ndarray:
    return np.array([_QUALITY_ORDER.get(int(x), 0) for x in q])


def position_jumps(t_ns, lat_rad, lon_rad, cfg) -> list[Event]:
    n = len(t_ns)
    if n < 4:
        return []
    lat0 = float(np.median(lat_rad))
    north = (np.asarray(lat_rad) - lat0) * EARTH_RADIUS_M
    east = (np.asarray(lon_rad) - float(np.median(lon_rad))) * EARTH_RADIUS_M * math.cos(lat0)
    p = np.column_stack([north, east])
    t = np.asarray(t_ns, np.int64)
    out = []
    k = 2
    while k < n:
        dt1 = (t[k - 1] - t[k - 2]) * 1e-9
        dt = (t[k] - t[k - 1]) * 1e-9
        if dt1 <= 0 or dt <= 0:
            k += 1
            continue
        pred = p[k - 1] + (p[k - 1] - p[k - 2]) * (dt / dt1)
        miss = float(np.linalg.norm(p[k] - pred))
        if miss > cfg["position_jump_m"]:
            back = k + 1 < n and float(np.linalg.norm(p[k + 1] - (p[k - 1] + (p[k - 1] - p[k - 2]) * ((t[k + 1] - t[k - 1]) * 1e-9 / dt1)))) < cfg["position_jump_m"]
            out.append(Event("gnss-position-jump", int(t[k]), int(t[k]),
                             f"position {miss:.1f} m from where the previous fixes put it"
                             + (" (one fix, the next agrees with the track again)" if back else " (the track continues from it)"),
                             {"jump_m": round(miss, 2), "outlier": bool(back)}))
            k += 3 if back else 2  # let the constant-velocity prediction settle past the jump
            continue
        k += 1
    return out


def turns(t_ns, yaw_rad, cfg, source: str) -> list[Event]:
    """Turns from an unwrapped heading (rad, + to starboard) sampled at t_ns."""
    t = np.asarray(t_ns, np.int64)
    if t.size < 10:
        return []
    ts = (t - t[0]) * 1e-9
    # rate by a least-squares slope over turn_smooth_s (robust to heading noise)
    half = cfg["turn_smooth_s"] / 2
    lo = np.searchsorted(ts, ts - half, "left")
    hi = np.searchsorted(ts, ts + half, "right")
    c = np.concatenate([[0.0], np.cumsum(ts)])
    cy = np.concatenate([[0.0], np.cumsum(yaw_rad)])
    ctt = np.concatenate([[0.0], np.cumsum(ts * ts)])
    cty = np.concatenate([[0.0], np.cumsum(ts * yaw_rad)])
    m = (hi - lo).astype(float)
    st, sy, stt, sty = c[hi] - c[lo], cy[hi] - cy[lo], ctt[hi] - ctt[lo], cty[hi] - cty[lo]
    den = m * stt - st * st
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(den > 0, (m * sty - st * sy) / den, 0.0)
    fast = np.abs(rate) > math.radians(cfg["turn_rate_deg_s"])
    runs = _runs(fast)
    # join runs in the same direction separated by a short lull
    joined: list[list[int]] = []
    for i, j in runs:
        if joined and ts[i] - ts[joined[-1][1]] < cfg["turn_join_s"] and np.sign(rate[i]) == np.sign(rate[joined[-1][1]]):
            joined[-1][1] = j
        else:
            joined.append([i, j])
    out = []
    settle = cfg["turn_settle_s"]
    for i, j in joined:
        if ts[j] - ts[i] < cfg["turn_min_s"]:
            continue
        before = (ts >= ts[i] - settle) & (ts < ts[i])
        after = (ts > ts[j]) & (ts <= ts[j] + settle)
        y0 = float(np.mean(yaw_rad[before])) if before.any() else float(yaw_rad[i])
        y1 = float(np.mean(yaw_rad[after])) if after.any() else float(yaw_rad[j])
        angle = math.degrees(y1 - y0)
        if abs(angle) < cfg["turn_min_deg"]:
            continue
        peak = math.degrees(float(rate[i:j + 1][np.argmax(np.abs(rate[i:j + 1]))]))
        side = "starboard" if angle > 0 else "port"
        out.append(Event("turn", int(t[i]), int(t[j]),
                         f"turn {abs(angle):.0f} deg to {side} at up to {abs(peak):.1f} deg/s ({source})",
                         {"angle_deg": round(angle, 2), "peak_rate_deg_s": round(peak, 3), "source": source}))
    return out


def clock_steps(clock: dict[str, np.ndarray], cfg) -> list[Event]:
    """Jumps of the recorder's clock model beyond what its offset and drift predict."""
    ref = np.asarray(clock["reference_monotonic_ns"], np.int64)
    off = np.asarray(clock["offset_ns"], np.int64)
    drift = np.asarray(clock["drift_ppb"], np.float64)
    t = np.asarray(clock["t_ns"], np.int64)
    out = []
    for k in range(1, len(t)):
        predicted = off[k - 1] + drift[k - 1] * 1e-9 * (ref[k] - ref[k - 1])
        step = (off[k] - predicted) * 1e-9
        if abs(step) > cfg["clock_step_s"]:
            src = str(clock["source"][k])
            out.append(Event("clock-step", int(t[k]), int(t[k]),
                             f"recorder clock stepped by {step:+.3f} s ({src})", {"step_s": round(float(step), 6), "source": src}))
    return out
