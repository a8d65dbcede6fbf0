"""Rewrite a dataset atomically, changing only what is asked.

    rewrite(src, dst=None, *, replace=None, metadata=None, keep=None) -> RewriteResult

Annotating a trial, writing its card or cutting a span out of it all copy a
dataset with a few things changed. :func:`rewrite` reads ``src`` with the
checked :class:`schemas.dataset.DatasetReader`, writes the new file to a
temporary file beside the destination and renames it over the destination
only when it is complete and reads back; on any failure the temporary file is
removed and ``src`` (and ``dst``) are untouched.

What is carried over unchanged, record by record: the header's profile and
library, every Schema and Channel record (same ids, names, encodings,
metadata, data), every Message (channel id, sequence, log time, publish time,
data) in file order, every Attachment and every Metadata record. What is new:
the chunks, message indexes and summary, which the mcap writer rebuilds. What
changes is only what the caller asks:

- ``replace``: topic -> :class:`Replacement`; every message on that topic is
  dropped and the replacement's messages are merged into the stream by log
  time (its channel keeps its id when the topic was already there, else a new
  schema and channel are registered after the existing ones);
- ``metadata``: name -> dict (set, replacing a record of that name) or None
  (remove it);
- ``keep``: a predicate ``keep(topic, message) -> bool`` on the other
  messages (``seatrial cut`` uses it for a span and dropped topics).

A source cut short is refused (``seatrial recover`` first): a rewrite must
not silently lose its tail.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from schemas.dataset import DatasetError, DatasetReader, _meta_value


@dataclass
class Replacement:
    """The new content of one topic: a protobuf class and (log_time_ns, publish_time_ns, data) triples."""

    message_class: Any
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    channel_metadata: dict[str, str] = field(default_factory=dict)


@dataclass
class RewriteResult:
    path: str
    messages: int = 0  # messages written
    dropped: int = 0  # messages of the source left out (replaced topics, keep() false)
    channels: int = 0


def _schema_bytes(cls) -> bytes:
    return build_file_descriptor_set(cls).SerializeToString()


@contextlib.contextmanager
def atomic_dataset(dst: str, mode_of: str):
    """A temporary file beside ``dst`` to write a dataset into (yields the open file).

    On leaving normally the file is synced, read back whole with the checked
    reader, given ``mode_of``'s permissions and renamed over ``dst``; on any
    failure it is removed and ``dst`` is untouched.
    """
    directory = os.path.dirname(os.path.abspath(dst))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(dst) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as out:
            yield out
            out.flush()
            os.fsync(out.fileno())
        # the new file must read back whole before it replaces anything
        for _ in DatasetReader(tmp).records():
            pass
        try:
            os.chmod(tmp, stat.S_IMODE(os.stat(mode_of).st_mode))
        except OSError:
            pass
        os.replace(tmp, dst)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def rewrite(
    src: str | os.PathLike,
    dst: str | os.PathLike | None = None,
    *,
    replace: dict[str, Replacement] | None = None,
    metadata: dict[str, dict[str, Any] | None] | None = None,
    keep: Callable[[str, Message], bool] | None = None,
    drop_unused_channels: bool = False,
    chunk_seconds: float = 1.0,
    chunk_bytes: int = 1 << 20,
) -> RewriteResult:
    """Copy ``src`` to ``dst`` (default: over ``src``) with the given changes; see the module docstring."""
    src = str(src)
    dst = src if dst is None else str(dst)
    replace = dict(replace or {})
    metadata = {k: v for k, v in (metadata or {}).items()}
    reader = DatasetReader(src)

    # first pass: the data section's schemas and channels (ids kept), so the
    # new file can declare every channel before its first message
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    header: Header | None = None
    used: set[int] = set()
    for record in reader.records():
        if isinstance(record, DataEnd):
            break
        if isinstance(record, Header):
            header = record
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Message) and drop_unused_channels:
            ch = channels.get(record.channel_id)
            if ch is not None and ch.topic not in replace and (keep is None or keep(ch.topic, record)):
                used.add(record.channel_id)
    topic_ids = {c.topic: c.id for c in channels.values()}

    result = RewriteResult(path=dst)
    with atomic_dataset(dst, dst if os.path.exists(dst) else src) as out:
        writer = Writer(out, chunk_size=chunk_bytes, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile=header.profile if header else "", library=header.library if header else "seatrial")
        ids = _declare(writer, src, schemas, channels, replace, topic_ids, used if drop_unused_channels else None)
        result.channels = len(set(ids.values()))
        pending = _pending(replace, topic_ids, ids)
        chunk = _ChunkClock(writer, int(chunk_seconds * 1e9))
        seq: dict[int, int] = {}
        for record in reader.records():
            if isinstance(record, DataEnd):
                break
            if isinstance(record, Message):
                ch = channels.get(record.channel_id)
                topic = ch.topic if ch else None
                if topic in replace or (keep is not None and not keep(topic, record)):
                    result.dropped += 1
                    continue
                while pending and pending[-1][0] <= record.log_time:
                    _write_new(writer, chunk, pending.pop(), seq)
                    result.messages += 1
                chunk.before(record.log_time)
                writer.add_message(channel_id=ids[record.channel_id], log_time=record.log_time, data=record.data,
                                   publish_time=record.publish_time, sequence=record.sequence)
                result.messages += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(create_time=record.create_time, log_time=record.log_time, name=record.name,
                                      media_type=record.media_type, data=record.data)
            elif isinstance(record, Metadata):
                if record.name in metadata:
                    continue  # replaced or removed below
                writer.add_metadata(record.name, dict(record.metadata))
        while pending:
            _write_new(writer, chunk, pending.pop(), seq)
            result.messages += 1
        for name, values in metadata.items():
            if values is not None:
                writer.add_metadata(name, {k: _meta_value(v) for k, v in values.items()})
        writer.finish()
    return result


def _declare(writer: Writer, src: str, schemas, channels, replace, topic_ids, used) -> dict:
    """Register schemas and channels in id order; returns old channel id -> new id, and topic -> id for new topics."""
    ids: dict[Any, int] = {}
    schema_ids: dict[int, int] = {}
    for sid in sorted(schemas):
        s = schemas[sid]
        schema_ids[sid] = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
    for cid in sorted(channels):
        c = channels[cid]
        if used is not None and cid not in used and c.topic not in replace:
            continue
        sid = schema_ids.get(c.schema_id, 0)
        if c.topic in replace and replace[c.topic].message_class is not None:
            full = replace[c.topic].message_class.DESCRIPTOR.full_name
            old = schemas.get(c.schema_id)
            if old is None or old.name != full or old.encoding != "protobuf":
                raise DatasetError(src, f"{c.topic} carries {old.name if old else 'no schema'}, not {full}")
        ids[cid] = writer.register_channel(topic=c.topic, message_encoding=c.message_encoding, schema_id=sid,
                                           metadata=dict(c.metadata))
    by_name = {(s.name, s.encoding): new for sid, s in schemas.items() for new in [schema_ids[sid]]}
    for topic, rep in replace.items():
        if topic in topic_ids or not rep.messages:
            continue
        name = rep.message_class.DESCRIPTOR.full_name
        sid = by_name.get((name, "protobuf"))
        if sid is None:
            sid = writer.register_schema(name=name, encoding="protobuf", data=_schema_bytes(rep.message_class))
            by_name[(name, "protobuf")] = sid
        ids[topic] = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid,
                                             metadata=dict(rep.channel_metadata))
    return ids


def _pending(replace, topic_ids, ids) -> list[tuple[int, int, bytes, int]]:
    """Every replacement message as (log_time, publish_time, data, channel id), latest first (popped from the end)."""
    out = []
    for topic, rep in replace.items():
        cid = ids[topic_ids[topic]] if topic in topic_ids else ids.get(topic)
        if cid is None:
            continue
        out.extend((int(lt), int(pt), bytes(data), cid) for lt, pt, data in rep.messages)
    out.sort(key=lambda m: (m[0], m[3]), reverse=True)
    return out


def _write_new(writer: Writer, chunk: _ChunkClock, msg, seq: dict[int, int]) -> None:
    log_time, publish_time, data, cid = msg
    chunk.before(log_time)
    n = seq.get(cid, 0)
    seq[cid] = n + 1
    writer.add_message(channel_id=cid, log_time=log_time, data=data, publish_time=publish_time, sequence=n & 0xFFFFFFFF)


class _ChunkClock:
    """Close a chunk before it would span more than ``span_ns`` of log time (as DatasetWriter does)."""

    def __init__(self, writer: Writer, span_ns: int):
        self.writer, self.span_ns = writer, span_ns
        self.lo = self.hi = None

    def before(self, t: int) -> None:
        if self.lo is None:
            self.lo = self.hi = t
        elif max(self.hi, t) - min(self.lo, t) >= self.span_ns:
            self.writer.flush()
            self.lo = self.hi = t
        else:
            self.lo, self.hi = min(self.lo, t), max(self.hi, t)


def topics_matching(patterns: Iterable[str], topics: Iterable[str]) -> set[str]:
    """The topics that match any shell-style pattern (``/raw/*``)."""
    import fnmatch

    pats = list(patterns)
    return {t for t in topics if any(fnmatch.fnmatchcase(t, p) for p in pats)}
