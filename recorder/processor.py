"""The recorder's single writer-side step: bytes in, timestamped messages out.

:class:`Processor` is what the writer thread does with each read a device
thread queued, and what ``seatrial reparse`` does with each ``/raw/<device>``
record of a file, so that a re-parse reproduces the live recording:

1. map the read's monotonic time to UTC through the clock model (never the
   wall clock), kept non-decreasing per device;
2. keep the bytes as ``RawBytes`` on ``/raw/<device>`` (live only);
3. decode them with the device's protocol decoder (``recorder.protocols``),
   feeding GNSS time to the clock;
4. hand every message to the sink ``sink(topic, message, log_time_ns)``, at
   its receive time.

Until the clock device's first GNSS time, the other devices' reads are held
and parsed when it comes, with it, so
that their messages do not carry the host's time; the hold is bounded
(``HOLD_SYNC_NS``, ``HOLD_SYNC_READS``), then the host's time is used. It
depends only on the reads and their monotonic times, so a re-parse holds and
releases the same reads.

Raw records are written at once, their ``RawBytes.time_ns`` the receive
time through the clock model in force (the host's, until the first GNSS
time). Their log time never goes backwards per channel: when the first GNSS
time (or a refit) is earlier than the host's guess, the log time stays at the
last one until the model catches up, so a reader in log-time order (the mcap
library's default) rebuilds the bytes in the order they came. A host clock
more than ``RAW_PIN_MAX_NS`` ahead (a laptop at sea without NTP, the host's
time used for a GNSS receiver's cold start) would pin minutes or years of raw
records to one time: instead the channel's log time keeps running from where
it was, that step ahead of the receive time from then on (said once in
diagnostics with the offset; ``RawBytes.time_ns`` is always the receive time).

It also keeps the per-device counters, gaps and rates, and on :meth:`tick`
publishes ``/recorder/diagnostics`` and ``/recorder/clock`` at the configured
interval. Nothing here raises on bad device data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from recorder import protocols
from recorder.clock import Clock
from recorder.config import DeviceConfig, TrialConfig
from schemas.messages import DeviceStatus, Diagnostics, RawBytes

TOPIC_DIAGNOSTICS = "/recorder/diagnostics"
#: a sentence waiting for its partner (GGA for GST, HDT for ROT) goes out alone after this
#: long without more bytes from its device (host monotonic ns)
HOLD_NS = 200_000_000
TOPIC_CLOCK = "/recorder/clock"
#: until the clock device's first GNSS time, the other devices' reads are parsed later, with
#: that time (not the host's), for at most this long (host monotonic ns) or this many reads
HOLD_SYNC_NS = 5_000_000_000
HOLD_SYNC_READS = 50_000
#: a /raw record's log time never goes back: a step back of up to this much is absorbed by
#: holding it at the last one until the clock catches up (host time, then an earlier GNSS time);
#: a larger one becomes a constant offset of the channel's log times over its receive times
RAW_PIN_MAX_NS = 60_000_000_000


@dataclass
class DeviceState:
    config: DeviceConfig
    decoder: object               # recorder.protocols decoder, None for "raw"
    raw_topic: str
    connected: bool = False
    ever_connected: bool = False
    bytes: int = 0
    reads: int = 0
    messages: int = 0
    reconnects: int = 0
    parser_failures: int = 0
    last_t_rx: int = 0
    raw_log_ns: int = -(1 << 62)  # log time of the last /raw record (kept non-decreasing)
    raw_log_offset_ns: int = 0    # /raw log time minus receive time after a large clock step back
    clock_epoch: int = 0
    last_data_mono: int | None = None
    gap_start_ns: int = 0         # open gap (disconnected or silent), 0 if none
    gap_end_ns: int = 0           # end of the last closed gap
    last_gap: tuple[int, int] = (0, 0)
    silent: bool = False
    last_error: str = ""
    alert: str = ""               # what the person was last told: "" (nothing), "down", "silent", "up"
    finished: bool = False
    _rate_count: int = 0
    rate_hz: float = 0.0
    gaps: list[tuple[int, int, str]] = field(default_factory=list)

    def errors(self) -> dict[str, int]:
        """Error counters for diagnostics and the status line."""
        c = self.decoder.counts() if self.decoder is not None else {}
        return {
            "checksum_errors": c.get("checksum_errors", 0),
            "parse_errors": c.get("parse_errors", 0) + self.parser_failures,
            "unknown_sentences": c.get("unknown", 0),
            "garbage_bytes": c.get("garbage_bytes", 0),
            "dropped": c.get("dropped", 0),
        }

    def error_total(self) -> int:
        e = self.errors()
        return e["checksum_errors"] + e["parse_errors"] + (1 if e["garbage_bytes"] else 0)


def write_message(writer, topic: str, message, log_time_ns: int) -> None:
    """Write one decoded message to a ``schemas.dataset.DatasetWriter``.

    A ``/gnss/fix`` marked ``invalid`` (no fix, no or out-of-range position) is kept on
    ``/gnss/fix`` but not mirrored to ``/gnss/location``, so that a map (Foxglove) never
    draws it as a position; everything else goes through ``writer.write``.
    """
    if topic == "/gnss/fix" and message.invalid:
        writer.write_serialized(topic, type(message), message.SerializeToString(), log_time_ns,
                                message.time_ns or log_time_ns)
    else:
        writer.write(topic, message, log_time_ns)


class Processor:
    """Turn device reads into the recording's messages.

    Parameters
    ----------
    config : TrialConfig
    clock : Clock
    sink : callable(topic, message, log_time_ns)
    write_raw : bool, write ``/raw/<device>`` (False when re-parsing)
    write_bookkeeping : bool, publish diagnostics and clock on tick
    on_message : optional callable(topic, message, log_time_ns) for live viewers
    output_info : optional callable() -> (file name, free bytes) for diagnostics
    on_alert : optional callable(text) told once per change of a device's state that a person
        must know about: cannot be opened, lost, silent, and back again (``gnss: connected``)
    """

    def __init__(self, config: TrialConfig, clock: Clock, sink, *, write_raw: bool = True,
                 write_bookkeeping: bool = True, on_message=None, output_info=None, on_alert=None):
        self.config = config
        self.clock = clock
        self.sink = sink
        self.write_raw = write_raw
        self.write_bookkeeping = write_bookkeeping
        self.on_message = on_message
        self.output_info = output_info
        self.on_alert = on_alert
        self.clock_device = config.clock.source or self._first_time_source()
        self.devices: dict[str, DeviceState] = {}
        for d in config.devices:
            self.devices[d.name] = self._state(d)
        self.events: list[str] = []
        self._last_tick_mono: int | None = None
        self._interval_ns = int(config.output.diagnostics_interval_s * 1e9)
        self.clock_events = 0
        # reads of devices other than the clock device, held until the clock's first GNSS time:
        # (name, mono_ns, data, source); None once released (or when there is no GNSS clock)
        clock_dev = self.devices.get(self.clock_device)
        holding = (clock_dev is not None and protocols.get(clock_dev.config.protocol).time_source
                   and not clock.synced)
        self._held: list | None = [] if holding else None
        self._held_since: int | None = None

    def _first_time_source(self) -> str:
        for d in self.config.devices:
            if protocols.get(d.protocol).time_source:
                return d.name
        return ""

    def _state(self, d: DeviceConfig) -> DeviceState:
        context = protocols.Context(
            device=d.name, latency_ns=d.latency_ns, rate_hz=d.rate_hz, topic_prefix=d.topic_prefix,
            observe_time=self._observe if d.name == self.clock_device else None,
            options={"max_line": d.max_line, **d.protocol_options})
        return DeviceState(config=d, decoder=protocols.decoder(d.protocol, context), raw_topic=f"/raw/{d.name}")

    def _observe(self, mono_ns: int, utc_ns: int, source: str) -> None:
        event = self.clock.observe(mono_ns, utc_ns, source)
        if event:
            self.clock_events += 1
            self.note(event, mono_ns)

    # ---- output

    def _emit(self, topic: str, message, log_time_ns: int) -> None:
        self.sink(topic, message, log_time_ns)
        if self.on_message is not None:
            try:
                self.on_message(topic, message, log_time_ns)
            except Exception as exc:  # a viewer must never stop the recording
                self.on_message = None
                self.note(f"live viewer stopped: {exc}", None)

    def _alert(self, st: DeviceState, state: str, text: str) -> None:
        """Tell the person (on_alert) when a device's state changes; never once per retry."""
        if st.alert == state:
            return
        st.alert = state
        if self.on_alert is not None:
            self.on_alert(f"{st.config.name}: {text}")

    def note(self, text: str, mono_ns: int | None) -> None:
        """An event for the diagnostics channel (rotation, disk, clock steps, gaps)."""
        self.events.append(text)

    # ---- data

    def data(self, name: str, mono_ns: int, data: bytes, source: str = "", sequence: int | None = None) -> None:
        """One read of a device: raw record, then parsed messages."""
        st = self.devices[name]
        clock = self.clock
        t_rx = clock.to_utc(mono_ns)
        if t_rx < st.last_t_rx and st.clock_epoch == clock.epoch:
            t_rx = st.last_t_rx  # a refit of the clock model never reorders a device's data
        st.last_t_rx = t_rx
        st.clock_epoch = clock.epoch
        st.bytes += len(data)
        seq = st.reads if sequence is None else sequence
        st.reads = seq + 1
        st.last_data_mono = mono_ns
        if st.silent:
            st.silent = False
            if st.alert == "silent":
                self._alert(st, "up", f"receiving again after {(t_rx - st.gap_start_ns) / 1e9:.1f} s of silence")
            self._close_gap(st, t_rx, "silent")
        if self.write_raw:
            self._write_raw(st, mono_ns, t_rx, data, source, seq)
        if st.decoder is not None:
            self._decode(st, name, mono_ns, t_rx, data, source)

    def _write_raw(self, st: DeviceState, mono_ns: int, t_rx: int, data: bytes, source: str, seq: int) -> None:
        log = t_rx + st.raw_log_offset_ns
        if log < st.raw_log_ns:
            back = st.raw_log_ns - log
            if back > RAW_PIN_MAX_NS:
                st.raw_log_offset_ns += back
                self.note(f"{st.config.name}: the clock stepped back {back / 1e9:.1f} s (the host clock was that far "
                          f"from GNSS time before the first fix): /raw/{st.config.name} log times run "
                          f"{st.raw_log_offset_ns / 1e9:.1f} s ahead of receive times from here on, so they never go "
                          f"back (RawBytes.time_ns is the receive time)", mono_ns)
            log = st.raw_log_ns
        st.raw_log_ns = log
        self._emit(st.raw_topic, RawBytes(time_ns=t_rx, device=st.config.name, data=data, monotonic_ns=mono_ns,
                                          sequence=seq, source=source), log)

    def _decode(self, st: DeviceState, name: str, mono_ns: int, t_rx: int, data: bytes, source: str) -> None:
        held = self._held
        if held is not None:
            if name != self.clock_device:
                if self._held_since is None:
                    self._held_since = mono_ns
                held.append((name, mono_ns, data, source))
                if mono_ns - self._held_since > HOLD_SYNC_NS or len(held) > HOLD_SYNC_READS:
                    self._release(mono_ns, timed_out=True)
                return
            self._parse_emit(st, name, mono_ns, t_rx, data, source)
            if self.clock.synced:
                self._release(mono_ns)
            return
        self._parse_emit(st, name, mono_ns, t_rx, data, source)

    def _release(self, mono_ns: int, timed_out: bool = False) -> None:
        """Parse the held reads with the clock model in force (GNSS, unless timed out) and stop holding."""
        held, self._held = self._held, None
        if not held:
            return
        clock = self.clock
        last: dict[str, tuple[int, int]] = {}  # device -> (mono, utc) of its previous held read
        for name, mono, data, source in held:
            st = self.devices[name]
            t = clock.to_utc(mono)
            prev = last.get(name)
            if prev is not None:
                t = max(t, prev[1])  # never reorder a device's data
                if mono - prev[0] > HOLD_NS and st.decoder.has_pending():  # as the writer loop's ticks do
                    out = st.decoder.flush()
                    for topic, message in out:
                        self._emit(topic, message, prev[1])
                    st.messages += len(out)
                    st._rate_count += len(out)
            last[name] = (mono, t)
            self._parse_emit(st, name, mono, t, data, source)
        for name, (_mono, t) in last.items():
            st = self.devices[name]
            st.last_t_rx = max(t, clock.to_utc(st.last_data_mono)) if st.last_data_mono is not None else t
            st.clock_epoch = clock.epoch
        if timed_out:
            self.note(f"no GNSS time from {self.clock_device} within {HOLD_SYNC_NS / 1e9:g} s: "
                      f"the first {len(held)} reads are timed by the host clock", mono_ns)

    def _parse_emit(self, st: DeviceState, name: str, mono_ns: int, t_rx: int, data: bytes, source: str) -> None:
        try:
            out = st.decoder.feed(data, mono_ns, t_rx, source)
        except Exception as exc:  # a parser bug: the bytes are kept raw, the recording goes on
            st.parser_failures += 1
            st.last_error = f"parser failed: {type(exc).__name__}: {exc}"
            if st.parser_failures == 1:
                self.note(f"{name}: {st.last_error} (raw bytes kept; `seatrial reparse` after a fix)", mono_ns)
            return
        for topic, message in out:
            self._emit(topic, message, t_rx)
        st.messages += len(out)
        st._rate_count += len(out)

    def flush_device(self, name: str, mono_ns: int) -> None:
        """Emit what a device's parser holds back (it went quiet or away)."""
        st = self.devices[name]
        if st.decoder is None:
            return
        out = st.decoder.flush()
        t = max(st.last_t_rx, 0)
        for topic, message in out:
            self._emit(topic, message, t)
        st.messages += len(out)
        st._rate_count += len(out)

    def flush_stale(self, mono_ns: int) -> None:
        """Emit what waits for a partner on devices quiet for HOLD_NS (live: each tick; reparse: each record)."""
        for name, st in self.devices.items():
            p = st.decoder
            if p is not None and st.last_data_mono is not None and mono_ns - st.last_data_mono > HOLD_NS and p.has_pending():
                self.flush_device(name, mono_ns)

    # ---- connection events

    def connected(self, name: str, mono_ns: int, text: str = "") -> None:
        st = self.devices[name]
        t = self.clock.to_utc(mono_ns)
        if st.ever_connected:
            st.reconnects += 1
        st.connected = True
        st.ever_connected = True
        st.last_data_mono = mono_ns
        if st.gap_start_ns:
            self._close_gap(st, t, "disconnected")
        self.note(f"{name}: connected ({text or st.config.describe()})", mono_ns)
        if st.alert == "down":  # only a device the person was told about is announced back
            self._alert(st, "up", f"connected ({text or st.config.describe()})")
        self._publish_diagnostics(mono_ns, f"{name} connected")

    def disconnected(self, name: str, mono_ns: int, text: str) -> None:
        st = self.devices[name]
        t = self.clock.to_utc(mono_ns)
        self.flush_device(name, mono_ns)
        st.last_error = text
        if st.connected or not st.gap_start_ns:
            if st.connected:
                self._alert(st, "down", f"lost ({text}); reconnecting every {st.config.reconnect_max_s:g} s at most")
            st.connected = False
            st.gap_start_ns = st.gap_start_ns or t
            self._publish_diagnostics(mono_ns, f"{name} disconnected: {text}")

    def error(self, name: str, mono_ns: int, text: str) -> None:
        """A failed (re)connect attempt: counted in last_error, the gap stays open."""
        st = self.devices[name]
        if not st.gap_start_ns:
            st.gap_start_ns = self.clock.to_utc(mono_ns)
        if text != st.last_error:
            st.last_error = text
            self._publish_diagnostics(mono_ns, f"{name}: {text}")
        self._alert(st, "down", f"{text} (retrying every {st.config.reconnect_max_s:g} s)")

    def finished(self, name: str, mono_ns: int) -> None:
        st = self.devices[name]
        self.flush_device(name, mono_ns)
        st.finished = True
        st.connected = False
        self._publish_diagnostics(mono_ns, f"{name}: end of capture")

    def _close_gap(self, st: DeviceState, t_end: int, kind: str) -> None:
        start = st.gap_start_ns
        st.gap_start_ns = 0
        st.gap_end_ns = t_end
        st.last_gap = (start, t_end)
        st.gaps.append((start, t_end, kind))
        if self.write_bookkeeping:
            self._publish_diagnostics(None, f"{st.config.name}: gap of {(t_end - start) / 1e9:.3f} s ({kind}) closed", gap_device=st)

    # ---- periodic

    def tick(self, mono_ns: int, received: dict[str, int] | None = None) -> None:
        """Diagnostics and clock at the configured interval; silence detection.

        received : device name -> monotonic ns of its last read as the reader
            thread got it. Silence is judged on it when given: a writer working
            through a backlog has not reached a device's newest data yet, and
            that is not the device's silence.
        """
        self.flush_stale(mono_ns)
        if self._last_tick_mono is None:
            self._last_tick_mono = mono_ns
            if self.write_bookkeeping:
                self.publish_clock(mono_ns)
            return
        for st in self.devices.values():
            if st.connected and not st.silent and st.last_data_mono is not None:
                last = st.last_data_mono
                if received is not None:
                    last = max(last, received.get(st.config.name, last))
                if mono_ns - last > st.config.silence_s * 1e9:
                    st.silent = True
                    st.gap_start_ns = self.clock.to_utc(last)
                    self.flush_device(st.config.name, mono_ns)
                    self._publish_diagnostics(mono_ns, f"{st.config.name}: silent for {st.config.silence_s:g} s")
                    what = "no data" if st.bytes == 0 else "no data any more"
                    self._alert(st, "silent", f"{what} for {st.config.silence_s:g} s ({st.config.describe()})")
        elapsed = mono_ns - self._last_tick_mono
        if elapsed < self._interval_ns:
            return
        for st in self.devices.values():
            st.rate_hz = st._rate_count * 1e9 / elapsed
            st._rate_count = 0
        self._last_tick_mono = mono_ns
        if self.write_bookkeeping:
            self._publish_diagnostics(mono_ns, "")
            self.publish_clock(mono_ns)

    def publish_clock(self, mono_ns: int) -> None:
        m = self.clock.message(mono_ns)
        self._emit(TOPIC_CLOCK, m, m.time_ns)

    def _publish_diagnostics(self, mono_ns: int | None, message: str, gap_device: DeviceState | None = None) -> None:
        if not self.write_bookkeeping:
            return
        if message:
            self.events.append(message)
        t = self.clock.to_utc(mono_ns) if mono_ns is not None else max(s.last_t_rx for s in self.devices.values())
        diag = Diagnostics(time_ns=t, message="; ".join(self.events))
        self.events.clear()
        if self.output_info is not None:
            name, free = self.output_info()
            diag.output_file = name
            diag.disk_free_bytes = max(int(free), 0)
        for st in self.devices.values():
            e = st.errors()
            ds = DeviceStatus(
                device=st.config.name, connected=st.connected, bytes=st.bytes, messages=st.messages,
                parse_errors=e["parse_errors"], checksum_errors=e["checksum_errors"],
                unknown_sentences=e["unknown_sentences"], reconnects=st.reconnects, dropped=e["dropped"],
                rate_hz=st.rate_hz, last_error=st.last_error,
            )
            if st.gap_start_ns:
                ds.gap_start_ns = st.gap_start_ns
            elif st.last_gap[0]:
                ds.gap_start_ns, ds.gap_end_ns = st.last_gap
            diag.devices.append(ds)
        self._emit(TOPIC_DIAGNOSTICS, diag, t)

    def close(self, mono_ns: int) -> None:
        """Flush every parser and publish the final diagnostics and clock."""
        if self._held:
            self._release(mono_ns, timed_out=not self.clock.synced)
        for name in self.devices:
            self.flush_device(name, mono_ns)
        if self.write_bookkeeping:
            self._publish_diagnostics(mono_ns, "recording finished")
            self.publish_clock(mono_ns)


__all__ = ["TOPIC_CLOCK", "TOPIC_DIAGNOSTICS", "DeviceState", "Processor", "write_message"]
