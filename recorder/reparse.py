"""Parse a recording again from its raw channels (``seatrial reparse``).

Every byte a device sent is in ``/raw/<device>`` with its host monotonic
receive time, so a parser fixed after the trial can be run over the data
again. This feeds those records, in file order, through the same
:class:`recorder.processor.Processor` the live recorder used (same framing,
same parsers, the clock model re-fitted from the same GNSS time at the same
monotonic times), and writes a new file with:

- everything that is not a parsed product copied as it was: ``/raw/...``,
  ``/recorder/diagnostics``, ``/recorder/clock``, annotations, truth, nav
  results; metadata records and attachments (the trial config) too;
- the parsed topics (``/gnss/fix``, ``/imu``, ...) produced afresh.

A file after the first of a rotated recording starts from the clock model
it begins with (the live fit's older observations are in the previous file),
so its first clock-window of untimed sentences may differ by the fit's noise,
and a sentence or frame whose bytes began in the previous file's last read
is missing from a re-parse of this file alone (the live recording has it).

The device list (protocol, latency, rate, topic prefix) comes from
``--config`` if given, else from the ``config.toml`` attachment, else from
the ``/raw/<device>`` channels' metadata.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass

from mcap.records import Attachment, Message, Metadata

from recorder import protocols
from recorder.clock import Clock
from recorder.config import DeviceConfig, TrialConfig, parse_config
from recorder.errors import ConfigError, ReparseError
from recorder.output import check_output_path
from recorder.processor import Processor, write_message
from schemas.dataset import DatasetReader, DatasetWriter
from schemas.messages import ClockModel, RawBytes

#: topics a decoder can produce (under a device's topic prefix); a protocol adds its own
PARSED_TOPICS = protocols.STANDARD_TOPICS


@dataclass
class ReparseResult:
    output: str
    raw_records: int
    copied: int
    parsed: dict[str, int]
    devices: dict[str, dict]


def _config_from(reader: DatasetReader, override: TrialConfig | None):
    """The trial config, the recorder's host offset and the clock model the file starts with."""
    if override is not None:
        config = override
    else:
        config = None
    host_offset = None
    first_clock = None
    raw_channels = {}
    for record in reader.records(allow_truncated=True):
        if isinstance(record, Attachment) and record.name == "config.toml" and config is None:
            try:
                config = parse_config(record.data.decode("utf-8"), f"{reader.path}:config.toml")
            except (ConfigError, UnicodeDecodeError):
                config = None
        elif isinstance(record, Metadata) and record.name == "seatrial.recorder":
            try:
                host_offset = int(record.metadata.get("host_offset_ns", ""))
            except ValueError:
                host_offset = None
        elif isinstance(record, Message):
            ch = reader.channels.get(record.channel_id)
            if ch is not None and ch.topic == "/recorder/clock":
                first_clock = ClockModel()
                try:
                    first_clock.ParseFromString(record.data)
                except Exception:
                    first_clock = None
            break
    for ch in reader.channels.values():
        if ch.topic.startswith("/raw/"):
            raw_channels[ch.topic[5:]] = dict(ch.metadata)
    if config is None:
        if not raw_channels:
            raise ReparseError(f"{reader.path}: no /raw/<device> channels and no config: nothing to re-parse")
        devices = []
        for name, meta in raw_channels.items():
            protocol = meta.get("protocol", "raw")
            devices.append(DeviceConfig(
                name=name, transport="file", protocol=protocol if protocol in protocols.names() else "raw",
                options={"path": reader.path}, latency_s=float(meta.get("latency_s", 0) or 0),
                rate_hz=float(meta.get("rate_hz", 0) or 0), topic_prefix=meta.get("topic_prefix", ""),
            ))
        config = TrialConfig(name="", devices=tuple(devices))
    return config, host_offset, first_clock


def reparse(source: str | os.PathLike, output: str | os.PathLike, *, config: TrialConfig | None = None,
            overwrite: bool = False) -> ReparseResult:
    """Re-parse ``source``'s raw channels into a new dataset at ``output``.

    An existing ``output`` is refused unless ``overwrite`` (as ``seatrial record`` does).
    """
    src, dst = pathlib.Path(source), pathlib.Path(output)
    check_output_path(output, overwrite=overwrite, source=src)
    reader = DatasetReader(src)
    cfg, host_offset, first_clock = _config_from(reader, config)
    names = {d.name for d in cfg.devices}
    produced = set()
    for d in cfg.devices:
        produced.update(d.topic_prefix + t for t in PARSED_TOPICS + protocols.get(d.protocol).topics)
    tmp = dst.with_name(f".{dst.name}.partial")
    parsed: dict[str, int] = {}
    raw_records = copied = 0
    try:
        with DatasetWriter(tmp) as writer:
            def sink(topic, message, log_time_ns):
                write_message(writer, topic, message, log_time_ns)
                parsed[topic] = parsed.get(topic, 0) + 1

            processor = None
            classes: dict[int, type] = {}
            registered: set[int] = set()
            for record in reader.records():
                if isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    continue
                if isinstance(record, Attachment):
                    writer.attach(record.name, record.data, record.media_type, record.log_time)
                    continue
                if not isinstance(record, Message):
                    continue
                ch = reader.channels.get(record.channel_id)
                if ch is None:
                    continue
                topic = ch.topic
                if topic in produced:
                    continue  # regenerated below
                cls = classes.get(ch.id)
                if cls is None:
                    cls = classes[ch.id] = reader.message_class(ch)
                if ch.id not in registered:
                    writer.channel(topic, cls, dict(ch.metadata))
                    registered.add(ch.id)
                writer.write_serialized(topic, cls, record.data, record.log_time, record.publish_time)
                copied += 1
                if not topic.startswith("/raw/") or topic[5:] not in names:
                    continue
                raw = RawBytes()
                raw.ParseFromString(record.data)
                if processor is None:
                    offset = host_offset if host_offset is not None else raw.time_ns - raw.monotonic_ns
                    c = cfg.clock
                    clock = Clock(offset, window=c.window, max_drift_ppm=c.max_drift_ppm, max_step_s=c.max_step_s)
                    if first_clock is not None:  # a rotated file: the model in force when it was opened
                        clock.seed(first_clock)
                    processor = Processor(cfg, clock, sink, write_raw=False, write_bookkeeping=False)
                processor.flush_stale(raw.monotonic_ns)  # as the live writer loop's ticks did
                processor.data(topic[5:], raw.monotonic_ns, raw.data, raw.source, raw.sequence)
                raw_records += 1
            if processor is None:
                raise ReparseError(f"{src}: no raw records of the configured devices ({', '.join(sorted(names))})")
            processor.close(0)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    devices = {n: {"messages": s.messages, **s.errors()} for n, s in processor.devices.items()}
    return ReparseResult(output=str(dst), raw_records=raw_records, copied=copied, parsed=parsed, devices=devices)


__all__ = ["PARSED_TOPICS", "ReparseResult", "reparse"]
