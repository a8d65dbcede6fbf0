"""The measurement event table: every measurement of a run in the order the filter takes them (STYLE 13).

Built once from the times of each kind, as pyins merges its measurement
times: one row per measurement, ``(t, i, kind, row, snap)``:

======== ================================================================
``t``    measurement time, s from the trial's t0
``i``    the IMU sample that closes it: the first sample after the
         alignment with ``t_imu >= t`` (the filter propagates to that
         sample and then takes the measurement)
``kind`` a kind id of :mod:`nav.method2.models`
``row``  the row in that kind's arrays (:class:`nav.method2.models.Aids`)
``snap`` the filter state is recorded after this event (the end of a DVL
         epoch: the NEES and the trace's per-ping state)
======== ================================================================

Sorted by ``i``, then by the kind's order (GNSS position, GNSS velocity,
each DVL ping followed by its sea-surface constraint, heading, attitude),
then by row. Measurements before the alignment sample are not in the table
(the trace shows them as not seen); those after the last sample have
``i = n`` and are never reached.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from nav.method2.models import KINDS

Events = namedtuple("Events", "t i kind row snap")


def _stepped(imu_t: np.ndarray, i0: int) -> tuple[np.ndarray, np.ndarray]:
    """The samples after ``i0`` the filter steps over (``dt > 0``), with ``n`` appended; and their times."""
    stepped = i0 + 1 + np.nonzero(np.diff(imu_t[i0:]) > 0.0)[0]
    return np.append(stepped, len(imu_t)), imu_t[stepped]


def closing_sample(imu_t: np.ndarray, i0: int, t: np.ndarray, stepped=None) -> np.ndarray:
    """The IMU sample that closes each measurement of one kind (its rows in order), -1 before the alignment.

    A kind's rows are taken in order (a row is never taken before the one
    before it), at the first sample the filter steps over (``dt > 0``) at or
    after its time; rows before ``imu_t[i0]`` are skipped.
    """
    samples, times = _stepped(imu_t, i0) if stepped is None else stepped
    i = samples[np.searchsorted(times, t, side="left")]
    if len(i):
        i = np.maximum.accumulate(i)
    before = np.logical_and.accumulate(t < imu_t[i0]) if len(t) else np.zeros(0, bool)
    return np.where(before, -1, i).astype(np.int64)


def build(imu_t: np.ndarray, i0: int, kinds: list[tuple[int, np.ndarray]], snap_kind: int) -> Events:
    """The table of ``kinds`` ((kind id, times s) per kind), with ``snap`` on every event of ``snap_kind``."""
    cols = {"t": [], "i": [], "kind": [], "row": []}
    stepped = _stepped(imu_t, i0)
    for kind, t in kinds:
        t = np.asarray(t, float)
        i = closing_sample(imu_t, i0, t, stepped)
        keep = i >= 0
        cols["t"].append(t[keep])
        cols["i"].append(i[keep])
        cols["kind"].append(np.full(int(keep.sum()), kind, np.int64))
        cols["row"].append(np.nonzero(keep)[0].astype(np.int64))
    t, i, kind, row = (np.concatenate(cols[c]) if cols[c] else np.zeros(0) for c in ("t", "i", "kind", "row"))
    i, kind, row = i.astype(np.int64), kind.astype(np.int64), row.astype(np.int64)
    order = np.array([k.order for k in KINDS], np.int64)[kind]
    s = np.lexsort((kind, row, order, i))
    return Events(np.ascontiguousarray(t[s]), i[s], kind[s], row[s], kind[s] == snap_kind)


def between(ev: Events, i_first: int, i_last: int) -> Events:
    """The events closed by samples ``i_first`` to ``i_last`` (inclusive)."""
    a, b = np.searchsorted(ev.i, [i_first, i_last + 1], side="left")
    return Events(*(np.ascontiguousarray(c[a:b]) for c in ev))
