"""A dataset's annotations: read them, change them, write them back atomically.

    read_annotations(path) -> list[Annotation]
    write_annotations(path, annotations, dst=None)      # via schemas.rewrite
    effective_id(annotation) -> str
    to_csv(annotations, stream) / from_csv(stream, start_ns) -> list[Annotation]

Annotations live on ``/annotations`` as ``seatrial.v1.Annotation`` (log and
publish time = the annotation's start). Each is mirrored on
``/annotations/log`` as a ``foxglove.Log`` (one entry at the start and, for a
span, one at its end), which Foxglove Studio's Log panel lists and seeks to,
so a receiver sees the marks on the timeline without seatrial.

An annotation written before ids existed (the simulator's) has none; it is
known by an id derived from its content (:func:`effective_id`), and gets
that id written in when the annotations are next rewritten.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import os
from collections.abc import Iterable
from typing import IO

from foxglove_schemas_protobuf.Log_pb2 import Log

from schemas.dataset import CorruptDatasetError, DatasetReader
from schemas.messages import Annotation
from schemas.rewrite import Replacement, RewriteResult, rewrite

TOPIC = "/annotations"
LOG_TOPIC = "/annotations/log"
CSV_COLUMNS = ("id", "start_ns", "end_ns", "start_utc", "end_utc", "label", "note", "author", "created_utc", "tags")


class AnnotationError(ValueError):
    """An annotation cannot be made or found as asked (bad span, unknown id, bad CSV row)."""


def effective_id(a: Annotation) -> str:
    """The annotation's id, or one derived from its content when it has none (8 hex digits)."""
    if a.id:
        return a.id
    key = f"{a.start_ns}\x00{a.end_ns}\x00{a.label}\x00{a.text}\x00{a.author}\x00{a.created_ns}"
    return hashlib.sha1(key.encode("utf-8")).hexdigest()[:8]


def new_id(a: Annotation, taken: Iterable[str]) -> str:
    """An id for a new annotation, unique among ``taken``."""
    taken = set(taken)
    base = effective_id(a)
    ident, n = base, 1
    while ident in taken:
        ident, n = f"{base}-{n}", n + 1
    return ident


def read_annotations(path) -> list[Annotation]:
    """Every annotation of the dataset, in file order; of a rotated set (its files, a glob or its folder:
    :mod:`schemas.dataset_set`, checked for continuity), its members' in time order, each annotation once
    (the recorder repeats the ones made before a rotation in every later file, as ``merge`` keeps them)."""
    from schemas import dataset_set

    path = dataset_set.single(path)
    if dataset_set.is_set(path):
        out, seen = [], set()
        for member in dataset_set.DatasetSet.open(path).paths:
            for a in read_annotations(member):
                raw = a.SerializeToString(deterministic=True)
                if raw not in seen:
                    seen.add(raw)
                    out.append(a)
        return out
    reader = DatasetReader(path)
    out = []
    for channel, message in reader.messages([TOPIC]):
        schema = reader.schemas.get(channel.schema_id)
        if schema is None or schema.name != Annotation.DESCRIPTOR.full_name:
            raise CorruptDatasetError(reader.path, f"{TOPIC} carries {schema.name if schema else 'no schema'}, not an Annotation")
        a = Annotation()
        try:
            a.ParseFromString(message.data)
        except Exception:
            raise CorruptDatasetError(reader.path, f"a message on {TOPIC} does not decode as an Annotation") from None
        out.append(a)
    return out


def _log_entries(a: Annotation) -> list[tuple[int, bytes]]:
    text = f"{a.label}: {a.text}" if a.text else a.label
    entries = []
    if a.end_ns > a.start_ns:
        text += f" (for {(a.end_ns - a.start_ns) / 1e9:.1f} s)"
    start = Log(level=Log.Level.INFO, message=text, name=a.author or "seatrial", file=f"annotation {effective_id(a)}")
    start.timestamp.FromNanoseconds(a.start_ns)
    entries.append((a.start_ns, start.SerializeToString()))
    if a.end_ns > a.start_ns:
        end = Log(level=Log.Level.INFO, message=f"{a.label} ends", name=a.author or "seatrial", file=f"annotation {effective_id(a)}")
        end.timestamp.FromNanoseconds(a.end_ns)
        entries.append((a.end_ns, end.SerializeToString()))
    return entries


def replacements(annotations: Iterable[Annotation]) -> dict[str, Replacement]:
    """The ``/annotations`` and ``/annotations/log`` content for :func:`schemas.rewrite.rewrite`."""
    anns = []
    for a in annotations:
        a = _copy(a)
        if not a.id:
            a.id = effective_id(a)
        anns.append(a)
    anns.sort(key=lambda a: (a.start_ns, a.end_ns, a.id))
    msgs = [(a.start_ns, a.start_ns, a.SerializeToString()) for a in anns]
    logs = sorted((t, t, data) for a in anns for t, data in _log_entries(a))
    return {TOPIC: Replacement(Annotation, msgs), LOG_TOPIC: Replacement(Log, logs)}


def mark_messages(t_ns: int, mark: dict, created_ns: int) -> list[tuple[str, object]]:
    """A live mark (recorder/marks.py) as its ``/annotations`` message and ``/annotations/log`` mirror."""
    a = Annotation(start_ns=t_ns, end_ns=t_ns, label=mark.get("label") or "note", text=mark.get("text", ""),
                   author=mark.get("author", ""), id=mark.get("id", ""), created_ns=created_ns, tags=["live"])
    out: list[tuple[str, object]] = [(TOPIC, a)]
    for _, data in _log_entries(a):
        log = Log()
        log.ParseFromString(data)
        out.append((LOG_TOPIC, log))
    return out


def write_annotations(path: str | os.PathLike, annotations: Iterable[Annotation], dst=None) -> RewriteResult:
    """Rewrite the dataset with exactly these annotations (and their Foxglove mirror); all else unchanged."""
    return rewrite(path, dst, replace=replacements(annotations))


def _copy(a: Annotation) -> Annotation:
    b = Annotation()
    b.CopyFrom(a)
    return b


# --------------------------------------------------------------------------- CSV


def utc(t_ns: int) -> str:
    """ISO 8601 UTC with nanoseconds: 2023-11-14T22:13:20.000000000Z."""
    s, ns = divmod(int(t_ns), 1_000_000_000)
    return _dt.datetime.fromtimestamp(s, _dt.UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{ns:09d}Z"


def to_csv(annotations: Iterable[Annotation], stream: IO[str]) -> int:
    """Write annotations as CSV (:data:`CSV_COLUMNS`); returns the row count."""
    w = csv.writer(stream, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    n = 0
    for a in annotations:
        w.writerow([effective_id(a), a.start_ns, a.end_ns, utc(a.start_ns), utc(a.end_ns), a.label, a.text, a.author,
                    utc(a.created_ns) if a.created_ns else "", ";".join(a.tags)])
        n += 1
    return n


def from_csv(stream: IO[str], name: str, parse_time) -> list[Annotation]:
    """Annotations from CSV rows.

    Columns: ``label`` (required); the start as ``start_ns`` (int ns UTC) or
    ``start`` (any time ``parse_time`` reads: seconds from the trial start,
    ``15min``, an ISO UTC time); the end likewise (``end_ns`` / ``end``,
    default the start); ``note`` (or ``text``), ``author``, ``id``,
    ``created_utc``, ``tags`` (``;``-separated). ``parse_time(text)`` returns
    int ns; a bad row raises AnnotationError naming the file and line.
    """
    reader = csv.DictReader(stream)
    cols = set(reader.fieldnames or ())
    if "label" not in cols or not ({"start_ns", "start", "start_utc"} & cols):
        raise AnnotationError(f"{name}: needs a label column and a start (start_ns, start or start_utc) column")
    out = []
    for row in reader:
        line = reader.line_num
        try:
            start = _time(row, "start", parse_time)
            if start is None:
                raise AnnotationError("no start time")
            end = _time(row, "end", parse_time)
            end = start if end is None else end
            label = (row.get("label") or "").strip()
            if not label:
                raise AnnotationError("empty label")
            if end < start:
                raise AnnotationError("end is before start")
            a = Annotation(start_ns=start, end_ns=end, label=label, text=row.get("note") or row.get("text") or "",
                           author=row.get("author") or "", id=(row.get("id") or "").strip())
            if row.get("created_utc"):
                a.created_ns = parse_time(row["created_utc"])
            if row.get("tags"):
                a.tags.extend(t for t in row["tags"].split(";") if t)
        except AnnotationError as exc:
            raise AnnotationError(f"{name}: line {line}: {exc}") from None
        except Exception as exc:  # a bad time from parse_time (whatever its error type)
            raise AnnotationError(f"{name}: line {line}: {str(exc).splitlines()[0]}") from None
        out.append(a)
    return out


def _time(row: dict, what: str, parse_time) -> int | None:
    ns = (row.get(f"{what}_ns") or "").strip()
    if ns:
        try:
            return int(ns)
        except ValueError:
            raise AnnotationError(f"{what}_ns {ns!r} is not an integer") from None
    for key in (what, f"{what}_utc"):
        text = (row.get(key) or "").strip()
        if text:
            return parse_time(text)
    return None
