"""Decimation of long series for plots and recordings: bin means with min/max envelopes.

A 24-hour trial has 8.6 million IMU samples; neither a Matplotlib figure nor
the Rerun viewer can show them one by one, and thinning by taking every n-th
sample hides the spikes a reviewer looks for. `envelope` cuts the series into
equal-time bins and keeps, per bin, the time of its centre, the mean, and the
minimum and maximum, so a plot of the mean inside a min/max band shows every
excursion at a resolution a person can use.

Series short enough to show as they are (at most ``max_points`` samples) come
back unchanged, with min = max = the value.

A long series is binned a piece at a time (:data:`PIECE_ROWS` rows, each
piece ending where a bin ends, so every bin is reduced as the whole series'
would be: the same values), the pages read of a series on disk let go after
each piece: a day's series costs a piece's temporaries, not ten copies of it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from nav.spill import release_mapped

#: the rows of a piece of a long series binned at a time (its temporaries: about ten arrays of a piece)
PIECE_ROWS = 1 << 18


class Envelope(NamedTuple):
    """A decimated series: per bin, centre time, mean, min and max (NaN-free bins only)."""

    t: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    decimated: bool


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = 4000) -> Envelope:
    """Bin ``y`` over ``t`` into at most ``max_points`` equal-time bins.

    ``t`` is increasing (any unit; int64 nanoseconds keep their dtype in the
    bin centres as float64). NaN samples are left out of their bin; a bin with
    no finite sample is dropped. ``y`` may be 2-D (samples x columns): the bins
    are shared and each column gets its own mean, min and max.
    """
    t = np.asarray(t)
    y = np.asarray(y, dtype=np.float64)
    if y.shape[0] != t.shape[0]:
        raise ValueError(f"envelope: {t.shape[0]} times but {y.shape[0]} values")
    if max_points < 1:
        raise ValueError("envelope: max_points must be at least 1")
    if t.size <= max_points:
        return Envelope(t.astype(np.float64), y, y, y, False)
    t0, t1 = float(t[0]), float(t[-1])
    span = t1 - t0
    if not span > 0:
        return Envelope(t[:1].astype(np.float64), np.nanmean(y[:1], axis=0, keepdims=True), y[:1], y[:1], True)
    n = t.shape[0]
    if n <= PIECE_ROWS:
        return _bins(t, y, t0, span, max_points)
    parts, a = [], 0
    while a < n:       # pieces that end where a bin ends: each bin's reductions are the whole series' own
        b = min(a + PIECE_ROWS, n)
        while b < n:
            ext = _bin_index(t[b - 1:b + PIECE_ROWS], t0, span, max_points)
            change = np.flatnonzero(ext[1:] != ext[0])
            if change.size:
                b += int(change[0])
                break
            b = min(b + PIECE_ROWS, n)
        parts.append(_bins(t[a:b], y[a:b], t0, span, max_points))
        a = b
        release_mapped()   # a series on disk (a streamed replay's): the pages of this piece let go
    return Envelope(*(np.concatenate([getattr(e, f) for e in parts]) for f in ("t", "mean", "lo", "hi")), True)


def _bin_index(t, t0: float, span: float, max_points: int) -> np.ndarray:
    """The bin of each time (of ``max_points`` equal bins from ``t0`` over ``span``)."""
    return np.minimum(((np.asarray(t).astype(np.float64) - t0) / span * max_points).astype(np.int64), max_points - 1)


def _bins(t, y, t0: float, span: float, max_points: int) -> Envelope:
    """:func:`envelope`'s bins of the rows ``t``, ``y`` (whole bins: a bin starts at the first row)."""
    y = np.asarray(y, dtype=np.float64)
    idx = _bin_index(t, t0, span, max_points)
    # Bin boundaries in sample index: t is increasing, so every bin is one run.
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    two_d = y.ndim == 2
    yy = y if two_d else y[:, None]
    finite = np.isfinite(yy)
    cnt = np.add.reduceat(finite.astype(np.int64), starts, axis=0)
    ssum = np.add.reduceat(np.where(finite, yy, 0.0), starts, axis=0)
    lo = np.minimum.reduceat(np.where(finite, yy, np.inf), starts, axis=0)
    hi = np.maximum.reduceat(np.where(finite, yy, -np.inf), starts, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = ssum / cnt
    keep = (cnt > 0).any(axis=1)
    empty = cnt == 0
    mean[empty] = np.nan
    lo[empty] = np.nan
    hi[empty] = np.nan
    centre = t0 + (idx[starts] + 0.5) * span / max_points
    mean, lo, hi, centre = mean[keep], lo[keep], hi[keep], centre[keep]
    if not two_d:
        mean, lo, hi = mean[:, 0], lo[:, 0], hi[:, 0]
    return Envelope(centre, mean, lo, hi, True)
