"""A rotated set of dataset files (``trial-000.mcap``, ``trial-001.mcap``, ...) as one trial.

    members(spec) -> list[str]            paths, a glob, or a folder -> the files
    DatasetSet.open(spec) -> DatasetSet   the files checked for continuity, in time order
    merge(spec, dst) -> RewriteResult     the set as one file
    one_file(spec, beside) -> path        (a context) the file itself, or the set merged for a while
    refuse_set(spec, what)                a command that writes into the trial: one error for a set

The recorder rotates its output (recorder/output.py) and ``seatrial
simulate --rotate-duration`` writes a set the same way; each member is a
complete dataset (config, metadata, clock model) holding one stretch of the
trial. A set is one trial when

- every member carries the same ``seatrial.dataset`` metadata and the same
  config attachment (else: the member is foreign, one error naming it);
- ordered by their first message's log time (not by name), no member starts
  before the one ahead of it ends (else: overlap, one error naming it);
- a pause between two members longer than :data:`GAP_S` is a gap: said (a
  :class:`DatasetWarning` naming the later member), not an error.

A member's times and metadata come from its MCAP summary section (cheap);
a member without one (a recording cut short, then recovered without a
summary) is scanned by the checked reader instead.
"""

from __future__ import annotations

import glob
import json
import os
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.dataset import DATASET_METADATA, DatasetError, DatasetReader, DatasetWarning

#: a pause between two members longer than this (s) is said as a gap
GAP_S = 1.0
#: the names a trial's config is attached under
CONFIG_NAMES = ("config.toml", "trial.toml")


def _is_glob(text: str) -> bool:
    return any(c in text for c in "*?[")


def members(spec) -> list[str]:
    """The files of a set: ``spec`` is a path, a folder (its ``*.mcap``), a glob, or a list of these.

    Raises DatasetError naming what matched nothing.
    """
    items = [spec] if isinstance(spec, (str, os.PathLike)) else list(spec)
    out: list[str] = []
    for item in items:
        text = os.fspath(item)
        p = Path(text)
        if p.is_dir():
            found = sorted(str(q) for q in p.glob("*.mcap") if q.is_file())
            if not found:
                raise DatasetError(text, "is a directory holding no .mcap file (a set is read from its folder)")
            out.extend(found)
        elif not p.exists() and _is_glob(text):
            found = sorted(glob.glob(text))
            if not found:
                raise DatasetError(text, "no file matches")
            out.extend(found)
        else:
            out.append(text)
    seen: set[str] = set()
    unique = []
    for m in out:
        key = os.path.realpath(m)
        if key in seen:
            raise DatasetError(m, "given twice")
        seen.add(key)
        unique.append(m)
    if not unique:
        raise DatasetError(None, "no dataset given")
    return unique


def is_set(spec) -> bool:
    """True when ``spec`` names more than one file, a folder or a glob (a set, even of one member)."""
    if isinstance(spec, (str, os.PathLike)):
        text = os.fspath(spec)
        return Path(text).is_dir() or (not Path(text).exists() and _is_glob(text))
    return len(list(spec)) != 1 or is_set(list(spec)[0])


def single(spec):
    """A one-item list given by a command line as its one path; anything else unchanged."""
    if isinstance(spec, (list, tuple)) and len(spec) == 1:
        return spec[0]
    return spec


def refuse_set(spec, what: str) -> None:
    """The one refusal of a command that writes into the trial (``what``: ``--annotate``, ``annotate add``, ...)
    when ``spec`` is a set: a DatasetError saying to give one file or merge the set first."""
    if is_set(spec):
        raise DatasetError(None, f"{what} writes into one file: give one file of the set, or `seatrial merge` the "
                                 "set first")


@contextmanager
def one_file(spec, beside: str | os.PathLike):
    """The dataset as one file, for the commands that rewrite one (cut, reparse): ``spec`` itself when it is
    one file; a set checked (:meth:`DatasetSet.open`) and merged into a temporary file in the folder of
    ``beside`` (the output, so the merge is on its disk), removed when the context ends."""
    spec = single(spec)
    if not is_set(spec):
        yield spec
        return
    import tempfile

    for m in members(spec):
        if os.path.exists(beside) and os.path.samefile(m, beside):
            raise DatasetError(os.fspath(beside), "is a member of the set: the output must not be the input")
    fd, merged = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(beside)), prefix=".merge-", suffix=".mcap")
    os.close(fd)
    try:
        merge(spec, merged)
        yield merged
    finally:
        if os.path.exists(merged):
            os.unlink(merged)


@dataclass
class Member:
    path: str
    start_ns: int | None  # first message's log time
    end_ns: int | None  # last message's log time
    info: dict[str, str]  # seatrial.dataset, raw values
    config: bytes | None
    messages: int = 0


@dataclass
class Gap:
    after: str
    before: str
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


@dataclass
class DatasetSet:
    """The members of a set, in time order, checked for continuity; ``gaps`` between members."""

    members: list[Member]
    gaps: list[Gap] = field(default_factory=list)
    name: str = ""

    @property
    def paths(self) -> list[str]:
        return [m.path for m in self.members]

    @classmethod
    def open(cls, spec, *, say_gaps: bool = True) -> DatasetSet:
        paths = members(spec)
        ms = [_member(p) for p in paths]
        first = ms[0]
        for m in ms[1:]:
            if m.info != first.info:
                keys = sorted(k for k in set(m.info) | set(first.info) if m.info.get(k) != first.info.get(k))
                raise DatasetError(m.path, f"not the same trial as {first.path}: its seatrial.dataset metadata differ "
                                           f"({', '.join(keys)})")
            if m.config is not None and first.config is not None and m.config != first.config:
                raise DatasetError(m.path, f"not the same trial as {first.path}: its config attachment differs")
        timed = [m for m in ms if m.start_ns is not None]
        timed.sort(key=lambda m: (m.start_ns, m.end_ns))
        ordered = timed + [m for m in ms if m.start_ns is None]  # empty members carry only metadata
        gaps = []
        for a, b in zip(timed, timed[1:]):
            if b.start_ns < a.end_ns:
                raise DatasetError(b.path, f"overlaps {a.path}: starts {(a.end_ns - b.start_ns) * 1e-9:.3f} s before "
                                           "it ends (a set is one recording's files, each once)")
            if (b.start_ns - a.end_ns) * 1e-9 > GAP_S:
                gaps.append(Gap(a.path, b.path, a.end_ns, b.start_ns))
        if isinstance(spec, (str, os.PathLike)):
            name = os.fspath(spec)
        else:
            name = ordered[0].path if len(ordered) == 1 else f"{ordered[0].path} (+{len(ordered) - 1} more)"
        out = cls(ordered, gaps, name)
        if say_gaps:
            for g in gaps:
                warnings.warn(DatasetWarning(f"{g.before}: a gap of {g.duration_s:.1f} s after {os.path.basename(g.after)} "
                                             "(no data between the two files)"), stacklevel=2)
        return out


def _member(path: str) -> Member:
    """A member's times, metadata and config: from its summary section, else from a checked scan."""
    if not os.path.exists(path):
        raise DatasetError(path, "no such file")
    fast = _from_summary(path)
    if fast is not None:
        return fast
    s = DatasetReader(path).summary()
    config = None
    for name in CONFIG_NAMES:
        for r in DatasetReader(path).attachments():
            if r.name == name:
                config = bytes(r.data)
                break
        if config is not None:
            break
    return Member(path, s.start_ns, s.end_ns, dict(s.dataset_info), config,
                  sum(c.count for c in s.channels.values()))


def _from_summary(path: str) -> Member | None:
    """A member from its summary's statistics, metadata and attachment indexes (the records they point to read
    alone: a file's chunk indexes, one per second of data, are not parsed); else from mcap's whole summary."""
    try:
        lean = _from_summary_offsets(path)
    except Exception:  # noqa: BLE001 - any damage: the whole summary, else the checked reader, says what it is
        lean = None
    return lean if lean is not None else _from_whole_summary(path)


def _from_summary_offsets(path: str) -> Member | None:
    import io
    import struct

    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, AttachmentIndex, Metadata, MetadataIndex, Statistics

    FOOTER, OFFSET, STATISTICS, METADATA_INDEX, ATTACHMENT_INDEX = 0x02, 0x0E, 0x0B, 0x0D, 0x0A
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < 8 + 29 + 8:
            return None
        f.seek(size - 8 - 29)
        tail = f.read(29 + 8)
        if tail[-8:] != b"\x89MCAP0\r\n" or tail[0] != FOOTER or struct.unpack_from("<Q", tail, 1)[0] != 20:
            return None
        _, offsets_at, _ = struct.unpack_from("<QQI", tail, 9)
        if not offsets_at or offsets_at >= size - 8 - 29:
            return None

        def records(start: int, length: int, limit: int = 1 << 24):
            if length > limit:
                raise ValueError("summary group too long")
            f.seek(start)
            data = f.read(length)
            pos = 0
            while pos + 9 <= len(data):
                op, n = struct.unpack_from("<BQ", data, pos)
                if pos + 9 + n > len(data):
                    raise ValueError("record past its group")
                yield op, data[pos + 9:pos + 9 + n]
                pos += 9 + n

        def parse(cls, body):
            return cls.read(ReadDataStream(io.BytesIO(body)))

        groups = {}
        for op, body in records(offsets_at, size - 8 - 29 - offsets_at):
            if op == OFFSET:
                group, start, length = struct.unpack_from("<BQQ", body, 0)
                groups[group] = (start, length)
        if STATISTICS not in groups:
            return None
        st = next((parse(Statistics, body) for op, body in records(*groups[STATISTICS]) if op == STATISTICS), None)
        if st is None:
            return None

        def record_at(offset: int, length: int, opcode: int, cls):
            got = list(records(offset, length, 1 << 30))
            if len(got) != 1 or got[0][0] != opcode:
                raise ValueError("index points at no such record")
            return parse(cls, got[0][1])

        info: dict[str, str] = {}
        for op, body in records(*groups.get(METADATA_INDEX, (0, 0))):
            if op == METADATA_INDEX:
                ix = parse(MetadataIndex, body)
                if ix.name == DATASET_METADATA:
                    info = dict(record_at(ix.offset, ix.length, 0x0C, Metadata).metadata)
                    break
        config = None
        for op, body in records(*groups.get(ATTACHMENT_INDEX, (0, 0))):
            if op == ATTACHMENT_INDEX:
                ix = parse(AttachmentIndex, body)
                if ix.name in CONFIG_NAMES:
                    config = bytes(record_at(ix.offset, ix.length, 0x09, Attachment).data)
                    break
    n = int(st.message_count)
    return Member(path, int(st.message_start_time) if n else None, int(st.message_end_time) if n else None,
                  info, config, n)


def _from_whole_summary(path: str) -> Member | None:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            st = summary.statistics
            info: dict[str, str] = {}
            for md in reader.iter_metadata():
                if md.name == DATASET_METADATA:
                    info = dict(md.metadata)
                    break
            config = None
            for att in reader.iter_attachments():
                if att.name in CONFIG_NAMES:
                    config = bytes(att.data)
                    break
    except Exception:  # any damage: the checked reader says what it is
        return None
    n = int(st.message_count)
    return Member(path, int(st.message_start_time) if n else None, int(st.message_end_time) if n else None,
                  info, config, n)


def describe(ds: DatasetSet) -> dict[str, Any]:
    """The set as plain data (for ``info --json``)."""
    return {
        "members": [{"path": m.path, "start_ns": m.start_ns, "end_ns": m.end_ns, "messages": m.messages} for m in ds.members],
        "gaps": [{"after": g.after, "before": g.before, "start_ns": g.start_ns, "end_ns": g.end_ns,
                  "duration_s": g.duration_s} for g in ds.gaps],
    }


# --------------------------------------------------------------------------- merge


def merge(spec, dst: str | os.PathLike, *, chunk_seconds: float = 1.0, chunk_bytes: int = 1 << 20):
    """Write the set as one dataset ``dst`` (atomically: a temporary file renamed when it reads back).

    Every message of every member is carried over (data, log and publish
    times), members in time order; a channel is the same channel when its
    topic, encoding, schema and metadata agree (sequence numbers are counted
    afresh per channel, as one writer would have); metadata records once per
    name (the first member's), attachments once per name and content.
    Returns a :class:`schemas.rewrite.RewriteResult`.
    """
    from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    from schemas.rewrite import RewriteResult, _ChunkClock, atomic_dataset

    ds = DatasetSet.open(spec)
    dst = str(dst)
    for m in ds.members:
        if os.path.realpath(m.path) == os.path.realpath(dst):
            raise DatasetError(dst, "is a member of the set; write the merge elsewhere")
    result = RewriteResult(path=dst)
    with atomic_dataset(dst, ds.members[0].path) as out:
        writer = Writer(out, chunk_size=chunk_bytes, compression=CompressionType.ZSTD, enable_data_crcs=True)
        started = False
        schema_ids: dict[tuple, int] = {}
        channel_ids: dict[tuple, int] = {}
        seq: dict[int, int] = {}
        metadata_seen: set[str] = set()
        attachments_seen: set[tuple[str, bytes]] = set()
        annotations_seen: set[bytes] = set()
        annotation_ids: set[int] = set()
        chunk = _ChunkClock(writer, int(chunk_seconds * 1e9))
        for member in ds.members:
            reader = DatasetReader(member.path)
            schemas: dict[int, Schema] = {}
            ids: dict[int, int] = {}
            for record in reader.records():
                if isinstance(record, Header):
                    if not started:
                        writer.start(profile=record.profile, library=record.library)
                        started = True
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    s = schemas.get(record.schema_id)
                    skey = None if s is None else (s.name, s.encoding, bytes(s.data))
                    if skey is not None and skey not in schema_ids:
                        schema_ids[skey] = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                    ckey = (record.topic, record.message_encoding, skey, json.dumps(dict(record.metadata), sort_keys=True))
                    if ckey not in channel_ids:
                        channel_ids[ckey] = writer.register_channel(
                            topic=record.topic, message_encoding=record.message_encoding,
                            schema_id=0 if skey is None else schema_ids[skey], metadata=dict(record.metadata))
                    ids[record.id] = channel_ids[ckey]
                    if record.topic == "/annotations":
                        annotation_ids.add(channel_ids[ckey])
                elif isinstance(record, Message):
                    cid = ids[record.channel_id]
                    if cid in annotation_ids:  # an annotation repeated in a later member: once
                        if bytes(record.data) in annotations_seen:
                            continue
                        annotations_seen.add(bytes(record.data))
                    n = seq.get(cid, 0)
                    seq[cid] = n + 1
                    chunk.before(record.log_time)
                    writer.add_message(channel_id=cid, log_time=record.log_time, data=record.data,
                                       publish_time=record.publish_time, sequence=n & 0xFFFFFFFF)
                    result.messages += 1
                elif isinstance(record, Attachment):
                    key = (record.name, bytes(record.data))
                    if key not in attachments_seen:
                        attachments_seen.add(key)
                        writer.add_attachment(create_time=record.create_time, log_time=record.log_time,
                                              name=record.name, media_type=record.media_type, data=record.data)
                elif isinstance(record, Metadata):
                    if record.name not in metadata_seen:
                        metadata_seen.add(record.name)
                        writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, DataEnd):
                    break
        if not started:
            writer.start(profile="", library="seatrial")
        result.channels = len(channel_ids)
        writer.finish()
    return result


def summary(ds: DatasetSet):
    """One :class:`schemas.dataset.DatasetSummary` of the whole set (what ``info`` reports on).

    Per topic: counts summed, times joined (so a gap at a boundary shows as
    the channel's gap), first and last over the set; metadata the first
    member's, attachments and annotations once, chunks summed, each
    member's warnings prefixed with its file.
    """
    from array import array

    from schemas.dataset import ChannelSummary, DatasetSummary

    out: DatasetSummary | None = None
    seen_att: set[tuple] = set()
    seen_ann: set[tuple] = set()
    for m in ds.members:
        s = DatasetReader(m.path).summary()
        if out is None:
            out = DatasetSummary(path=ds.name, size_bytes=0, channels={}, metadata=dict(s.metadata), attachments=[],
                                 chunks=0, library=s.library, profile=s.profile)
        out.size_bytes += s.size_bytes
        out.chunks += s.chunks
        out.truncated = out.truncated or s.truncated
        out.warnings.extend(f"{m.path}: {w}" for w in s.warnings)
        for name, values in s.metadata.items():
            out.metadata.setdefault(name, values)
        for a in s.attachments:
            if a not in seen_att:
                seen_att.add(a)
                out.attachments.append(a)
        for a in s.annotations:
            if a not in seen_ann:
                seen_ann.add(a)
                out.annotations.append(a)
        for topic, c in s.channels.items():
            acc = out.channels.get(topic)
            if acc is None:
                acc = out.channels[topic] = ChannelSummary(c.topic, c.schema, c.encoding, 0, None, None, array("q"))
            acc.count += c.count
            if c.first_ns is not None:
                acc.first_ns = c.first_ns if acc.first_ns is None else min(acc.first_ns, c.first_ns)
                acc.last_ns = c.last_ns if acc.last_ns is None else max(acc.last_ns, c.last_ns)
            acc.times.extend(c.times)
    return out
