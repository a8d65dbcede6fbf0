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
import stat
import struct
import zlib
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
    MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset,
)
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from schemas.messages import MESSAGE_TYPES, SCHEMA_VERSION, GnssFix, LocationFix

DATASET_METADATA = "seatrial.dataset"
PROFILE = ""  # plain protobuf channels, no ROS profile
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: largest uncompressed chunk accepted (our writer closes chunks at 1 MiB / 1 s)
MAX_CHUNK_BYTES = 256 * 2**20
#: largest single record accepted outside chunks (attachments included)
MAX_RECORD_BYTES = 1 * 2**30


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


# --------------------------------------------------------------------------- writer


def _meta_value(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def decode_metadata_values(raw: dict[str, str], *, round_trip: bool = False) -> dict[str, Any]:
    """The inverse of the writer's value encoding: JSON values decoded, other text kept as is.

    With round_trip, a value is decoded only where the writer's encoding
    gives its stored text back exactly (``"1.50"`` stays text, ``"1.5"``
    becomes 1.5): export then import rewrites the metadata byte for byte.
    """
    out: dict[str, Any] = {}
    for k, v in raw.items():
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
            continue
        if round_trip and (isinstance(out[k], str) or _meta_value(out[k]) != v):
            out[k] = v
    return out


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
        A chunk is closed once it spans this much data time (s); default 1.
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
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_bytes,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,
        )
        self._writer.start(profile=PROFILE, library=f"seatrial {_version()}")
        self._add = _MessageAdder.of(self._writer, chunk_bytes)
        self._chunk_ns = int(chunk_seconds * 1e9)
        self._chunk_start_ns: int | None = None  # earliest and latest log time in the open chunk
        self._chunk_end_ns: int | None = None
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
        # close the chunk before it would span chunk_seconds of log time, whichever way time runs
        lo, hi = self._chunk_start_ns, self._chunk_end_ns
        if lo is None:
            self._chunk_start_ns = self._chunk_end_ns = log_time_ns
        elif max(hi, log_time_ns) - min(lo, log_time_ns) >= self._chunk_ns:
            self._close_chunk()
            self._chunk_start_ns = self._chunk_end_ns = log_time_ns
        elif log_time_ns < lo:
            self._chunk_start_ns = log_time_ns
        elif log_time_ns > hi:
            self._chunk_end_ns = log_time_ns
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
        self._chunk_start_ns = self._chunk_end_ns = None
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
            index = cb.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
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


def _parse(opcode: int, body: bytes | memoryview):
    """Parse one record from exactly its body; raise _RecordOverrun when a field runs past it."""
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
        return cls.read(stream)
    except (EndOfFile, struct.error):
        raise _RecordOverrun() from None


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

    # ---- records

    def _open(self) -> IO[bytes]:
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise DatasetError(self.path, exc.strerror or str(exc)) from None

    def records(self, *, allow_truncated: bool = False, blocks: bool = False) -> Iterator[Any]:
        """Every record in file order, chunks expanded into their records.

        With blocks, a chunk gives its schema and channel records and then
        one :class:`MessageBlock` of all its messages (the bulk path of
        ``nav.dataset.load``), with the same checks.

        Schema and Channel records are also collected in ``self.schemas`` and
        ``self.channels``. A file cut short raises TruncatedDatasetError after
        its last complete record, unless allow_truncated: then iteration ends
        after the last complete record (so after the last complete chunk) and
        ``self.truncated`` is set. Damage that is not a cut (a CRC mismatch, a
        record whose fields overrun it, a decompression bomb) raises in
        either case.
        """
        self.truncated = False
        with self._open() as f:
            head = f.read(len(MCAP_MAGIC))
            if head != MCAP_MAGIC:
                if not head:
                    raise NotMcapError(self.path, "empty file, not an MCAP file")
                if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
                    yield from self._cut(allow_truncated, 0)
                    return
                raise NotMcapError(self.path, "not an MCAP file")
            data_crc = zlib.crc32(head)
            offset = len(head)
            in_data = True
            first = True
            while True:
                prefix = f.read(9)
                if len(prefix) < 9:
                    yield from self._cut(allow_truncated, offset)
                    return
                opcode, length = struct.unpack("<BQ", prefix)
                name = _record_name(opcode)
                if first and opcode != Opcode.HEADER:
                    raise CorruptDatasetError(self.path, "no header record after the MCAP magic (damaged or not MCAP)")
                first = False
                if length > self.max_record_bytes:
                    if allow_truncated:
                        self.truncated = True
                        return
                    raise LimitExceededError(
                        self.path,
                        f"{name} record at byte {offset} claims {_human_bytes(length)}, over the "
                        f"{_human_bytes(self.max_record_bytes)} limit (corrupt or hostile file)",
                    )
                left = self.size - offset - 9
                if length > left:
                    if allow_truncated:
                        self.truncated = True
                        return
                    if length > left + self.max_chunk_bytes:  # far beyond any cut
                        raise LimitExceededError(
                            self.path, f"{name} record at byte {offset} claims {_human_bytes(length)}, "
                            f"more than the file's {_human_bytes(self.size)} (corrupt or hostile file)",
                        )
                    yield from self._cut(False, offset)
                body = f.read(length)
                if len(body) < length:  # the file shrank under us
                    yield from self._cut(allow_truncated, offset)
                    return
                if in_data:
                    if opcode == Opcode.DATA_END:
                        in_data = False
                    else:
                        data_crc = zlib.crc32(body, zlib.crc32(prefix, data_crc))
                if opcode == Opcode.MESSAGE_INDEX or (blocks and opcode == Opcode.CHUNK_INDEX):
                    # Message indexes only help seeking; a sequential reader
                    # has the messages themselves. Their bytes are in the
                    # data-section CRC above; parsing them would cost more
                    # than reading the messages. The bulk path skips chunk
                    # indexes likewise (their bytes are in the summary CRC).
                    offset += 9 + length
                    continue
                try:
                    record = _parse(opcode, body)
                except _RecordOverrun:
                    raise CorruptDatasetError(self.path, f"{name} record at byte {offset} is damaged (a field runs past its end)") from None
                except UnicodeDecodeError:
                    raise CorruptDatasetError(self.path, f"{name} record at byte {offset} is damaged (a string is not UTF-8)") from None
                record_offset = offset
                offset += 9 + length
                if record is None:
                    continue  # unknown record type: skipped, as the MCAP spec requires
                if isinstance(record, DataEnd):
                    if record.data_section_crc not in (0, data_crc):
                        raise CorruptDatasetError(self.path, "data section CRC mismatch (the file is damaged)")
                elif isinstance(record, Attachment):
                    crc = struct.unpack_from("<I", body, length - 4)[0]
                    if crc and crc != zlib.crc32(memoryview(body)[: length - 4]):
                        raise CorruptDatasetError(self.path, f"attachment {record.name!r} at byte {record_offset}: CRC mismatch")
                elif isinstance(record, Footer):
                    self._check_summary_crc(f, record, record_offset)
                    self.footer = record
                    f.seek(record_offset + 9 + length)
                    tail = f.read(len(MCAP_MAGIC))
                    if tail != MCAP_MAGIC:
                        if len(tail) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(tail):
                            yield from self._cut(allow_truncated, offset)
                            return
                        raise CorruptDatasetError(self.path, "bad MCAP magic at the end of the file")
                    yield record
                    return
                elif isinstance(record, Chunk):
                    yield from (self._chunk_block if blocks else self._chunk_records)(record, record_offset)
                    continue
                self._note(record)
                yield record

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

    def _note(self, record) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Header):
            self.library = record.library
            self.profile = record.profile

    def _chunk_data(self, chunk: Chunk, where: str) -> bytes:
        """A chunk's records, decompressed within its declared size (and the size bound), CRC checked."""
        size = chunk.uncompressed_size
        if size > self.max_chunk_bytes:
            raise LimitExceededError(
                self.path, f"{where} claims {_human_bytes(size)} uncompressed, over the "
                f"{_human_bytes(self.max_chunk_bytes)} limit (corrupt or hostile file)",
            )
        data = _decompress(chunk, size, self.path, where)
        if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
            raise CorruptDatasetError(self.path, f"{where}: CRC mismatch (the chunk is damaged)")
        return data

    def _chunk_block(self, chunk: Chunk, offset: int) -> Iterator[Any]:
        """A chunk's schema and channel records, then its messages as one MessageBlock (compiled walk)."""
        from schemas.wire import chunk_records

        where = f"chunk at byte {offset}"
        data = self._chunk_data(chunk, where)
        u8 = np.frombuffer(data, np.uint8)
        opcode, start, length, channel, sequence, log_time, publish_time, error = chunk_records(u8)
        if error >= 0:  # the record-by-record walk names the damage exactly
            for _ in self._chunk_records(chunk, offset):
                pass
            raise CorruptDatasetError(self.path, f"{where}: damaged")  # pragma: no cover - the walk above raises
        is_message = opcode == _OP_MESSAGE
        for k in np.flatnonzero((opcode == _OP_SCHEMA) | (opcode == _OP_CHANNEL)).tolist():
            try:
                record = _parse(int(opcode[k]), memoryview(data)[start[k]:start[k] + length[k]])
            except (_RecordOverrun, UnicodeDecodeError):
                raise CorruptDatasetError(self.path, f"{where}: damaged {_record_name(int(opcode[k]))} record") from None
            self._note(record)
            yield record
        if is_message.any():
            yield MessageBlock(u8, channel[is_message], sequence[is_message], log_time[is_message].view(np.int64),
                               publish_time[is_message].view(np.int64), start[is_message], length[is_message])

    def _chunk_records(self, chunk: Chunk, offset: int) -> Iterator[Any]:
        where = f"chunk at byte {offset}"
        data = self._chunk_data(chunk, where)
        view = memoryview(data)
        n = len(data)
        pos = 0
        while pos < n:
            if n - pos < 9:
                raise CorruptDatasetError(self.path, f"{where}: damaged (a record header runs past the chunk's end)")
            opcode, length = struct.unpack_from("<BQ", data, pos)
            pos += 9
            if length > n - pos:
                raise CorruptDatasetError(self.path, f"{where}: damaged ({_record_name(opcode)} record runs past the chunk's end)")
            if opcode == Opcode.MESSAGE:  # the hot path: parsed in place
                if length < _MESSAGE_FIXED:
                    raise CorruptDatasetError(self.path, f"{where}: damaged message record (shorter than its fixed fields)")
                channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, pos)
                yield Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                              data=data[pos + _MESSAGE_FIXED:pos + length])
            elif opcode in _CHUNK_RECORDS:
                try:
                    record = _parse(opcode, view[pos:pos + length])
                except (_RecordOverrun, UnicodeDecodeError):
                    raise CorruptDatasetError(self.path, f"{where}: damaged {_record_name(opcode)} record") from None
                self._note(record)
                yield record
            pos += length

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
            annotations=sorted(annotations), profile=self.profile,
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
    "DatasetWriter", "LimitExceededError", "MessageBlock", "decode_metadata_values", "NotMcapError", "TruncatedDatasetError", "location_fix_from",
]
