"""``write_trial``: a SimResult into an MCAP dataset through ``schemas.dataset.DatasetWriter``.

Every stream becomes its contract channel (DESIGN.md), its messages
serialized in bulk from the stream table (``schemas.streams.serialize``), in time
order, ``log_time = publish_time = time of validity`` (a simulated device has
no receive latency). ``/gnss/fix`` is mirrored to ``/gnss/location`` by the
writer. The ``seatrial.dataset`` metadata is ``SimResult.info``; the scenario
TOML travels as the ``config.toml`` attachment.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable

import numpy as np

from schemas.dataset import DatasetWriter, location_fix_from
from schemas.messages import Annotation, GnssFix, LocationFix
from schemas.streams import STREAMS, serialize
from sim.simulate import SimResult


#: messages are encoded and merged a window of data time at a time (bounded memory)
WINDOW_NS = 60 * 10**9


def write_trial(result: SimResult, path: str | os.PathLike, *,
                progress: Callable[[str, float], None] | None = None) -> dict[str, int]:
    """Write a simulated trial to an MCAP dataset; returns message counts per topic.

    Messages go out in time order (log_time = publish_time = time of
    validity), encoded a minute of data at a time so memory stays bounded
    for trials of hours. Raises OSError (with the path) when the file cannot
    be written.
    """
    report = progress or (lambda stage, frac: None)
    # (topic, message class, serializer of a row slice, stream columns)
    streams: list[tuple[str, type, Callable, dict]] = []
    for spec in STREAMS:
        s = result.streams.get(spec.group)
        if s and len(s["t_ns"]):
            streams.append((spec.topic, spec.message, lambda part, spec=spec: _payloads(*serialize(spec, part)), s))
    if result.annotations:
        ann = [Annotation(start_ns=a.start_ns, end_ns=a.end_ns, label=a.label, text=a.text,
                          author="seatrial.sim").SerializeToString() for a in result.annotations]
        cols = {"t_ns": np.array([a.start_ns for a in result.annotations], dtype=np.int64),
                "row": np.arange(len(ann))}
        streams.append(("/annotations", Annotation, lambda s: [ann[i] for i in s["row"].tolist()], cols))
    first = min((int(s["t_ns"][0]) for *_, s in streams), default=result.start_ns)
    last = max((int(s["t_ns"].max()) for *_, s in streams), default=result.start_ns)
    gc_was_on = gc.isenabled()
    with DatasetWriter(path) as w:
        for topic, cls, _, _ in streams:
            w.channel(topic, cls)
        w.set_dataset_info(result.info)
        w.attach("config.toml", result.scenario.text.encode("utf-8"), time_ns=result.start_ns)
        gc.disable()  # millions of short-lived bytes objects: the cyclic collector only costs time here
        try:
            for w0 in range(first, last + 1, WINDOW_NS):
                _write_window(w, streams, w0, w0 + WINDOW_NS)
                report("writing", min(1.0, (w0 + WINDOW_NS - first) / (last + 1 - first)))
        finally:
            if gc_was_on:
                gc.enable()
        report("writing", 1.0)
        return dict(w.counts)


def _payloads(data: bytes, ends: np.ndarray) -> list[bytes]:
    starts = [0, *ends[:-1].tolist()]
    return [data[a:b] for a, b in zip(starts, ends.tolist())]


def _write_window(w: DatasetWriter, streams, lo_ns: int, hi_ns: int) -> None:
    """Encode and write, in time order, every message with lo_ns <= t < hi_ns."""
    topics, classes, payloads, times = [], [], [], []
    for topic, cls, fn, s in streams:
        t = s["t_ns"]
        lo, hi = np.searchsorted(t, [lo_ns, hi_ns])
        if hi <= lo:
            continue
        part = {k: v[lo:hi] for k, v in s.items()}
        topics.append(topic)
        classes.append(cls)
        times.append(part["t_ns"])
        payloads.append(fn(part))
    if not times:
        return
    all_t = np.concatenate(times)
    which = np.concatenate([np.full(len(t), i, dtype=np.int64) for i, t in enumerate(times)])
    rows = np.concatenate([np.arange(len(t), dtype=np.int64) for t in times])
    order = np.lexsort((which, all_t))
    write = w.write_serialized
    fix_index = topics.index("/gnss/fix") if "/gnss/fix" in topics and w.mirror_location else -1
    for t, k, r in zip(all_t[order].tolist(), which[order].tolist(), rows[order].tolist()):
        write(topics[k], classes[k], payloads[k][r], t, t)
        if k == fix_index:  # the writer's /gnss/location mirror, as DatasetWriter.write gives it
            loc = location_fix_from(GnssFix.FromString(payloads[k][r]))
            write("/gnss/location", LocationFix, loc.SerializeToString(), t, t)
