"""Write and read seatrial datasets: MCAP files in the data contract.

Every room writes and reads through this module so that a dataset means the
same thing everywhere:

- :class:`DatasetWriter` - protobuf channels, zstd chunks closed at least once
  per second of data and on every ``flush()``, which fsyncs (the recorder
  flushes every ``flush_interval_s`` of wall time: a power cut loses at most
  that), the
  ``seatrial.dataset`` metadata record, the trial config as an attachment,
  and ``/gnss/fix`` mirrored to ``/gnss/location`` as ``foxglove.LocationFix``
  so Foxglove's map opens the file. It is a context manager that finishes the
  file on every exit path.
- :class:`DatasetReader` - a sequential reader for files from strangers: every
  record length is checked against the bytes left in the file, chunk sizes
  against a bound, decompression is bounded by the declared size, chunk and
  data-section CRCs are checked. A bomb or a record that claims gigabytes is
  refused in bounded memory and time, as a :class:`DatasetError`.

Times are int64 ns since the Unix epoch, UTC (DESIGN.md): ``log_time`` is the
receive time, ``publish_time`` the sensor's time of validity.
"""

from __future__ import annotations

import io
import json
import os
import re
import stat
import struct
import warnings
import zlib
from bisect import bisect_right
from itertools import chain
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
    MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)

from schemas.messages import MESSAGE_TYPES, SCHEMA_VERSION, GnssFix, LocationFix

if TYPE_CHECKING:  # the writer's modules are imported by DatasetWriter (reading never needs them: 25-40 ms)
    from mcap.writer import Writer

DATASET_METADATA = "seatrial.dataset"
#: metadata record ``seatrial recover`` leaves in its output: what it skipped, lost and could not verify
RECOVER_METADATA = "seatrial.recover"
PROFILE = ""  # plain protobuf channels, no ROS profile
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: largest uncompressed chunk accepted (our writer closes chunks at 1 MiB / 1 s)
MAX_CHUNK_BYTES = 256 * 2**20
#: largest single record accepted outside chunks (attachments included)
MAX_RECORD_BYTES = 1 * 2**30
#: most metadata a file may carry: bytes of all Metadata records, and key-value
#: entries of all Metadata records and channel metadata maps together (a real
#: trial has a few KB and a few dozen entries; these bound a hostile file's memory)
MAX_METADATA_BYTES = 16 * 2**20
MAX_METADATA_ENTRIES = 100_000
#: deepest nesting of a JSON value in the ``seatrial.dataset`` metadata
MAX_JSON_DEPTH = 64
#: largest time the contract allows (int64 ns); MCAP's fields are uint64
MAX_TIME_NS = 2**63 - 1
#: most separate runs of sequence numbers tracked per channel for the duplicate check
MAX_SEQUENCE_RUNS = 10_000
#: bytes of the file :meth:`DatasetReader._bulk_run` reads at a time
BULK_BYTES = 16 * 2**20


# --------------------------------------------------------------------------- errors


class DatasetError(Exception):
    """A dataset cannot be read or written. ``str()`` is one line for a person."""

    def __init__(self, path: str | os.PathLike | None, message: str):
        self.path = None if path is None else str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class NotMcapError(DatasetError):
    """The file is not an MCAP file at all."""


class CorruptDatasetError(DatasetError):
    """The file is MCAP but a record is damaged (CRC, length, compression)."""


class TruncatedDatasetError(DatasetError):
    """The file ends before its footer: a recording cut short (see ``seatrial recover``)."""


class LimitExceededError(CorruptDatasetError):
    """A record claims more memory than the reader allows (a bomb, or corruption)."""


class DatasetWarning(UserWarning):
    """The file reads, but something about it must be said (unverifiable, duplicated, out of order).

    ``str()`` is one line, ``<path>: <what>``; :class:`DatasetReader` also keeps
    the texts in ``warnings``.
    """


# --------------------------------------------------------------------------- writer


def _meta_value(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def decode_metadata_values(raw: dict[str, str], path: str | os.PathLike | None = None, *,
                           round_trip: bool = False) -> dict[str, Any]:
    """The inverse of the writer's value encoding: JSON values decoded, other text kept as is.

    Raises CorruptDatasetError when a value nests deeper than ``MAX_JSON_DEPTH``
    (no writer of ours makes one; it would exhaust the recursion of every
    consumer). With round_trip, a value is decoded only where the writer's
    encoding gives its stored text back exactly (``"1.50"`` stays text,
    ``"1.5"`` becomes 1.5): export then import rewrites the metadata byte for byte.
    """
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if isinstance(v, str) and _json_depth(v) > MAX_JSON_DEPTH:
            raise CorruptDatasetError(path, f"metadata value {k[:40]!r} nests deeper than {MAX_JSON_DEPTH} levels (damaged or hostile)")
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
            continue
        if round_trip and (isinstance(out[k], str) or _meta_value(out[k]) != v):
            out[k] = v
    return out


def _check_dataset_info(info: dict[str, Any], path) -> None:
    """The ``seatrial.dataset`` values the navigation reads have the contract's shape, or CorruptDatasetError.

    ``mounting``: device -> {``lever_arm_m``: 3 numbers, ``misalignment_deg``:
    3 numbers}; ``outage_start_ns``: an integer (or null); ``sensors``: an object.
    """
    def bad(what: str):
        raise CorruptDatasetError(path, f"{DATASET_METADATA} metadata: {what} (damaged)")

    mounting = info.get("mounting")
    if mounting is not None:
        if not isinstance(mounting, dict):
            bad("'mounting' is not an object")
        for device, m in mounting.items():
            if not isinstance(m, dict):
                bad(f"'mounting' of {device[:40]!r} is not an object")
            for key in ("lever_arm_m", "misalignment_deg"):
                v = m.get(key)
                if v is not None and not (isinstance(v, list) and len(v) == 3
                                          and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
                    bad(f"'mounting' {device[:40]!r} {key} is not 3 numbers")
    t = info.get("outage_start_ns")
    if t is not None and (isinstance(t, bool) or not isinstance(t, int) or not 0 <= t <= MAX_TIME_NS):
        bad("'outage_start_ns' is not a time in int64 ns")
    if info.get("sensors") is not None and not isinstance(info["sensors"], dict):
        bad("'sensors' is not an object")


def _json_depth(text: str) -> int:
    """The deepest bracket nesting of a JSON text, brackets inside strings not counted (an upper bound otherwise)."""
    if "[" not in text and "{" not in text:
        return 0
    # strings first (escapes included), then count brackets: linear time, no recursion
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', "", text)
    depth = deepest = 0
    for ch in re.findall(r"[\[\]{}]", bare):
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def location_fix_from(fix: GnssFix) -> LocationFix:
    """The ``foxglove.LocationFix`` mirror of a GnssFix (DIAGONAL_KNOWN covariance, ENU order)."""
    loc = LocationFix(
        frame_id=fix.frame_id or "gnss",
        latitude=fix.latitude_deg,
        longitude=fix.longitude_deg,
        altitude=fix.height_m,
    )
    loc.timestamp.FromNanoseconds(fix.time_ns)
    sd = (fix.sd_east_m, fix.sd_north_m, fix.sd_down_m)  # foxglove: ENU covariance
    if all(s == s and s > 0 for s in sd):  # NaN-safe
        loc.position_covariance.extend([sd[0] ** 2, 0, 0, 0, sd[1] ** 2, 0, 0, 0, sd[2] ** 2])
        loc.position_covariance_type = LocationFix.PositionCovarianceType.DIAGONAL_KNOWN
    return loc


class DatasetWriter:
    """Write a seatrial dataset (MCAP, protobuf, zstd).

    Parameters
    ----------
    output : path or binary stream
        Where to write. A path is opened (and truncated) here.
    chunk_seconds : float
        A chunk is closed once one channel's messages in it span this much
        log time (s); default 1. Per channel: a recording whose ``/raw``
        channels run at a constant offset from the parsed topics' GNSS time
        (a host clock far off at the first fix, ``recorder.processor``)
        would otherwise close a chunk at every other message.
    chunk_bytes : int
        A chunk is also closed past this many uncompressed bytes.
    fsync : bool
        Also ``os.fsync`` the file on every :meth:`flush` and at close (the
        recorder's crash safety); off for simulations.
    mirror_location : bool
        Mirror every message on ``/gnss/fix`` to ``/gnss/location``.

    Use as a context manager; ``close()`` writes the summary and footer.
    """

    def __init__(
        self,
        output: str | os.PathLike | IO[bytes],
        *,
        chunk_seconds: float = 1.0,
        chunk_bytes: int = 1 << 20,
        fsync: bool = False,
        mirror_location: bool = True,
    ):
        if isinstance(output, (str, os.PathLike)):
            self.path = str(output)
            self._stream: IO[bytes] = open(output, "wb")
            self._owns_stream = True
        else:
            self.path = getattr(output, "name", None)
            self._stream = output
            self._owns_stream = False
        from mcap.writer import CompressionType, Writer

        self._writer = Writer(
            self._stream,
            chunk_size=chunk_bytes,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,
        )
        self._writer.start(profile=PROFILE, library=f"seatrial {_version()}")
        self._add = _MessageAdder.of(self._writer, chunk_bytes)
        self._chunk_ns = int(chunk_seconds * 1e9)
        self._spans: dict[int, list[int]] = {}  # channel id -> [earliest, latest] log time in the open chunk
        self._fsync = fsync
        self._mirror = mirror_location
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    @property
    def mirror_location(self) -> bool:
        """Whether ``write`` mirrors /gnss/fix to /gnss/location (bulk writers do the same)."""
        return self._mirror

    # ---- registration

    def _schema_id(self, message_class) -> int:
        name = message_class.DESCRIPTOR.full_name
        sid = self._schema_ids.get(name)
        if sid is None:
            from mcap_protobuf.schema import build_file_descriptor_set

            fds = build_file_descriptor_set(message_class)
            sid = self._writer.register_schema(name=name, encoding="protobuf", data=fds.SerializeToString())
            self._schema_ids[name] = sid
        return sid

    def channel(self, topic: str, message_class, metadata: dict[str, str] | None = None) -> int:
        """Register (once) and return the channel id for a topic and message class."""
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self._writer.register_channel(
                topic=topic,
                message_encoding="protobuf",
                schema_id=self._schema_id(message_class),
                metadata=metadata or {},
            )
            self._channel_ids[topic] = cid
            self._sequence[cid] = 0
            self.counts[topic] = 0
        return cid

    # ---- data

    def write(self, topic: str, message, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one protobuf message. publish_time defaults to the message's time_ns."""
        if publish_time_ns is None:
            publish_time_ns = getattr(message, "time_ns", log_time_ns) or log_time_ns
        self.write_serialized(topic, type(message), message.SerializeToString(), log_time_ns, publish_time_ns)
        if self._mirror and topic == "/gnss/fix":
            loc = location_fix_from(message)
            self.write_serialized("/gnss/location", LocationFix, loc.SerializeToString(), log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, message_class, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Write an already serialized message (the fast path for bulk writers)."""
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self.channel(topic, message_class)
        log_time_ns = int(log_time_ns)
        # close the chunk before one channel's messages in it would span chunk_seconds of log time,
        # whichever way time runs
        span = self._spans.get(cid)
        if span is None:
            self._spans[cid] = [log_time_ns, log_time_ns]
        else:
            lo, hi = span
            if log_time_ns > hi:
                if log_time_ns - lo >= self._chunk_ns:
                    self._close_chunk()
                    self._spans[cid] = [log_time_ns, log_time_ns]
                else:
                    span[1] = log_time_ns
            elif log_time_ns < lo:
                if hi - log_time_ns >= self._chunk_ns:
                    self._close_chunk()
                    self._spans[cid] = [log_time_ns, log_time_ns]
                else:
                    span[0] = log_time_ns
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._add(cid, log_time_ns, data, int(publish_time_ns), seq & 0xFFFFFFFF)
        self.counts[topic] += 1

    def set_dataset_info(self, info: dict[str, Any]) -> None:
        """Write the ``seatrial.dataset`` metadata record (values JSON-encoded unless str)."""
        record = {"schema_version": str(SCHEMA_VERSION), "time_base": "utc-ns-gnss", "seatrial_version": _version()}
        record.update({k: _meta_value(v) for k, v in info.items()})
        self._writer.add_metadata(DATASET_METADATA, record)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        self._writer.add_metadata(name, {k: _meta_value(v) for k, v in data.items()})

    def attach(self, name: str, data: bytes, media_type: str = "application/toml", time_ns: int = 0) -> None:
        """Attach a file (the trial config travels as ``config.toml``)."""
        self._writer.add_attachment(create_time=time_ns, log_time=time_ns, name=name, media_type=media_type, data=data)

    def _close_chunk(self) -> None:
        """Close the chunk in progress and push it to the OS (a chunk full of data time: no fsync, see flush)."""
        self._spans = {}
        self._writer.flush()

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS (and disk, with fsync).

        The recorder calls this every ``flush_interval_s`` of wall time, so a
        power cut loses at most that; chunks closed because they span
        ``chunk_seconds`` of data time are not fsynced one by one (at 20 times
        the real rates that would be 20 fsyncs a second).
        """
        self._close_chunk()
        if self._fsync and hasattr(self._stream, "fileno"):
            os.fsync(self._stream.fileno())

    def close(self) -> None:
        """Write the summary section and footer; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._stream.flush()
            if self._fsync and hasattr(self._stream, "fileno"):
                os.fsync(self._stream.fileno())
        finally:
            if self._owns_stream:
                self._stream.close()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _PackedMessageIndex(MessageIndex):
    """mcap's MessageIndex record, its (log time, offset) entries packed by one struct call.

    mcap's ``MessageIndex.write`` makes two ``write8`` calls per message (a
    struct.pack and a buffer write each), which at chunks of one second of
    data is a tenth of the recorder's writing cost. Same bytes: opcode,
    channel id, the entries' byte length, then each entry as two uint64.
    """

    def write(self, stream) -> None:
        n = len(self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(n * 16)
        stream.write(struct.pack(f"<{2 * n}Q", *chain.from_iterable(self.records)))
        stream.finish_record()


class _MessageAdder:
    """``mcap.Writer.add_message`` in one call: the same bytes, a third of the time.

    mcap's writer builds a Message record object per message and writes its
    fields with a call each (about 15 calls a message, most of the
    recorder's writing cost at 20 times the real rates). This does exactly
    what it does - statistics, the chunk's time span and message index, the
    record, closing a full chunk - on the writer's own state. Used only
    when that state is as this code expects (mcap 1.x); otherwise
    ``add_message`` itself. tests/test_dataset_writer.py checks the files
    are byte for byte those of ``add_message``.
    """

    _HEAD = struct.Struct("<BQHIQQ")

    def __init__(self, writer: Writer, chunk_bytes: int):
        self._stats = writer._Writer__statistics
        self._chunk = writer._Writer__chunk_builder
        self._maybe_finalize = writer._Writer__maybe_finalize_chunk
        self._chunk_bytes = chunk_bytes

    @classmethod
    def of(cls, writer: Writer, chunk_bytes: int):
        try:
            adder = cls(writer, chunk_bytes)
            ok = (adder._chunk is not None and hasattr(adder._chunk, "message_indices")
                  and hasattr(adder._chunk.record_writer, "_buffer") and hasattr(adder._stats, "channel_message_counts"))
        except AttributeError:
            ok = False
        if not ok:
            return lambda cid, log, data, pub, seq: writer.add_message(
                channel_id=cid, log_time=log, data=data, publish_time=pub, sequence=seq)
        return adder

    def __call__(self, cid: int, log: int, data: bytes, pub: int, seq: int) -> None:
        st = self._stats
        if st.message_count == 0 or log < st.message_start_time:
            st.message_start_time = log
        if log > st.message_end_time:
            st.message_end_time = log
        st.channel_message_counts[cid] += 1
        st.message_count += 1
        cb = self._chunk
        if cb.num_messages == 0 or log < cb.message_start_time:
            cb.message_start_time = log
        if log > cb.message_end_time:
            cb.message_end_time = log
        buf = cb.record_writer._buffer
        index = cb.message_indices.get(cid)
        if index is None:
            index = cb.message_indices[cid] = _PackedMessageIndex(channel_id=cid, records=[])
        index.records.append((log, buf.tell()))
        cb.num_messages += 1
        buf.write(self._HEAD.pack(Opcode.MESSAGE, 22 + len(data), cid, seq, log, pub))
        buf.write(data)
        if buf.tell() > self._chunk_bytes:
            self._maybe_finalize()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("seatrial")
    except Exception:  # not installed (running from a source tree)
        return "0+unknown"


# --------------------------------------------------------------------------- reader
#
# The reader walks the file record by record itself instead of using
# mcap.StreamReader, because a file from a stranger must not be able to make
# it allocate or work without bound: StreamReader trusts every length field
# (a record may claim more bytes than the file holds, a string more bytes than
# its record), and mcap's zstd call trusts the chunk's declared size (a 2 GiB
# bomb hangs it). Here every length is checked against the bytes that are
# really there before anything is read, each record is parsed from exactly its
# own bytes, decompression stops at the declared size, and every CRC the file
# carries is checked: data section, summary section, chunks, attachments.

_OPCODE_NAMES = {int(op): op.name.lower().replace("_", " ") for op in Opcode}
_RECORD_CLASSES = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics, Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
#: records that may appear inside a chunk (others there are skipped, as the spec says)
_CHUNK_RECORDS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
#: records only the summary section holds, and records only the data section holds
_SUMMARY_ONLY = (Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX, Opcode.STATISTICS,
                 Opcode.SUMMARY_OFFSET, Opcode.FOOTER)
_DATA_ONLY = (Opcode.MESSAGE, Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.METADATA)
#: where a record may start after damage: a data-section opcode and a length under 2^40 (then checked in full)
_CANDIDATE = re.compile(rb"(?=[\x03\x04\x06\x09\x0c\x0f][\x00-\xff]{5}\x00\x00\x00)", re.DOTALL)
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_FOOTER_LENGTH = 8 + 8 + 4


def _human_bytes(n: int) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} bytes"


def _record_name(opcode: int) -> str:
    return _OPCODE_NAMES.get(opcode, f"unknown (opcode 0x{opcode:02x})")


class _RecordOverrun(Exception):
    """A field inside a record asks for more bytes than the record holds."""


class _Exact:
    """A byte buffer whose reads must be satisfied in full (no silent short reads)."""

    __slots__ = ("_view", "_pos")

    def __init__(self, data: bytes | memoryview):
        self._view = memoryview(data)
        self._pos = 0

    def read(self, n: int = -1) -> bytes:
        if n < 0 or self._pos + n > len(self._view):
            raise _RecordOverrun()
        out = self._view[self._pos:self._pos + n].tobytes()
        self._pos += n
        return out


def _parse(opcode: int, body: bytes | memoryview, budget: "DatasetReader | None" = None):
    """Parse one record from exactly its body; raise _RecordOverrun when a field runs past it.

    Metadata and Channel maps are parsed here, each entry counted against the
    reader's ``MAX_METADATA_ENTRIES`` (``budget``), so that a hostile map is
    refused before it fills memory.
    """
    cls = _RECORD_CLASSES.get(opcode)
    if cls is None:
        return None
    if opcode == Opcode.CHUNK:
        return _parse_chunk(body)
    stream = ReadDataStream(_Exact(body))
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < _MESSAGE_FIXED:
                raise _RecordOverrun()
            return Message.read(stream, len(body))
        if opcode == Opcode.METADATA:
            name, pos = _string_at(body, 0)
            return Metadata(name=name, metadata=_map_at(body, pos, budget))
        if opcode == Opcode.CHANNEL:
            cid, schema_id = struct.unpack_from("<HH", body, 0)
            topic, pos = _string_at(body, 4)
            encoding, pos = _string_at(body, pos)
            return Channel(id=cid, schema_id=schema_id, topic=topic, message_encoding=encoding,
                           metadata=_map_at(body, pos, budget))
        return cls.read(stream)
    except (EndOfFile, struct.error):
        raise _RecordOverrun() from None


def _string_at(body, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    pos += 4
    if n > len(body) - pos:
        raise _RecordOverrun()
    return str(body[pos:pos + n], "utf-8"), pos + n


def _map_at(body, pos: int, budget: "DatasetReader | None") -> dict[str, str]:
    """An MCAP map that must end inside its record, its entries counted against the budget."""
    (size,) = struct.unpack_from("<I", body, pos)
    pos += 4
    end = pos + size
    if end > len(body):
        raise _RecordOverrun()
    out: dict[str, str] = {}
    while pos < end:
        if budget is not None:
            budget._map_entries += 1
            if budget._map_entries > MAX_METADATA_ENTRIES:
                raise LimitExceededError(budget.path, f"more than {MAX_METADATA_ENTRIES} metadata entries (corrupt or hostile file)")
        key, pos = _string_at(body, pos)
        out[key], pos = _string_at(body, pos)
    if pos != end:
        raise _RecordOverrun()
    return out


@dataclass
class Skipped:
    """A span of a damaged file that :meth:`DatasetReader.salvage` could not use."""

    start: int   # byte offsets in the file, [start, end)
    end: int
    reason: str
    #: nothing good follows: the end of a file cut short (or damaged to its end)
    cut: bool = False


@dataclass
class _ScanState:
    data_crc: int
    offset: int
    in_data: bool = True
    first: bool = True
    done: bool = False
    damaged: bool = False  # salvage skipped something: the data-section CRC can no longer be checked
    deferred: "CorruptDatasetError | None" = None  # a metadata record refused, said at DataEnd

    def advance(self, prefix: bytes, body: bytes) -> None:
        if self.in_data:
            self.data_crc = zlib.crc32(body, zlib.crc32(prefix, self.data_crc))
        self.offset += 9 + len(body)


class _ChannelTrack:
    """Order and repeats on one channel: receive times going back, sequence numbers read before.

    Sequence numbers are checked only on a channel whose first two messages
    count up by one (seatrial's writer numbers every channel 0, 1, 2, ...);
    other writers may leave them 0. The numbers read are kept as sorted runs,
    so a file in order costs one run per channel.
    """

    __slots__ = ("first", "checked", "runs_lo", "runs_hi", "last_time", "last_seq", "backwards", "duplicates", "overflowed",
                 "count")

    def __init__(self):
        self.first: int | None = None
        self.checked = False
        self.runs_lo: list[int] = []
        self.runs_hi: list[int] = []
        self.last_time = self.last_seq = -1
        self.backwards = self.duplicates = self.count = 0
        self.overflowed = False

    def seen(self, seq: int, t: int) -> bool:
        if self.count == 1 and seq == self.first and t == self.last_time:  # the first message, again
            self.duplicates += 1
            return True
        self.count += 1
        if self.count == 1:
            self.first = seq
        elif self.count == 2 and seq == self.first + 1:
            self.checked = True
            self.runs_lo, self.runs_hi = [self.first], [self.first]
        if self.checked and not self.overflowed:
            lo, hi = self.runs_lo, self.runs_hi
            i = bisect_right(lo, seq) - 1
            if i >= 0 and seq <= hi[i]:
                self.duplicates += 1
                return True
            if i >= 0 and hi[i] + 1 == seq:
                hi[i] = seq
                if i + 1 < len(lo) and lo[i + 1] == seq + 1:  # joins the next run
                    hi[i] = hi[i + 1]
                    del lo[i + 1], hi[i + 1]
            elif i + 1 < len(lo) and lo[i + 1] == seq + 1:
                lo[i + 1] = seq
            else:
                lo.insert(i + 1, seq)
                hi.insert(i + 1, seq)
                if len(lo) > MAX_SEQUENCE_RUNS:
                    self.overflowed = True
                    self.runs_lo = self.runs_hi = []
        # out of order: the sequence number goes back on a numbered channel (a
        # recorder's receive time may step once, when its clock model takes
        # over from the host clock); else the receive time goes back
        if (seq < self.last_seq) if self.checked else (t < self.last_time):
            self.backwards += 1
        self.last_time, self.last_seq = t, seq
        return False
_CHUNK_HEAD = struct.Struct("<QQQII")  # start time, end time, uncompressed size and CRC, compression length


def _parse_chunk(body: bytes | memoryview) -> Chunk:
    """A chunk record from exactly its body (what mcap's Chunk.read does, without a read call per field)."""
    n = len(body)
    if n < _CHUNK_HEAD.size + 8:
        raise _RecordOverrun()
    start, end, size, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    if clen > n - pos - 8:
        raise _RecordOverrun()
    compression = str(bytes(body[pos:pos + clen]), "utf-8")
    pos += clen
    (dlen,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if dlen > n - pos:
        raise _RecordOverrun()
    return Chunk(compression=compression, data=bytes(body[pos:pos + dlen]), message_end_time=end,
                 message_start_time=start, uncompressed_crc=crc, uncompressed_size=size)


@dataclass
class ChannelSummary:
    topic: str
    schema: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    #: publish times (sensor time, int64 ns) in file order, for rate and gap analysis
    times: array = field(default_factory=lambda: array("q"), repr=False)


@dataclass
class DatasetSummary:
    path: str
    size_bytes: int
    channels: dict[str, ChannelSummary]
    metadata: dict[str, dict[str, str]]
    attachments: list[tuple[str, str, int]]  # name, media type, size
    chunks: int
    library: str
    truncated: bool = False
    #: (start_ns, end_ns, label, text) of every message on /annotations
    annotations: list[tuple[int, int, str, str]] = field(default_factory=list)
    profile: str = ""
    #: what reads but must be said (see DatasetReader.records)
    warnings: list[str] = field(default_factory=list)

    @property
    def start_ns(self) -> int | None:
        firsts = [c.first_ns for c in self.channels.values() if c.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [c.last_ns for c in self.channels.values() if c.last_ns is not None]
        return max(lasts) if lasts else None

    @property
    def dataset_info(self) -> dict[str, str]:
        return self.metadata.get(DATASET_METADATA, {})


@dataclass
class MessageBlock:
    """The messages of one chunk as arrays: ``data[start[i]:start[i] + length[i]]`` is message i's data.

    Times are int64 ns (MCAP's uint64 bits); ``channel`` indexes the reader's ``channels``.
    """

    data: np.ndarray
    channel: np.ndarray
    sequence: np.ndarray
    log_time: np.ndarray
    publish_time: np.ndarray
    start: np.ndarray
    length: np.ndarray

    def __len__(self) -> int:
        return int(self.channel.shape[0])

    @classmethod
    def of(cls, messages: list[Message]) -> MessageBlock:
        """A block of loose messages (those outside chunks)."""
        lengths = np.array([len(m.data) for m in messages], np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        col = lambda name: np.array([getattr(m, name) for m in messages], np.uint64).view(np.int64)  # noqa: E731
        return cls(np.frombuffer(b"".join(bytes(m.data) for m in messages) or b"\0", np.uint8),
                   col("channel_id"), col("sequence"), col("log_time"), col("publish_time"), starts, lengths)


class DatasetReader:
    """Read a seatrial (or any protobuf MCAP) dataset sequentially, safely.

    Parameters
    ----------
    path : path of the MCAP file
    max_chunk_bytes : int
        Largest uncompressed chunk accepted, bytes. Memory use is bounded by
        about this plus the largest record.
    max_record_bytes : int
        Largest record accepted (a chunk's compressed bytes, an attachment), bytes.

    Raises
    ------
    DatasetError
        From the constructor when the path is missing or not a regular file;
        its subclasses from the iterators when the content is not MCAP,
        cut short, damaged or over a limit. ``str()`` is one line:
        ``<path>: <what>``.
    """

    def __init__(self, path: str | os.PathLike, *, max_chunk_bytes: int = MAX_CHUNK_BYTES, max_record_bytes: int = MAX_RECORD_BYTES):
        self.path = str(path)
        self.max_chunk_bytes = int(max_chunk_bytes)
        self.max_record_bytes = int(max_record_bytes)
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            raise DatasetError(self.path, "no such file") from None
        except OSError as exc:
            raise DatasetError(self.path, exc.strerror or str(exc)) from None
        if stat.S_ISDIR(st.st_mode):
            raise DatasetError(self.path, "is a directory, not an MCAP file")
        if not stat.S_ISREG(st.st_mode):
            raise DatasetError(self.path, "not a regular file")
        self.size = st.st_size
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.library = ""
        self.profile = ""
        self.truncated = False
        self.footer: Footer | None = None
        self._said: set[str] = set()
        self._reset()

    # ---- records

    def _open(self) -> IO[bytes]:
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise DatasetError(self.path, exc.strerror or str(exc)) from None

    def records(self, *, allow_truncated: bool = False, blocks: bool = False,
                block_bytes: int = BULK_BYTES) -> Iterator[Any]:
        """Every record in file order, chunks expanded into their records.

        With blocks, a chunk gives its schema and channel records and then
        one :class:`MessageBlock` of all its messages (the bulk path of
        ``nav.dataset.load``), with the same checks; a run of chunks that hold
        only messages gives one MessageBlock of about ``block_bytes`` of
        message data (:meth:`_bulk_run`).

        Schema and Channel records are also collected in ``self.schemas`` and
        ``self.channels``. A file cut short raises TruncatedDatasetError after
        its last complete record, unless allow_truncated: then iteration ends
        after the last complete record (so after the last complete chunk) and
        ``self.truncated`` is set. Damage that is not a cut (a CRC mismatch, a
        record whose fields overrun it, a missing DataEnd, a message on a
        channel never defined, a time beyond int64, a decompression bomb)
        raises in either case.

        What reads but must be said is collected in ``self.warnings`` and
        issued once as a :class:`DatasetWarning` when the iteration ends: CRCs
        the file does not carry (so it could not be verified), chunks that
        repeat an earlier one and messages whose sequence number repeats on
        their channel (both read once: nothing is counted twice), sequence
        numbers that skip (records lost), sequence numbers or receive times
        that go back on a channel (chunks or records out of order).
        """
        self.block_bytes = max(1, int(block_bytes))
        yield from self._scan(allow_truncated=allow_truncated, salvage=False, blocks=blocks)

    def salvage(self) -> Iterator[Any]:
        """Every record that can still be trusted, for ``seatrial recover``: never raises on damage.

        Like ``records(allow_truncated=True)``, but a damaged record (a chunk
        or attachment whose CRC fails, a record that does not parse, a length
        that points nowhere) is skipped: a :class:`Skipped` item says where and
        why, and reading goes on at the next record, found by its length or,
        when the length itself is damaged, by scanning forward for the next
        record that checks. Messages on channels never defined are yielded
        (the caller counts them). The summary section's schemas and channels
        are yielded too (they may define channels whose records were lost).
        Raises only DatasetError for a file that is not MCAP at all.
        """
        yield from self._scan(allow_truncated=True, salvage=True)

    def _reset(self) -> None:
        self.truncated = False
        self.warnings = []
        self.chunks_read = 0
        self.verified = {"data_section": None, "summary": None}
        self._chunk_keys: set[tuple] = set()
        self._dup_chunks = 0
        self._no_crc = {"chunks": 0, "attachments": 0, "data_section": False, "summary": False}
        self._track: dict[int, _ChannelTrack] = {}
        self._metadata_bytes = 0
        self._map_entries = 0
        self._recover_notes: list[dict[str, str]] = []
        self._messages_read = 0
        self._statistics: Statistics | None = None

    def _scan(self, *, allow_truncated: bool, salvage: bool, blocks: bool = False) -> Iterator[Any]:
        self._reset()
        with self._open() as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                if not head:
                    raise NotMcapError(self.path, "empty file, not an MCAP file")
                if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
                    yield from self._cut(allow_truncated, 0)
                    return
                raise NotMcapError(self.path, "not an MCAP file")
            state = _ScanState(data_crc=zlib.crc32(head), offset=len(head))
            while True:
                f.seek(state.offset)
                if blocks and not salvage and state.in_data and not state.first:
                    items = self._bulk_run(f, state)
                    if items is not None:
                        yield from items
                        continue
                    f.seek(state.offset)
                try:
                    for item in self._next_record(f, state, allow_truncated, salvage, blocks):
                        yield item
                except CorruptDatasetError as exc:
                    if not salvage:
                        raise
                    start = state.offset
                    state.damaged = True
                    nxt = self._after(f, start)
                    if nxt is None:
                        nxt = self._resync(f, start + 1, state)
                    end = self.size if nxt is None else nxt
                    yield Skipped(start, end, exc.message, cut=nxt is None)
                    if nxt is None:
                        self.truncated = True
                        break
                    state.offset = nxt
                    continue
                if state.done:
                    break
            if state.deferred is not None:
                raise state.deferred
            self._finish(state)

    def _next_record(self, f: IO[bytes], st: "_ScanState", allow_truncated: bool, salvage: bool,
                     blocks: bool = False) -> Iterator[Any]:
        """Read, check and yield the record at ``st.offset`` (a chunk: its records); advance ``st``."""
        offset = st.offset
        prefix = f.read(9)
        if len(prefix) < 9:
            if salvage and len(prefix) and st.damaged:
                raise CorruptDatasetError(self.path, f"{len(prefix)} stray bytes at the end")
            st.done = True
            yield from self._cut(allow_truncated, offset)
            return
        opcode, length = struct.unpack("<BQ", prefix)
        name = _record_name(opcode)
        if st.first and opcode != Opcode.HEADER:
            raise CorruptDatasetError(self.path, "no header record after the MCAP magic (damaged or not MCAP)")
        if length > self.max_record_bytes:
            if allow_truncated and not salvage:
                self.truncated = True
                st.done = True
                return
            raise LimitExceededError(
                self.path,
                f"{name} record at byte {offset} claims {_human_bytes(length)}, over the "
                f"{_human_bytes(self.max_record_bytes)} limit (corrupt or hostile file)",
            )
        left = self.size - offset - 9
        if length > left:
            if salvage:
                raise CorruptDatasetError(self.path, f"{name} record at byte {offset} runs past the end of the file")
            if allow_truncated:
                self.truncated = True
                st.done = True
                return
            if length > left + self.max_chunk_bytes:  # far beyond any cut
                raise LimitExceededError(
                    self.path, f"{name} record at byte {offset} claims {_human_bytes(length)}, "
                    f"more than the file's {_human_bytes(self.size)} (corrupt or hostile file)",
                )
            yield from self._cut(False, offset)
        if opcode == Opcode.METADATA:
            self._metadata_bytes += length
            if self._metadata_bytes > MAX_METADATA_BYTES:
                raise LimitExceededError(
                    self.path, f"metadata record at byte {offset}: the file's metadata passes the "
                    f"{_human_bytes(MAX_METADATA_BYTES)} limit (corrupt or hostile file)",
                )
        # the data section ends at DataEnd; summary records before it, or data records after it, are damage
        if st.in_data and opcode in _SUMMARY_ONLY:
            raise CorruptDatasetError(
                self.path, f"{name} record at byte {offset} inside the data section "
                "(the DataEnd record is missing or damaged: the data cannot be verified)",
            )
        if not st.in_data and opcode in _DATA_ONLY:
            raise CorruptDatasetError(self.path, f"{name} record at byte {offset} after the data section's end (damaged)")
        body = f.read(length)
        if len(body) < length:  # the file shrank under us
            st.done = True
            yield from self._cut(allow_truncated, offset)
            return
        if opcode == Opcode.MESSAGE_INDEX or (blocks and opcode == Opcode.CHUNK_INDEX):
            # Message indexes only help seeking; a sequential reader has the
            # messages themselves. Their bytes are in the data-section CRC;
            # parsing them would cost more than reading the messages. The bulk
            # path skips chunk indexes likewise (their bytes are in the summary CRC).
            st.advance(prefix, body)
            return
        try:
            record = _parse(opcode, body, self)
        except _RecordOverrun:
            raise CorruptDatasetError(self.path, f"{name} record at byte {offset} is damaged (a field runs past its end)") from None
        except UnicodeDecodeError:
            raise CorruptDatasetError(self.path, f"{name} record at byte {offset} is damaged (a string is not UTF-8)") from None
        if record is None:  # unknown record type: skipped, as the MCAP spec requires
            st.advance(prefix, body)
            return
        if isinstance(record, Header):
            if not st.first:
                raise CorruptDatasetError(self.path, f"a second header record at byte {offset} (damaged)")
        elif isinstance(record, DataEnd):
            st.in_data = False
            if record.data_section_crc == 0:
                self._no_crc["data_section"] = True
            elif not st.damaged:
                if record.data_section_crc != st.data_crc:
                    if salvage:
                        self.verified["data_section"] = False
                    else:
                        raise CorruptDatasetError(self.path, "data section CRC mismatch (the file is damaged)")
                else:
                    self.verified["data_section"] = True
            if st.deferred is not None:
                raise st.deferred
        elif isinstance(record, Attachment):
            crc = struct.unpack_from("<I", body, length - 4)[0]
            if crc == 0:
                self._no_crc["attachments"] += 1
            elif crc != zlib.crc32(memoryview(body)[: length - 4]):
                raise CorruptDatasetError(self.path, f"attachment {record.name[:80]!r} at byte {offset}: CRC mismatch")
            self._check_time(record.log_time, f"attachment at byte {offset}")
            self._check_time(record.create_time, f"attachment at byte {offset}")
        elif isinstance(record, Metadata):
            if record.name == DATASET_METADATA:  # refuses values no consumer could use
                try:
                    _check_dataset_info(decode_metadata_values(record.metadata, self.path), self.path)
                except CorruptDatasetError as exc:
                    if salvage:
                        raise
                    # held back, not yielded: said at the data section's end, unless its CRC names the damage first
                    st.deferred = st.deferred or exc
                    st.first = False
                    st.advance(prefix, body)
                    return
            elif record.name == RECOVER_METADATA:
                self._recover_notes.append(dict(record.metadata))
        elif isinstance(record, Footer):
            if salvage:  # the summary is rebuilt; its CRC says whether its Statistics can be trusted
                st.done = True
                try:
                    self._check_summary_crc(f, record, offset)
                except CorruptDatasetError:
                    self.verified["summary"] = False
                yield record
                return
            self._check_summary_crc(f, record, offset)
            self.footer = record
            f.seek(offset + 9 + length)
            tail = f.read(len(MCAP_MAGIC))
            if tail != MCAP_MAGIC:
                if len(tail) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(tail):
                    st.done = True
                    yield from self._cut(allow_truncated, offset + 9 + length)
                    return
                raise CorruptDatasetError(self.path, "bad MCAP magic at the end of the file")
            st.done = True
            yield record
            return
        elif isinstance(record, Message):
            self._check_message(record, f"message at byte {offset}", salvage)
        if isinstance(record, Chunk) and blocks:
            items = self._chunk_block(record, offset)
            st.first = False
            st.advance(prefix, body)
            yield from items
            return
        if isinstance(record, Chunk):
            # checked whole before anything of it is yielded: a damaged chunk is skipped entire
            records = self._chunk_records(record, offset, salvage)
            st.first = False
            st.advance(prefix, body)
            for r in records:
                if isinstance(r, Message):
                    if self._is_duplicate(r):
                        continue
                    self._messages_read += 1
                else:
                    self._note(r)
                yield r
            return
        st.first = False
        st.advance(prefix, body)
        self._note(record)
        if isinstance(record, Message):
            if self._is_duplicate(record):
                return
            self._messages_read += 1
        elif isinstance(record, Statistics):
            self._statistics = record
        yield record

    def _check_time(self, t: int, where: str) -> None:
        if t > MAX_TIME_NS:
            raise CorruptDatasetError(self.path, f"{where}: time {t} ns is beyond int64 (damaged)")

    def _check_message(self, m: Message, where: str, salvage: bool) -> None:
        if m.log_time > MAX_TIME_NS or m.publish_time > MAX_TIME_NS:
            raise CorruptDatasetError(self.path, f"{where}: time {max(m.log_time, m.publish_time)} ns is beyond int64 (damaged)")
        if m.channel_id not in self.channels and not salvage:
            raise CorruptDatasetError(self.path, f"{where}: message on unknown channel {m.channel_id} (its channel record is missing or damaged)")

    def _is_duplicate(self, m: Message) -> bool:
        """Track order and repeats per channel; True for a message already read (its sequence number seen)."""
        tr = self._track.get(m.channel_id)
        if tr is None:
            tr = self._track[m.channel_id] = _ChannelTrack()
        return tr.seen(m.sequence, m.log_time)

    def _after(self, f: IO[bytes], start: int) -> int | None:
        """The end of the damaged record at ``start`` when its length leads to another plausible record, else None."""
        f.seek(start)
        prefix = f.read(9)
        if len(prefix) < 9:
            return None
        length = struct.unpack_from("<Q", prefix, 1)[0]
        nxt = start + 9 + length
        if length > self.size - start - 9:
            return None
        f.seek(nxt)
        head = f.read(9)
        if len(head) == 9:
            op2, len2 = struct.unpack("<BQ", head)
            if op2 in _RECORD_CLASSES and len2 <= self.size - nxt - 9:
                return nxt
        return None

    def _resync(self, f: IO[bytes], start: int, st: "_ScanState") -> int | None:
        """The offset of the next record at or after ``start`` that reads and checks, or None."""
        pos = start
        block = 1 << 22
        while pos < self.size - 9:
            f.seek(pos)
            buf = f.read(block + 9)
            for m in _CANDIDATE.finditer(buf):
                q = pos + m.start()
                opcode, length = struct.unpack_from("<BQ", buf, m.start())
                if length > self.size - q - 9 or length > self.max_record_bytes:
                    continue
                if self._checks_at(f, q, opcode, length, st):
                    return q
            pos += block
        return None

    def _checks_at(self, f: IO[bytes], q: int, opcode: int, length: int, st: "_ScanState") -> bool:
        """Whether a record that reads and verifies starts at byte q (only records that can be verified count)."""
        if opcode not in (Opcode.CHUNK, Opcode.ATTACHMENT, Opcode.DATA_END) and length > 1 << 20:
            return False
        f.seek(q + 9)
        body = f.read(length)
        try:
            record = _parse(opcode, body, None)
            if isinstance(record, Chunk):
                if record.uncompressed_crc == 0 or record.uncompressed_size > self.max_chunk_bytes:
                    return False
                data = _decompress(record, record.uncompressed_size, self.path)
                return zlib.crc32(data) == record.uncompressed_crc
            if isinstance(record, Attachment):
                crc = struct.unpack_from("<I", body, length - 4)[0]
                return crc != 0 and crc == zlib.crc32(memoryview(body)[: length - 4])
            if isinstance(record, DataEnd):
                # the end of the data: the summary follows, or the footer
                f.seek(q + 9 + length)
                nxt = f.read(1)
                return bool(nxt) and nxt[0] in (*_SUMMARY_ONLY, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.FOOTER)
            if isinstance(record, (Schema, Channel, Metadata)):
                # no CRC of their own: trusted only when the next record starts right after them
                f.seek(q + 9 + length)
                nxt = f.read(9)
                if len(nxt) < 9:
                    return False
                op2, len2 = struct.unpack("<BQ", nxt)
                return op2 in _RECORD_CLASSES and len2 <= self.size - (q + 9 + length) - 9
        except (DatasetError, _RecordOverrun, UnicodeDecodeError):
            return False
        return False

    def _finish(self, st: "_ScanState") -> None:
        """Compose the warnings of a finished pass, and issue each once."""
        no = self._no_crc
        missing = []
        if no["data_section"]:
            missing.append("no data-section CRC")
        if no["chunks"]:
            missing.append(f"{no['chunks']} of {self.chunks_read} chunks without a CRC")
        if no["attachments"]:
            missing.append(f"{no['attachments']} attachments without a CRC")
        if no["summary"]:
            missing.append("no summary CRC")
        if missing:
            self.warnings.append(f"not verified: {', '.join(missing)} (the writer did not compute them)")
        for note in self._recover_notes:  # a recovered file says what its recovery could not vouch for
            what = f"recovered from a {note.get('input', 'damaged')} file"
            if note.get("unverified"):
                self.warnings.append(f"{what}: {note['unverified']} could not be verified (see its {RECOVER_METADATA} metadata)")
            lost = note.get("messages_lost", "0")
            if lost == "unknown":
                self.warnings.append(f"{what}: how many of its messages were lost is not known")
            elif lost != "0":
                self.warnings.append(f"{what}: {lost} of its messages lost")
        stats = self._statistics
        if stats is not None and not self.truncated and stats.message_count != self._messages_read:
            self.warnings.append(f"the summary counts {stats.message_count} messages, the data section holds "
                                 f"{self._messages_read} (records or chunks lost or added)")
        if self._dup_chunks:
            self.warnings.append(f"{self._dup_chunks} chunks repeat an earlier chunk (each read once)")
        for cid, tr in sorted(self._track.items()):
            ch = self.channels.get(cid)
            topic = ch.topic if ch is not None else f"channel {cid}"
            if tr.duplicates:
                self.warnings.append(f"{topic}: {tr.duplicates} messages repeat an earlier sequence number (each read once)")
            if tr.backwards:
                what = "sequence number" if tr.checked else "receive time"
                self.warnings.append(f"{topic}: {what} goes back {tr.backwards} times (chunks or records out of order)")
            if tr.checked and not tr.overflowed and len(tr.runs_lo) > 1:
                lo, hi = tr.runs_lo, tr.runs_hi
                missing = sum(lo[i + 1] - hi[i] - 1 for i in range(len(lo) - 1))
                self.warnings.append(f"{topic}: {missing} messages missing (its sequence numbers skip "
                                     f"{len(lo) - 1} times: records or chunks lost)")
            if tr.overflowed:
                self.warnings.append(f"{topic}: sequence numbers too scattered to check for repeats")
        for ch in self.channels.values():
            mismatch = self._contract_mismatch(ch)
            if mismatch:
                self.warnings.append(mismatch)
        for text in self.warnings:
            if text not in self._said:
                self._said.add(text)
                warnings.warn(DatasetWarning(f"{self.path}: {text}"), stacklevel=4)

    def _contract_mismatch(self, channel: Channel) -> str:
        """Why a standard topic's channel does not carry the contract's message, or ''."""
        from schemas.messages import TOPICS

        want = TOPICS.get(channel.topic)
        schema = self.schemas.get(channel.schema_id)
        if want is None or schema is None or schema.name == want.DESCRIPTOR.full_name:
            return ""
        return (f"channel {channel.topic} carries {schema.name[:80]!r}, not the data contract's "
                f"{want.DESCRIPTOR.full_name}")

    def _cut(self, allow_truncated: bool, offset: int) -> Iterator[Any]:
        if allow_truncated:
            self.truncated = True
            return
        raise TruncatedDatasetError(
            self.path, f"file ends at byte {self.size} before its footer (cut short; `seatrial recover` can save it)"
        )
        yield  # pragma: no cover - makes this a generator

    def _check_summary_crc(self, f: IO[bytes], footer: Footer, footer_offset: int) -> None:
        if footer.summary_crc == 0:
            self._no_crc["summary"] = True
            return
        start = footer.summary_start or footer_offset
        end = footer_offset + 9 + 8 + 8  # through summary_offset_start
        if not 0 < start <= footer_offset:
            raise CorruptDatasetError(self.path, f"footer points its summary at byte {footer.summary_start}, outside the file")
        f.seek(start)
        crc = 0
        todo = end - start
        while todo:
            piece = f.read(min(todo, 1 << 20))
            if not piece:
                break
            crc = zlib.crc32(piece, crc)
            todo -= len(piece)
        if crc != footer.summary_crc:
            raise CorruptDatasetError(self.path, "summary section CRC mismatch (the file is damaged)")
        self.verified["summary"] = True

    def _note(self, record) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Header):
            self.library = record.library
            self.profile = record.profile

    def _chunk_data(self, chunk: Chunk, where: str) -> bytes | None:
        """A chunk's records, decompressed within its declared size (and the size bound), CRC checked;
        None for a chunk that repeats one read before (said at the end, read once)."""
        size = chunk.uncompressed_size
        if size > self.max_chunk_bytes:
            raise LimitExceededError(
                self.path, f"{where} claims {_human_bytes(size)} uncompressed, over the "
                f"{_human_bytes(self.max_chunk_bytes)} limit (corrupt or hostile file)",
            )
        data = _decompress(chunk, size, self.path, where)
        if chunk.uncompressed_crc == 0:
            self._no_crc["chunks"] += 1
        elif zlib.crc32(data) != chunk.uncompressed_crc:
            raise CorruptDatasetError(self.path, f"{where}: CRC mismatch (the chunk is damaged)")
        self.chunks_read += 1
        key = (chunk.message_start_time, chunk.message_end_time, size, chunk.uncompressed_crc or zlib.crc32(data))
        if key in self._chunk_keys:
            self._dup_chunks += 1
            return None
        self._chunk_keys.add(key)
        return data

    def _chunk_block(self, chunk: Chunk, offset: int) -> list[Any]:
        """A chunk's schema and channel records, then its messages as one MessageBlock (compiled walk).

        The same checks as :meth:`_chunk_records`, on arrays: the chunk whole
        (size, decompression, CRC, structure) before anything is returned, no
        time beyond int64, no message on an unknown channel, a repeated chunk
        read once, and every channel's order and repeats tracked as
        :meth:`_is_duplicate` does (in bulk where a channel's sequence numbers
        simply go on counting up, message by message otherwise), repeated
        messages left out of the block.
        """
        from schemas.wire import chunk_records

        where = f"chunk at byte {offset}"
        data = self._chunk_data(chunk, where)
        if data is None:
            return []
        u8 = np.frombuffer(data, np.uint8)
        opcode, start, length, channel, sequence, log_time, publish_time, error = chunk_records(u8)
        if error >= 0:  # the record-by-record walk names the damage exactly
            self._chunk_keys.discard((chunk.message_start_time, chunk.message_end_time, chunk.uncompressed_size,
                                      chunk.uncompressed_crc or zlib.crc32(data)))
            self.chunks_read -= 1
            self._chunk_records(chunk, offset)
            raise CorruptDatasetError(self.path, f"{where}: damaged")  # pragma: no cover - the walk above raises
        out: list[Any] = []
        known = set(self.channels)
        for k in np.flatnonzero((opcode == _OP_SCHEMA) | (opcode == _OP_CHANNEL)).tolist():
            try:
                record = _parse(int(opcode[k]), memoryview(data)[start[k]:start[k] + length[k]], self)
            except (_RecordOverrun, UnicodeDecodeError):
                raise CorruptDatasetError(self.path, f"{where}: damaged {_record_name(int(opcode[k]))} record") from None
            if isinstance(record, Channel):
                known.add(record.id)
            out.append(record)
        is_message = opcode == _OP_MESSAGE
        if not is_message.any():
            for r in out:
                self._note(r)
            return out
        channel, sequence = channel[is_message], sequence[is_message]
        log_time, publish_time = log_time[is_message], publish_time[is_message]
        late = (log_time > MAX_TIME_NS) | (publish_time > MAX_TIME_NS)
        if late.any():
            i = int(np.flatnonzero(late)[0])
            raise CorruptDatasetError(self.path, f"{where}: a message's time {max(int(log_time[i]), int(publish_time[i]))} "
                                                 f"ns is beyond int64 (damaged)")
        ids = np.unique(channel)
        unknown = [int(c) for c in ids.tolist() if int(c) not in known]
        if unknown:
            raise CorruptDatasetError(self.path, f"{where}: message on unknown channel {unknown[0]} "
                                                 f"(its channel record is missing or damaged)")
        keep = self._track_block(channel, sequence, log_time, ids)
        for r in out:
            self._note(r)
        if keep is not None:
            channel, sequence, log_time, publish_time = channel[keep], sequence[keep], log_time[keep], publish_time[keep]
            starts, lengths = start[is_message][keep], length[is_message][keep]
        else:
            starts, lengths = start[is_message], length[is_message]
        self._messages_read += int(channel.shape[0])
        if channel.shape[0]:
            out.append(MessageBlock(u8, channel, sequence, log_time.view(np.int64), publish_time.view(np.int64),
                                    starts, lengths))
        return out

    def _bulk_run(self, f: IO[bytes], st: "_ScanState") -> list[Any] | None:
        """The run of chunk and message-index records at ``st.offset`` read in bulk: [] or [one MessageBlock]
        of all their messages, ``st`` advanced past them; None when the first record is not for this path.

        What :meth:`_next_record` and :meth:`_chunk_block` do record by record, with the same checks, on up to
        ``BULK_BYTES`` of the file at a time: each record within ``max_record_bytes``, each chunk's fields inside
        it, its declared size within ``max_chunk_bytes``, one zstd frame decompressed to exactly that size (never
        more: the frame's declared size must be it, else the output is bounded by it), its CRC, a repeated chunk
        read once, only messages inside (of known channels, times within int64), every record's bytes in the
        data-section CRC, and every channel's order and repeats tracked (:meth:`_track_block`, over the run). The
        run ends before the first record that is anything else or fails any check: :meth:`_next_record` then
        reads that one and says exactly what is wrong with it.
        """
        from schemas.wire import chunk_heads, chunks_messages, top_records

        buf = f.read(min(BULK_BYTES, self.size - st.offset))
        u8 = np.frombuffer(buf, np.uint8)
        opcode, start, length, _ = top_records(u8, self.max_record_bytes)
        if not len(opcode):
            return None
        is_chunk = opcode == Opcode.CHUNK
        ci = np.flatnonzero(is_chunk)
        t0, t1, size, crc, zstd, dstart, dlen, ok = chunk_heads(u8, start[ci], length[ci])
        stop = len(ci)          # the first chunk the run does not take
        view = memoryview(buf)
        dctx = zstandard.ZstdDecompressor()
        outs: list[bytes] = []
        keys: list[tuple] = []
        taken: list[int] = []   # per chunk read: its index in outs, -1 for a repeat
        run_keys = set()
        total = 0
        for j in range(len(ci)):
            sz = int(size[j])
            if not ok[j] or not zstd[j] or sz > self.max_chunk_bytes:
                stop = j
                break
            frame = view[dstart[j]:dstart[j] + dlen[j]]
            try:
                declared = zstandard.frame_content_size(frame)
                if declared not in (sz, zstandard.CONTENTSIZE_UNKNOWN):
                    stop = j
                    break
                out = dctx.decompress(frame, max_output_size=sz + 1)
            except Exception:  # noqa: BLE001 - any failure: the record-by-record path names it
                stop = j
                break
            c = int(crc[j])
            if len(out) != sz or (c != 0 and zlib.crc32(out) != c):
                stop = j
                break
            key = (int(t0[j]), int(t1[j]), sz, c or zlib.crc32(out))
            if key in self._chunk_keys or key in run_keys:
                taken.append(-1)
            else:
                run_keys.add(key)
                taken.append(len(outs))
                outs.append(out)
            keys.append(key)
            total += sz
            if total >= self.block_bytes:     # a block of about the size the caller asked for
                stop = j + 1
                break
        # the messages of the chunks decompressed: the run shortens to the first chunk that holds anything else
        sizes = [len(o) for o in outs]
        bounds = np.zeros(len(outs) + 1, np.int64)
        np.cumsum(sizes, out=bounds[1:])
        data = np.frombuffer(b"".join(outs) or b"\0", np.uint8)
        chunk, mstart, mlen, channel, sequence, log_time, publish_time, bad = chunks_messages(data, bounds)
        known = np.array(sorted(self.channels), np.int64)
        wrong = (log_time > MAX_TIME_NS) | (publish_time > MAX_TIME_NS) | ~np.isin(channel, known)
        first_bad = min(int(bad) if bad >= 0 else len(outs), int(chunk[np.argmax(wrong)]) if wrong.any() else len(outs))
        if first_bad < len(outs):   # back to the chunk read that holds it
            stop = min(stop, taken.index(first_bad))
        n_out = sum(1 for k in taken[:stop] if k >= 0)   # the chunks whose messages the run gives
        if stop == 0:
            end = int(start[ci[0]]) - 9 if len(ci) else None
        else:
            end = int(start[ci[stop]]) - 9 if stop < len(ci) else None
        if end is None:   # every chunk taken: the run goes on to its last record
            end = int(start[-1] + length[-1])
        if end == 0:
            return None
        keep = chunk < n_out
        for j in range(stop):
            if taken[j] < 0:    # a chunk read before (here or earlier): read once, said at the end
                self._dup_chunks += 1
            else:
                self._chunk_keys.add(keys[j])
        st.data_crc = zlib.crc32(view[:end], st.data_crc)
        st.offset += end
        self.chunks_read += stop
        if not keep.any():
            return []
        channel, sequence = channel[keep], sequence[keep]
        log_time, publish_time = log_time[keep].view(np.int64), publish_time[keep].view(np.int64)
        mstart, mlen = mstart[keep], mlen[keep]
        kept = self._track_block(channel, sequence, log_time.view(np.uint64), np.unique(channel))
        if kept is not None:
            channel, sequence, log_time, publish_time = channel[kept], sequence[kept], log_time[kept], publish_time[kept]
            mstart, mlen = mstart[kept], mlen[kept]
        self._messages_read += int(channel.shape[0])
        if not channel.shape[0]:
            return []
        return [MessageBlock(data, channel, sequence, log_time, publish_time, mstart, mlen)]

    def _track_block(self, channel: np.ndarray, sequence: np.ndarray, log_time: np.ndarray,
                     ids: np.ndarray) -> np.ndarray | None:
        """:meth:`_is_duplicate` over a block; a mask of the messages to keep, or None for all of them.

        The messages are grouped by channel once (a stable sort keeps each
        channel's file order); a channel whose sequence numbers go on counting
        up by one from where its track left off is taken in bulk, any other
        message by message through its track.
        """
        order = np.argsort(channel, kind="stable")
        ch, seq, t = channel[order], sequence[order], log_time[order]
        n = ch.shape[0]
        starts = np.flatnonzero(np.concatenate(([True], ch[1:] != ch[:-1])))
        ends = np.append(starts[1:], n)
        step_ok = np.concatenate((np.diff(seq) == 1, [True]))  # seq[k + 1] == seq[k] + 1
        step_ok[ends - 1] = True                               # a channel's last message ends its run
        runs = np.minimum.reduceat(step_ok, starts) if n else step_ok
        keep = None
        for g, (lo, hi) in enumerate(zip(starts.tolist(), ends.tolist())):
            cid = int(ch[lo])
            tr = self._track.get(cid)
            if tr is None:
                tr = self._track[cid] = _ChannelTrack()
            if (runs[g] and tr.checked and not tr.overflowed and tr.runs_hi and tr.runs_hi[-1] == tr.last_seq
                    and int(seq[lo]) == tr.last_seq + 1):
                tr.runs_hi[-1] = tr.last_seq = int(seq[hi - 1])  # one run goes on: nothing repeats, nothing goes back
                tr.last_time = int(t[hi - 1])
                tr.count += hi - lo
                continue
            for k in range(lo, hi):
                if tr.seen(int(seq[k]), int(t[k])):
                    if keep is None:
                        keep = np.ones(n, bool)
                    keep[int(order[k])] = False
        return keep

    def _chunk_records(self, chunk: Chunk, offset: int, salvage: bool = False) -> Iterator[Any]:
        """The records of a chunk, checked whole (CRC, structure, channels, times) before any is returned."""
        where = f"chunk at byte {offset}"
        data = self._chunk_data(chunk, where)
        if data is None:
            return iter(())
        view = memoryview(data)
        n = len(data)
        pos = 0
        parsed: dict[int, Any] = {}  # offset -> Schema/Channel record
        known = set(self.channels)
        while pos < n:  # check the whole chunk first; no objects made for its messages yet
            if n - pos < 9:
                raise CorruptDatasetError(self.path, f"{where}: damaged (a record header runs past the chunk's end)")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            pos += 9
            if length > n - pos:
                raise CorruptDatasetError(self.path, f"{where}: damaged ({_record_name(opcode)} record runs past the chunk's end)")
            if opcode == Opcode.MESSAGE:
                if length < _MESSAGE_FIXED:
                    raise CorruptDatasetError(self.path, f"{where}: damaged message record (shorter than its fixed fields)")
                channel_id, _, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, pos)
                if log_time > MAX_TIME_NS or publish_time > MAX_TIME_NS:
                    raise CorruptDatasetError(self.path, f"{where}: a message's time {max(log_time, publish_time)} ns is beyond int64 (damaged)")
                if channel_id not in known and not salvage:
                    raise CorruptDatasetError(self.path, f"{where}: message on unknown channel {channel_id} (its channel record is missing or damaged)")
            elif opcode in _CHUNK_RECORDS:
                try:
                    record = _parse(opcode, view[pos:pos + length], self)
                except (_RecordOverrun, UnicodeDecodeError):
                    raise CorruptDatasetError(self.path, f"{where}: damaged {_record_name(opcode)} record") from None
                if isinstance(record, Channel):
                    known.add(record.id)
                parsed[pos - 9] = record
            pos += length
        return self._chunk_items(data, parsed)

    @staticmethod
    def _chunk_items(data: bytes, parsed: dict[int, Any]) -> Iterator[Any]:
        """The records of a checked chunk, messages made one at a time."""
        n = len(data)
        pos = 0
        head = _MESSAGE_HEAD.unpack_from
        while pos < n:
            opcode, length = struct.unpack_from("<BQ", data, pos)
            if opcode == Opcode.MESSAGE:
                channel_id, sequence, log_time, publish_time = head(data, pos + 9)
                yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                              data=data[pos + 9 + _MESSAGE_FIXED:pos + 9 + length])
            elif pos in parsed:
                yield parsed[pos]
            pos += 9 + length

    # ---- messages

    def messages(self, topics: Iterable[str] | None = None, *, allow_truncated: bool = False) -> Iterator[tuple[Channel, Message]]:
        """(channel, message) for every message, in file order, optionally only some topics."""
        wanted = None if topics is None else set(topics)
        for record in self.records(allow_truncated=allow_truncated):
            if isinstance(record, Message):
                channel = self.channels.get(record.channel_id)
                if channel is None:
                    raise CorruptDatasetError(self.path, f"message on unknown channel {record.channel_id}")
                if wanted is None or channel.topic in wanted:
                    yield channel, record

    def decoded(self, topics: Iterable[str] | None = None, *, allow_truncated: bool = False) -> Iterator[tuple[str, Any, Message]]:
        """(topic, decoded protobuf message, raw mcap Message) for each message."""
        decoders: dict[int, Any] = {}
        for channel, message in self.messages(topics, allow_truncated=allow_truncated):
            cls = decoders.get(channel.id)
            if cls is None:
                cls = self.message_class(channel)
                decoders[channel.id] = cls
            obj = cls()
            try:
                obj.ParseFromString(message.data)
            except Exception:
                raise CorruptDatasetError(self.path, f"message on {channel.topic} does not decode as {cls.DESCRIPTOR.full_name}") from None
            yield channel.topic, obj, message

    def message_class(self, channel: Channel):
        """The protobuf class for a channel: the contract's own, or built from the file's schema."""
        schema = self.schemas.get(channel.schema_id)
        if schema is None:
            raise CorruptDatasetError(self.path, f"channel {channel.topic} has no schema")
        mismatch = self._contract_mismatch(channel)
        if mismatch:  # its messages would decode as the wrong thing, or not at all
            raise CorruptDatasetError(self.path, mismatch)
        if schema.encoding != "protobuf":
            raise DatasetError(self.path, f"channel {channel.topic}: schema encoding {schema.encoding!r} is not protobuf")
        cls = MESSAGE_TYPES.get(schema.name)
        if cls is not None:
            return cls
        from google.protobuf import descriptor_pool, message_factory
        from google.protobuf.descriptor_pb2 import FileDescriptorSet

        fds = FileDescriptorSet()
        try:
            fds.ParseFromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        except Exception:
            raise CorruptDatasetError(self.path, f"schema {schema.name!r} is not a valid protobuf descriptor set") from None

    # ---- summary

    def summary(self, *, allow_truncated: bool = False) -> DatasetSummary:
        """Scan the whole file: channels with counts and times, metadata, attachments, annotations."""
        channels: dict[str, ChannelSummary] = {}
        by_id: dict[int, ChannelSummary] = {}
        metadata: dict[str, dict[str, str]] = {}
        attachments: list[tuple[str, str, int]] = []
        annotations: list[tuple[int, int, str, str]] = []
        annotation_ids: set[int] = set()
        chunks = 0
        annotation_cls = MESSAGE_TYPES.get("seatrial.v1.Annotation")
        for record in self.records(allow_truncated=allow_truncated):
            if isinstance(record, Message):
                cs = by_id.get(record.channel_id)
                if cs is None:
                    raise CorruptDatasetError(self.path, f"message on unknown channel {record.channel_id}")
                t = record.publish_time or record.log_time
                cs.count += 1
                cs.times.append(t)
                if cs.first_ns is None or t < cs.first_ns:
                    cs.first_ns = t
                if cs.last_ns is None or t > cs.last_ns:
                    cs.last_ns = t
                if record.channel_id in annotation_ids:
                    a = annotation_cls()
                    try:
                        a.ParseFromString(record.data)
                    except Exception:
                        raise CorruptDatasetError(self.path, "a message on /annotations does not decode as an Annotation") from None
                    annotations.append((a.start_ns, a.end_ns, a.label, a.text))
            elif isinstance(record, Channel):
                sch = self.schemas.get(record.schema_id)
                if record.topic not in channels:
                    channels[record.topic] = ChannelSummary(record.topic, sch.name if sch else "", record.message_encoding)
                by_id[record.id] = channels[record.topic]
                if sch is not None and sch.name == "seatrial.v1.Annotation":
                    annotation_ids.add(record.id)
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                attachments.append((record.name, record.media_type, len(record.data)))
            elif isinstance(record, ChunkIndex):
                chunks += 1
        return DatasetSummary(
            path=self.path, size_bytes=self.size, channels=channels, metadata=metadata,
            attachments=attachments, chunks=chunks, library=self.library, truncated=self.truncated,
            annotations=sorted(annotations), profile=self.profile, warnings=list(self.warnings),
        )

    def attachment(self, name: str) -> bytes | None:
        """The data of the first attachment with this name, or None."""
        for record in self.records():
            if isinstance(record, Attachment) and record.name == name:
                return record.data
        return None

    def attachments(self) -> list[Attachment]:
        """Every attachment record (name, media_type, data, times), in file order."""
        return [r for r in self.records() if isinstance(r, Attachment)]

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records by name."""
        return {r.name: dict(r.metadata) for r in self.records() if isinstance(r, Metadata)}


def _decompress(chunk: Chunk, size: int, path: str, where: str = "chunk") -> bytes:
    """Decompress a chunk, never producing more than its declared size (plus one byte to detect a lie)."""
    if chunk.compression == "":
        if len(chunk.data) != size:
            raise CorruptDatasetError(path, f"{where}: uncompressed size does not match its header")
        return bytes(chunk.data)
    try:
        if chunk.compression == "zstd":
            reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data), read_across_frames=True)
            data = _read_bounded(reader, size + 1)
        elif chunk.compression == "lz4":
            import lz4.frame

            d = lz4.frame.LZ4FrameDecompressor()
            data = d.decompress(chunk.data, max_length=size + 1)
        else:
            raise CorruptDatasetError(path, f"{where}: unsupported compression {chunk.compression!r}")
    except DatasetError:
        raise
    except Exception:
        raise CorruptDatasetError(path, f"{where}: {chunk.compression} data does not decompress (damaged)") from None
    if len(data) > size:
        raise LimitExceededError(path, f"{where}: decompresses to more than the {_human_bytes(size)} it declares (corrupt or a decompression bomb)")
    if len(data) < size:
        raise CorruptDatasetError(path, f"{where}: decompresses to fewer bytes than it declares (damaged)")
    return data


def _read_bounded(reader, limit: int) -> bytes:
    parts = []
    got = 0
    while got < limit:
        piece = reader.read(min(1 << 20, limit - got))
        if not piece:
            break
        parts.append(piece)
        got += len(piece)
    return b"".join(parts)


__all__ = [
    "ChannelSummary", "CorruptDatasetError", "DATASET_METADATA", "DatasetError", "DatasetReader", "DatasetSummary",
    "DatasetWarning", "RECOVER_METADATA", "Skipped",
    "DatasetWriter", "LimitExceededError", "MessageBlock", "decode_metadata_values", "NotMcapError", "TruncatedDatasetError", "location_fix_from",
]


