"""``seatrial import <protocol> LOG... -o trial.mcap``: a device's own log through its decoder.

A logger's file of what a device sent (an NMEA log, a PD0 or UBX capture) is
decoded by the same registered decoder (:mod:`recorder.protocols`) the
recorder uses, so an import and a recording of the same bytes agree. Every
protocol with an ``import_name`` can be imported; the files are read in the
order given, as one stream.

Times. A text log may carry a receive time on every line; the first lines
tell which form (:func:`detect_line_times`):

- an ISO 8601 prefix (``2020-10-28T00:00:00.123Z``, ``2020-10-28 00:00:00.123``,
  optionally in brackets; UTC unless it says otherwise),
- epoch seconds (``1603843200.123``),
- none.

With line times, each line is fed with its time as the receive time (and
as the monotonic time). Without, messages carry their own time where the
protocol has it (GGA/RMC/ZDA time of fix, a PD0 ensemble's clock, UBX
NAV-PVT), and data without one is stamped with the latest such time. A
time-of-day-only protocol (NMEA) needs a date to place that on: the first
full date-time in the file (RMC/ZDA, what the decoder hands the clock model),
else ``--date``, else the import stops with one line saying so.

The bytes are kept in ``/raw/<device>`` (one record per line or per
``CHUNK`` bytes), with the channel metadata ``seatrial reparse`` reads. In a
file without line times, raw records before the first decoded time wait for
it, so that the raw channel's log times start with the data's.

Options. A decoder class may name the options its protocol needs for files
(``import_options``, e.g. PD0's ``{"time": "rtc"}``: ensembles timed by their
own clock); the caller's ``options`` override them. What the decoder says of
the file after reading it (``import_notes()``, e.g. PD0's
``gps_minus_ensemble_time_s``) and its counts go into the ``seatrial.import``
metadata and the result.
"""

from __future__ import annotations

import datetime as _dt
import os
import pathlib
import re
from collections.abc import Iterator
from dataclasses import dataclass, field

from recorder import protocols
from recorder.errors import LogImportError
from recorder.output import check_output_path
from recorder.processor import write_message
from schemas.dataset import DatasetWriter
from schemas.messages import RawBytes

#: bytes per raw record (and per decoder feed) when a file has no line times
CHUNK = 4096
#: lines looked at to tell the time form (all of them must agree)
DETECT_LINES = 20
DAY_NS = 86_400 * 10**9

_ISO = re.compile(rb"^\[?(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2}):(\d{2})(?:[.,](\d{1,9}))?"
                  rb"(Z|[+-]\d{2}:?\d{2})?\]?[ \t,;]*")
_EPOCH = re.compile(rb"^\[?(\d{9,10})(?:\.(\d{1,9}))?\]?[ \t,;]+")


@dataclass
class ImportResult:
    output: str
    time_form: str                     # "iso", "epoch" or "none"
    raw_records: int
    messages: dict[str, int]
    counts: dict[str, int]             # the decoder's counts()
    notes: dict = field(default_factory=dict)  # the decoder's import_notes()
    undecoded_tail_bytes: int = 0      # bytes left in the decoder at the end (a cut-off last frame)


def _frac_ns(digits: bytes | None) -> int:
    return int((digits or b"").ljust(9, b"0")[:9] or 0)


def _iso_ns(m: re.Match) -> int:
    y, mo, d, h, mi, s = (int(m.group(i)) for i in range(1, 7))
    zone = m.group(8)
    offset = 0
    if zone and zone != b"Z":
        z = zone.replace(b":", b"")
        offset = (int(z[1:3]) * 60 + int(z[3:5])) * 60 * (1 if z[:1] == b"+" else -1)
    t = _dt.datetime(y, mo, d, h, mi, s, tzinfo=_dt.timezone.utc)
    return (int(t.timestamp()) - offset) * 10**9 + _frac_ns(m.group(7))


def _epoch_ns(m: re.Match) -> int:
    return int(m.group(1)) * 10**9 + _frac_ns(m.group(2))


_FORMS = {"iso": (_ISO, _iso_ns), "epoch": (_EPOCH, _epoch_ns)}


def detect_line_times(head: bytes) -> str:
    """``"iso"``, ``"epoch"`` or ``"none"``: the receive-time prefix every one of the first lines has."""
    lines = [ln for ln in head.splitlines()[:DETECT_LINES + 1] if ln.strip()]
    if len(lines) > DETECT_LINES:
        lines = lines[:DETECT_LINES]  # the last one may be cut off
    if not lines:
        return "none"
    for name, (pattern, _) in _FORMS.items():
        if all(pattern.match(ln) for ln in lines):
            return name
    return "none"


def _timed_lines(data: bytes, form: str, path: str) -> Iterator[tuple[int, bytes]]:
    pattern, to_ns = _FORMS[form]
    for number, line in enumerate(data.splitlines(keepends=True), 1):
        if not line.strip():
            continue
        m = pattern.match(line)
        if m is None:
            raise LogImportError(f"{path}: line {number}: no {form} time at its start like the lines before")
        try:
            t = to_ns(m)
        except (ValueError, OverflowError):
            raise LogImportError(f"{path}: line {number}: {m.group(0).strip().decode(errors='replace')!r} "
                                 f"is not a time") from None
        rest = line[m.end():]
        yield t, (rest if rest.endswith(b"\n") else rest + b"\r\n")


def _pieces(data: bytes) -> Iterator[bytes]:
    """A file without line times: its lines (a text log), else CHUNK-byte pieces."""
    start, n = 0, len(data)
    while start < n:
        end = data.find(b"\n", start, start + CHUNK)
        end = start + CHUNK if end < 0 else end + 1
        yield data[start:end]
        start = end


def _first_gnss_time(protocol: protocols.Protocol, device: str, datas: list[bytes]) -> int | None:
    """The first full UTC date-time the decoder hands the clock model, over all files."""
    seen: list[int] = []
    dec = protocol.decoder(protocols.Context(device=device, observe_time=lambda _m, utc, _s: seen.append(utc)))
    for data in datas:
        for piece in _pieces(data):
            dec.feed(piece, 0, 0)
            if seen:
                return seen[0]
    return None


def _read(paths: list[str]) -> list[bytes]:
    datas = []
    for p in paths:
        try:
            datas.append(pathlib.Path(p).read_bytes())
        except OSError as exc:
            raise LogImportError(f"{p}: {exc.strerror or exc}") from None
    return datas


def _line_form(paths: list[str], datas: list[bytes]) -> str:
    forms = [detect_line_times(d[:64 * 1024]) for d in datas]
    for path, form in zip(paths, forms):
        if form != forms[0]:
            raise LogImportError(f"{path}: line times are {form}, those of {paths[0]} are {forms[0]}: "
                                 f"import them separately")
    return forms[0]


def _start_ns(protocol, device: str, paths: list[str], datas: list[bytes], form: str, date: str | None) -> int:
    """Where untimed data starts: noon of ``--date``, the log's first full GNSS date-time, or 0
    (a protocol that carries its own full time); one error line for a time-of-day log without."""
    if date is not None:
        try:
            d = _dt.date.fromisoformat(date)
        except ValueError:
            raise LogImportError(f"--date {date!r}: expected YYYY-MM-DD") from None
        return (d - _dt.date(1970, 1, 1)).days * DAY_NS + DAY_NS // 2  # noon: any time of day is that date
    if form != "none" or not protocol.time_source:
        return 0
    first = _first_gnss_time(protocol, device, datas)
    if first is None:
        raise LogImportError(f"{paths[0]}: no date in the log (no RMC or ZDA) and no time on its lines: "
                             f"give the date of the trial with --date YYYY-MM-DD")
    return first


class _Writer:
    """Raw records and decoded messages into one DatasetWriter, log times non-decreasing."""

    def __init__(self, writer: DatasetWriter, raw_topic: str, device: str, start_ns: int):
        self.w, self.raw_topic, self.device = writer, raw_topic, device
        self.latest = start_ns  # the latest message time: the receive time of untimed data
        self.log = -(1 << 62)
        self.raw_records = 0
        self.messages: dict[str, int] = {}
        self.held: list[bytes] | None = [] if start_ns == 0 else None  # untimed pieces before any time

    def raw(self, t_rx: int | None, piece: bytes) -> None:
        """One raw record; ``None``: no time of its own (stamped with the latest decoded time)."""
        if t_rx is None:
            if self.held is not None:
                self.held.append(piece)
                return
            t_rx = self.latest
        self._raw(t_rx, piece)

    def _raw(self, t_rx: int, piece: bytes) -> None:
        self.log = max(self.log, t_rx)
        self.w.write(self.raw_topic, RawBytes(time_ns=t_rx, device=self.device, data=piece, monotonic_ns=t_rx,
                                              sequence=self.raw_records), self.log)
        self.raw_records += 1

    def decoded(self, items) -> None:
        items = list(items)
        if self.held is not None:
            times = [t for _, m in items if (t := getattr(m, "time_ns", 0))]
            if times:
                self.latest = max(self.latest, min(times))
                self.release()
        for topic, message in items:
            write_message(self.w, topic, message, max(self.log, self.latest))
            self.messages[topic] = self.messages.get(topic, 0) + 1
            self.latest = max(self.latest, getattr(message, "time_ns", 0))

    def release(self) -> None:
        """Write the held pieces at the first decoded time (or 0 if nothing had a time)."""
        held, self.held = self.held, None
        for piece in held or ():
            self._raw(self.latest, piece)


def import_logs(protocol_name: str, files, output, *, device: str = "", date: str | None = None,
                latency_s: float = 0.0, overwrite: bool = False, options: dict | None = None) -> ImportResult:
    """Decode device logs with a registered protocol into a new dataset at ``output``.

    ``options`` are protocol options (``Context.options``), over the decoder's ``import_options``.
    """
    protocol = protocols.importable().get(protocol_name)
    if protocol is None:
        known = ", ".join(sorted(protocols.importable()))
        raise LogImportError(f"{protocol_name}: no importer for this protocol (known: {known})")
    paths = [os.fspath(f) for f in files]
    if not paths:
        raise LogImportError(f"{protocol_name}: no log files given")
    dst = pathlib.Path(output)
    check_output_path(output, overwrite=overwrite, source=paths[0])
    datas = _read(paths)
    device = device or protocol.name
    form = _line_form(paths, datas)
    start = _start_ns(protocol, device, paths, datas, form, date)
    opts = {"max_line": 1024, **(getattr(protocol.decoder, "import_options", None) or {}), **(options or {})}
    decoder = protocol.decoder(protocols.Context(device=device, latency_ns=int(round(latency_s * 1e9)), options=opts))
    tmp = dst.with_name(f".{dst.name}.partial")
    try:
        with DatasetWriter(tmp) as writer:
            writer.channel(f"/raw/{device}", RawBytes, {
                "device": device, "protocol": protocol.name, "transport": "file", "latency_s": repr(latency_s),
                "rate_hz": "0.0", "topic_prefix": ""})
            w = _Writer(writer, f"/raw/{device}", device, start)
            for path, data in zip(paths, datas):
                reads = _timed_lines(data, form, path) if form != "none" else ((None, p) for p in _pieces(data))
                for t, piece in reads:
                    w.raw(t, piece)
                    t_rx = w.latest if t is None else t
                    w.decoded(decoder.feed(piece, t_rx, t_rx))
            w.decoded(decoder.flush())
            w.release()
            if w.raw_records == 0:
                raise LogImportError(f"{paths[0]}: empty: nothing to import")
            counts = {k: int(v) for k, v in decoder.counts().items()}
            notes = dict(decoder.import_notes()) if hasattr(decoder, "import_notes") else {}
            writer.add_metadata("seatrial.import", {
                "protocol": protocol.name, "files": ", ".join(paths), "line_times": form, "date": date or "",
                **counts, **notes})
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return ImportResult(output=str(dst), time_form=form, raw_records=w.raw_records, messages=w.messages,
                        counts=counts, notes=notes, undecoded_tail_bytes=int(getattr(decoder, "pending_bytes", 0)))


__all__ = ["CHUNK", "ImportResult", "detect_line_times", "import_logs"]
