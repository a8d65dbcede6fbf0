"""Save what survives of a cut-short or damaged recording as a valid, indexed MCAP (``seatrial recover``).

A recorder killed by SIGKILL or a power cut leaves an MCAP without its
summary and footer, ending inside a chunk; a bad sector or a copy gone wrong
leaves damaged records in the middle. The mcap library has no recover of its
own (its indexed reader needs the footer; its stream reader stops at the
first break), so this reads the file with
:meth:`schemas.dataset.DatasetReader.salvage`, which checks every record as
the strict reader does but skips a damaged one (a chunk or attachment whose
CRC fails, a record that does not parse, a length that points nowhere) and
goes on at the next record that checks. Every good record is written again,
re-chunked and indexed: schemas, channels (with their metadata), messages,
metadata and attachments.

The output never looks cleaner than its input:

- the messages lost are counted exactly when the input's summary (its
  Statistics record, CRC-checked) survives; else they are said to be unknown;
- messages on a channel whose record was lost everywhere (chunks and summary)
  cannot be decoded; they are counted and left out;
- metadata records and attachments have no CRC of their own (attachments may
  have one): when the input's data-section CRC did not check, or was never
  reached (a cut), the output's ``seatrial.recover`` metadata record names
  them as unverified, and every reader of the output says so.

The output is written to a temporary file beside the destination and
renamed into place only when complete.
"""

from __future__ import annotations

import os
import pathlib
import warnings
from dataclasses import dataclass, field

from mcap.records import Attachment, Channel, Message, Metadata, Schema, Statistics
from mcap.writer import CompressionType, Writer

from recorder.errors import RecoverError
from recorder.output import check_output_path
from schemas.dataset import RECOVER_METADATA, DatasetReader, DatasetWarning, Skipped

CHUNK_NS = 1_000_000_000


@dataclass
class RecoverResult:
    source: str
    output: str
    messages: int
    channels: int
    truncated: bool
    damaged: str           # the first damaged record's description, "" if none
    first_ns: int | None
    last_ns: int | None
    counts: dict[str, int]
    #: spans of the input left out: (start byte, end byte, why)
    skipped: list[tuple[int, int, str]] = field(default_factory=list)
    #: messages the input held that are not in the output (None: not known, the input's summary is lost)
    lost: int | None = 0
    #: messages left out because no record of their channel survived, by channel id
    orphans: dict[int, int] = field(default_factory=dict)
    #: records copied that the input could not vouch for ("metadata 'seatrial.dataset'", ...)
    unverified: list[str] = field(default_factory=list)
    #: what the reader said about the input (repeated chunks read once, time going back, ...)
    notes: list[str] = field(default_factory=list)

    @property
    def input_state(self) -> str:
        """``damaged`` (something in it was skipped or lost), ``cut short`` or ``complete``."""
        return _input_state(self.damaged, self.orphans, self.lost, self.truncated)


def _input_state(damaged: str, orphans: dict, lost: int | None, truncated: bool) -> str:
    if damaged or orphans or (lost and not truncated):
        return "damaged"
    return "cut short" if truncated else "complete"


def recover(source: str | os.PathLike, output: str | os.PathLike, *, overwrite: bool = False) -> RecoverResult:
    """Copy every good record of ``source`` into a new indexed MCAP at ``output``.

    An existing ``output`` is refused unless ``overwrite`` (as ``seatrial record`` does).
    """
    src, dst = pathlib.Path(source), pathlib.Path(output)
    check_output_path(output, overwrite=overwrite, source=src)
    reader = DatasetReader(src)
    with warnings.catch_warnings():  # the reader's notes are reported in the result instead
        warnings.simplefilter("ignore", DatasetWarning)
        schemas, channels, stats = _definitions(reader)
        return _copy(reader, src, dst, schemas, channels, stats)


def _definitions(reader: DatasetReader) -> tuple[dict[int, Schema], dict[int, Channel], Statistics | None]:
    """First pass: every schema and channel that survives anywhere (chunks or summary), and trusted Statistics."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    stats = None
    for record in reader.salvage():
        if isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Statistics):
            stats = record
    if reader.verified.get("summary") is not True:
        stats = None
    return schemas, channels, stats


def _copy(reader, src, dst, schemas, channels, stats) -> RecoverResult:
    tmp = dst.with_name(f".{dst.name}.partial")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    counts: dict[str, int] = {}
    orphans: dict[int, int] = {}
    skipped: list[Skipped] = []
    metadata: list[Metadata] = []
    attachments: list[str] = []
    prior: list[dict[str, str]] = []
    messages = 0
    first = last = None
    started = False
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
            chunk_start = None

            def channel_id(cid: int) -> int | None:
                if cid in channel_ids:
                    return channel_ids[cid]
                ch = channels.get(cid)
                if ch is None:
                    return None
                sch = schemas.get(ch.schema_id)
                if sch is not None and ch.schema_id not in schema_ids:
                    schema_ids[ch.schema_id] = writer.register_schema(sch.name, sch.encoding, sch.data)
                channel_ids[cid] = writer.register_channel(
                    ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0), dict(ch.metadata))
                counts.setdefault(ch.topic, 0)
                return channel_ids[cid]

            for record in reader.salvage():
                if isinstance(record, Skipped):
                    skipped.append(record)
                    continue
                if not started:
                    writer.start(profile=reader.profile, library=reader.library or "seatrial recover")
                    started = True
                if isinstance(record, Channel):
                    channel_id(record.id)
                elif isinstance(record, Message):
                    cid = channel_id(record.channel_id)
                    if cid is None:  # no record of its channel survived: nothing can decode it
                        orphans[record.channel_id] = orphans.get(record.channel_id, 0) + 1
                        continue
                    t = record.log_time
                    if chunk_start is None:
                        chunk_start = t
                    elif abs(t - chunk_start) >= CHUNK_NS:
                        writer.flush()
                        chunk_start = t
                    writer.add_message(cid, t, record.data, record.publish_time, record.sequence)
                    messages += 1
                    counts[channels[record.channel_id].topic] += 1
                    first = t if first is None or t < first else first
                    last = t if last is None or t > last else last
                elif isinstance(record, Metadata):
                    if record.name == RECOVER_METADATA:
                        prior.append(dict(record.metadata))  # an earlier recovery's note: its findings carried over
                        continue
                    metadata.append(record)
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    attachments.append(record.name)
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
            if not started:
                raise RecoverError(f"{src}: nothing to recover (the file ends inside its header)")
            unverified = _unverified(reader, metadata, prior)
            lost = None if stats is None else max(0, stats.message_count - messages)
            damaged = next((s.reason for s in skipped if not s.cut), "")
            note = {
                "source": os.path.basename(str(src)),
                "input": _input_state(damaged, orphans, lost, reader.truncated),
                "messages_recovered": str(messages),
                "messages_lost": "unknown" if lost is None else str(lost),
                "skipped": "; ".join(f"bytes {s.start}-{s.end}: {s.reason}" for s in skipped[:20])
                           + (f"; and {len(skipped) - 20} more" if len(skipped) > 20 else ""),
                "unverified": ", ".join(unverified),
            }
            if orphans:
                note["orphan_messages"] = ", ".join(f"channel {k}: {v}" for k, v in sorted(orphans.items()))
            if unverified or skipped or orphans or lost:
                writer.add_metadata(RECOVER_METADATA, note)
            writer.finish()
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return RecoverResult(
        source=str(src), output=str(dst), messages=messages, channels=len(channel_ids), truncated=reader.truncated,
        damaged=damaged, first_ns=first, last_ns=last, counts=counts,
        skipped=[(s.start, s.end, s.reason) for s in skipped], lost=lost, orphans=orphans,
        unverified=unverified, notes=list(reader.warnings),
    )


def _unverified(reader: DatasetReader, metadata: list[Metadata], prior: list[dict[str, str]]) -> list[str]:
    """The copied records the input's CRCs could not vouch for.

    Metadata records (and top-level schemas and channels) are covered only by
    the data-section CRC: unless that checked, they may carry damage. An
    attachment is vouched for by its own CRC, unless it carries none.
    """
    out = []
    if reader.verified.get("data_section") is not True:
        out += [f"metadata {m.name!r}" for m in metadata]
    if reader._no_crc.get("attachments"):
        out.append(f"{reader._no_crc['attachments']} attachments without a CRC")
    for note in prior:  # what an earlier recovery could not verify stays unverified
        out += [item for item in (note.get("unverified") or "").split(", ") if item and item not in out]
    return out


__all__ = ["RecoverResult", "recover"]
