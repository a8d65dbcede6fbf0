"""A live recording: one reader thread per device, one writer loop.

Reader threads do nothing but blocking reads (pyserial, sockets, capture
files) and put ``(kind, device, monotonic_ns, payload)`` on one queue, so a
disk that stalls for a while never makes a device drop bytes. The queue is
bounded (``QUEUE_BYTES`` of data waiting): when a device is faster than the
disk for good (a 100 Mbit stream, a capture of ``/dev/zero``), a capture
file's reader waits for room, and a live device's excess reads are dropped,
counted per device (``dropped_bytes`` in the result and the summary) and
said once; memory stays flat either way. The writer loop (the
calling thread) takes them in order, runs them through the
:class:`recorder.processor.Processor` (raw record, parse, time), writes them,
and at least every ``flush_interval_s`` of wall time closes the chunk and
fsyncs, even when no data comes.

A device that fails is reopened with exponential backoff
(``reconnect_min_s`` doubling to ``reconnect_max_s``); its gap goes to
``/recorder/diagnostics``; the others are not affected. ``stop()`` (the CLI
wires SIGINT and SIGTERM to it) ends the loop, drains the queue and
finishes the file.

Time: only ``monotonic`` is used to stamp data. ``wall`` (the host clock) is
read once at start for the fallback offset and then only watched: a step is
noted in the diagnostics and changes nothing. Both are injectable for tests.
"""

from __future__ import annotations

import array
import queue
import sys
import threading
import time
from dataclasses import dataclass, field

from recorder.clock import Clock
from recorder.config import DeviceConfig, TrialConfig
from recorder.errors import (
    CaptureFinished,
    DeviceDisconnected,
    DeviceError,
    OutputError,
    RecorderError,
)
from recorder.output import Output
from recorder.processor import Processor
from recorder.transports import PpsLine, make_transport

DATA, CONNECTED, DISCONNECTED, ERROR, FINISHED, PPS, DROPPING = range(7)
HOST_STEP_NS = 500_000_000  # a host clock that moved this much against monotonic has been stepped
LOW_DISK_S = 600.0           # warn when the disk holds less than this much more recording
BEHIND_READS = 10_000        # warn when this many reads wait in the queue
DRAIN_NS = 100_000_000       # the writer loop looks up from the queue at least this often (wall time)
QUEUE_BYTES = 64 * 2**20     # most data waiting for the writer; past it a file waits, a live device drops
COALESCE_S = 0.02            # after the first read of a quiet spell, let reads gather this long (s)
COALESCE_BELOW = 64          # ... unless this many already wait
#: while recording, a reader thread that wakes up with data waits at most this long for the
#: interpreter (s; Python's default is 5 ms): its receive time is taken after that wait, and at
#: 20 times the real rates a 5 ms wait often lets a device's next sentence join the same read
SWITCH_INTERVAL_S = 0.001


@dataclass
class RecordResult:
    files: list[str]
    messages: int
    duration_s: float
    devices: dict[str, dict] = field(default_factory=dict)
    stopped_by: str = ""

    @property
    def silent_devices(self) -> list[str]:
        """Devices that delivered not one byte during the whole run."""
        return [n for n, d in self.devices.items() if d["bytes"] == 0]


class Recorder:
    """Record a trial.

    Parameters
    ----------
    config : TrialConfig
    output : path of the output file (with rotation, the stem of the files)
    duration_s : stop after this much wall time (None: until stop())
    rotate_bytes, rotate_seconds : override the config's rotation (None: config)
    monotonic, wall : clocks (ns), injectable for tests
    on_message : optional callable(topic, message, log_time_ns) for a live viewer
    on_status : optional callable(Recorder) called about 4 times a second
    on_alert : optional callable(text) for the person (the CLI prints it on stderr): a device that
        cannot be opened, is lost or silent, and when it is back; once per change, never per retry
    overwrite : replace existing output files (default: refuse)
    nav : optional ``nav.live.LiveNav``: live navigation on the parsed messages, stepped by the writer
        loop; its solutions (``/nav/<method>/solution``, Method 1's provisional position
        ``/nav/method1/provisional`` too) and live outage start (``/annotations``) are written to the
        recording and handed to on_message; the ``[output.nmea]`` output gets the method's current
        position (``LiveNav.live_topic``: Method 1's provisional rows, Method 2's solution). A
        navigation or output failure is said once and counted; the recording goes on.
    chunk_seconds : close a chunk after this much data time (s), besides the wall-clock flushes
    """

    def __init__(self, config: TrialConfig, output, *, duration_s: float | None = None,
                 rotate_bytes: int | None = None, rotate_seconds: float | None = None, fsync: bool | None = None,
                 monotonic=time.monotonic_ns, wall=time.time_ns, on_message=None, on_status=None,
                 overwrite: bool = False, chunk_seconds: float = 1.0, on_alert=None, mark_socket: str | None = None,
                 nav=None):
        self.config = config
        self.nav = nav
        self.nmea = None
        self._viewer = on_message
        if nav is not None:
            on_message = self._feed_nav
        #: where ``seatrial mark`` reaches this recording (recorder/marks.py); None: no marks
        self.mark_socket = mark_socket
        self.marks = None
        self._local_marks: queue.SimpleQueue = queue.SimpleQueue()  # from mark() (the status line's key)
        self.duration_s = duration_s
        self._mono = monotonic
        self._wall = wall
        self.start_mono = monotonic()
        self.host_offset_ns = wall() - self.start_mono
        self._last_host_offset = self.host_offset_ns
        c = config.clock
        self.clock = Clock(self.host_offset_ns, window=c.window, max_drift_ppm=c.max_drift_ppm, max_step_s=c.max_step_s)
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._reader_stop = threading.Event()
        self.on_status = on_status
        self.stopped_by = ""
        o = config.output
        self.output = Output(
            output,
            rotate_bytes=o.rotate_size_bytes if rotate_bytes is None else rotate_bytes,
            rotate_seconds=o.rotate_duration_s if rotate_seconds is None else rotate_seconds,
            fsync=o.fsync if fsync is None else fsync,
            on_open=self._on_open, monotonic=monotonic, overwrite=overwrite, chunk_seconds=chunk_seconds,
        )
        #: every alert given to the person, in order (also handed to on_alert)
        self.alerts: list[str] = []
        self._on_alert = on_alert
        self.processor = Processor(config, self.clock, self.output.write, on_message=on_message,
                                   output_info=lambda: (self.output.current, self.output.disk_free()),
                                   on_alert=self._alert)
        self._names = [d.name for d in config.devices]
        self._threads: list[threading.Thread] = []
        #: the open transport of each connected device (for tools and tests)
        self.transports: dict[str, object] = {}
        self.warning = ""
        self._last_warning_mono = -10**18
        self.queue_peak = 0
        #: the most data bytes that waited in the queue at once
        self.queue_peak_bytes = 0
        self._budget = _ByteBudget(QUEUE_BYTES)
        #: data bytes each live device read that did not fit the queue (dropped)
        self.dropped_bytes = [0] * len(config.devices)
        #: monotonic ns of each device's last read, as its reader got it (silence is judged on these)
        self._last_rx: list[int | None] = [None] * len(config.devices)
        #: live navigation: the methods' errors said so far, the lag of each poll behind the newest IMU sample (ns)
        self._nav_said: set[str] = set()
        self._guard_said = 0
        self._notes_said = 0      # nav.notes said so far (what live navigation could not do as replay does)
        # (an array of int64, 8 bytes a poll: a list held a Python int each, 20 a second, 1.7 million a day)
        self.nav_lags = array.array("q")
        if nav is not None and config.output.nmea is not None:
            from recorder.nmea_out import NmeaOutput

            self.nmea = NmeaOutput(config.output.nmea, config.path, self._alert, monotonic)

    # ---- live navigation

    def _feed_nav(self, topic, message, log_time_ns) -> None:
        """The processor's on_message: the message to the navigation, then to the viewer; neither stops the other."""
        nav = self.nav
        if nav is not None:
            try:
                nav.add(topic, message, log_time_ns)
            except Exception as exc:  # noqa: BLE001 - navigation never stops the recording
                self._nav_failed(exc)
        if self._viewer is not None:
            try:
                self._viewer(topic, message, log_time_ns)
            except Exception as exc:  # noqa: BLE001 - a viewer never stops the recording nor the navigation
                self._viewer = None
                self.processor.note(f"live viewer stopped: {exc}", None)

    def _nav_failed(self, exc: Exception) -> None:
        self.nav = None
        text = f"live navigation stopped: {type(exc).__name__}: {exc} (the recording goes on)"
        self.processor.note(text, None)
        self._alert(text)

    def _navigate(self, now: int, final: bool = False) -> None:
        """Step the live navigation; write what it gives, show it, send it as NMEA."""
        nav = self.nav
        if nav is None:
            return
        try:
            out = nav.finish() if final else nav.poll()
        except Exception as exc:  # noqa: BLE001 - a bug in the live runner itself
            self._nav_failed(exc)
            return
        lag = nav.lag_ns
        if lag is not None and not final:
            self.nav_lags.append(lag)
        guard = getattr(nav, "guard", None)   # the GNSS integrity monitor (nav.integrity.live), if running
        if guard is not None:
            out = out + [("/annotations", a) for a in guard.take_annotations()]
            for line in guard.events[self._guard_said:]:
                self.processor.note(line, now)
                self._alert(line)
            self._guard_said = len(guard.events)
        if getattr(nav, "monitor_error", None) and "monitor" not in self._nav_said:
            self._nav_said.add("monitor")
            text = f"GNSS integrity monitor stopped: {nav.monitor_error} (navigation and recording go on)"
            self.processor.note(text, now)
            self._alert(text)
        notes = getattr(nav, "notes", [])
        for line in notes[self._notes_said:]:
            self.processor.note(line, now)
            self._alert(line)
        self._notes_said = len(notes)
        for name, err in nav.errors.items():
            if name not in self._nav_said:
                self._nav_said.add(name)
                text = f"live navigation: {name} stopped: {err} (the recording goes on)"
                self.processor.note(text, now)
                self._alert(text)
        if not out:
            return
        t_log = self.clock.to_utc(now)
        pick = self.config.output.nmea.method if self.nmea is not None else ""
        if self.nmea is not None and not pick:
            pick = "method2" if "method2" in nav.runners else "method1"
        live_topic = nav.live_topic(pick) if pick else ""    # Method 1: its provisional rows (nav.live)
        for topic, message in out:
            self.output.write(topic, message, t_log)
            if self._viewer is not None:
                try:
                    self._viewer(topic, message, t_log)
                except Exception:  # noqa: BLE001 - a viewer never stops the recording
                    self._viewer = None
            if self.nmea is not None and topic == live_topic:
                self.nmea.send(message)

    # ---- files

    def _on_open(self, dw, index: int) -> None:
        from schemas.messages import RawBytes

        dw.set_dataset_info(self.config.dataset_info())
        if self.config.source_text:
            dw.attach("config.toml", self.config.source_text.encode("utf-8"), "application/toml", self.host_offset_ns + self.start_mono)
        dw.add_metadata("seatrial.recorder", {
            "host_offset_ns": str(self.host_offset_ns), "start_monotonic_ns": str(self.start_mono),
            "file_index": str(index), "config_path": self.config.path or "",
        })
        for d in self.config.devices:
            dw.channel(f"/raw/{d.name}", RawBytes, {
                "device": d.name, "protocol": d.protocol, "transport": d.describe(),
                "latency_s": repr(d.latency_s), "rate_hz": repr(d.rate_hz), "topic_prefix": d.topic_prefix,
            })
        if index > 0:  # the next file starts with the clock model in force
            m = self.clock.message(self._mono())
            dw.write("/recorder/clock", m, m.time_ns)

    def _alert(self, text: str) -> None:
        self.alerts.append(text)
        if self._on_alert is not None:
            try:
                self._on_alert(text)
            except Exception as exc:  # noqa: BLE001 - a closed stderr must not stop the recording
                self._on_alert = None
                self.processor.note(f"alerts stopped: {exc}", None)

    # ---- control

    def stop(self, reason: str = "stopped") -> None:
        if not self.stopped_by:
            self.stopped_by = reason
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # ---- reader threads

    def _reader(self, idx: int, dev: DeviceConfig) -> None:
        q, stop, mono = self.queue, self._reader_stop, self._mono
        backoff = dev.reconnect_min_s
        while not stop.is_set():
            transport = make_transport(dev)
            try:
                transport.open()
            except DeviceError as exc:
                q.put((ERROR, idx, mono(), str(exc)))
                stop.wait(backoff)
                backoff = min(backoff * 2, dev.reconnect_max_s)
                continue
            self.transports[dev.name] = transport
            q.put((CONNECTED, idx, mono(), dev.describe()))
            backoff = dev.reconnect_min_s
            gone = threading.Event()
            if dev.pps and getattr(transport, "serial", None) is not None:
                threading.Thread(target=self._pps_reader, args=(idx, transport.serial, dev.pps, gone),
                                 name=f"pps-{dev.name}", daemon=True).start()
            try:
                read = transport.read
                budget, wait = self._budget, dev.transport == "file"  # a capture waits; a live device cannot
                while not stop.is_set():
                    data, source = read()
                    if data:
                        t = mono()
                        self._last_rx[idx] = t
                        if budget.take(len(data), wait, stop):
                            if wait:
                                self._last_rx[idx] = mono()  # waiting for room is not the device's silence
                            q.put((DATA, idx, t, data, source))
                        elif not wait:
                            if not self.dropped_bytes[idx]:
                                q.put((DROPPING, idx, t, ""))
                            self.dropped_bytes[idx] += len(data)
            except CaptureFinished:
                q.put((FINISHED, idx, mono(), ""))
                return
            except DeviceDisconnected as exc:
                q.put((DISCONNECTED, idx, mono(), str(exc)))
            except Exception as exc:  # a transport bug must not end the recording
                q.put((DISCONNECTED, idx, mono(), f"unexpected {type(exc).__name__}: {exc}"))
            finally:
                gone.set()
                self.transports.pop(dev.name, None)
                transport.close()
            stop.wait(backoff)
            backoff = min(backoff * 2, dev.reconnect_max_s)

    def _pps_reader(self, idx: int, ser, line: str, gone: threading.Event) -> None:
        try:
            pps = PpsLine(ser, line)
            either = _AnyEvent(gone, self._reader_stop)
            while not either.is_set():
                t = pps.wait_edge(either)
                if t is not None:
                    self.queue.put((PPS, idx, t, None))
        except Exception:  # the port went away: the data reader reports it
            return

    # ---- writer loop

    def run(self) -> RecordResult:
        """Record until stop(), the duration, or the end of every capture file."""
        for i, d in enumerate(self.config.devices):
            t = threading.Thread(target=self._reader, args=(i, d), name=f"reader-{d.name}", daemon=True)
            try:
                t.start()
            except RuntimeError as exc:  # the system's thread limit: stop cleanly, the file finished
                self._reader_stop.set()
                for started in self._threads:
                    started.join(timeout=1.0)
                self.output.close()
                raise RecorderError(f"cannot start a reader thread for device {d.name} ({exc}); "
                                    f"{len(self._threads)} devices were started: record fewer at once") from None
            self._threads.append(t)
        o = self.config.output
        flush_ns = int(o.flush_interval_s * 1e9)
        end_ns = None if self.duration_s is None else self.start_mono + int(self.duration_s * 1e9)
        last_flush = last_status = last_host = self._mono()
        finished: set[int] = set()
        ok = False
        if self.mark_socket:
            from recorder.marks import MarkServer

            self.marks = MarkServer(self.mark_socket, self._mono)
            started, why = self.marks.start()
            if not started:
                self.marks = None
                self._alert(why)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, SWITCH_INTERVAL_S))
        try:
            self.processor.tick(last_flush)
            while not self._stop.is_set():
                self._drain(finished, first_timeout=0.05)
                self._take_marks()
                now = self._mono()
                self._navigate(now)
                self.processor.tick(now, self._received())
                if now - last_flush >= flush_ns:
                    self.output.flush()
                    last_flush = now
                if self.output.due_rotation():
                    name = self.output.rotate()
                    self.processor.note(f"rotated to {name}", now)
                if now - last_host >= 1_000_000_000:
                    self._watch_host_clock(now)
                    self._watch_resources(now)
                    last_host = now
                if self.on_status is not None and now - last_status >= 250_000_000:
                    try:
                        self.on_status(self)
                    except Exception as exc:  # noqa: BLE001 - a broken terminal must not stop the recording
                        self.on_status = None
                        self.processor.note(f"status line stopped: {exc}", now)
                    last_status = now
                if end_ns is not None and now >= end_ns:
                    self.stop("duration reached")
                if len(finished) == len(self._names):
                    self.stop("every capture file replayed")
            self._reader_stop.set()
            for t in self._threads:
                t.join(timeout=1.0)
            while self._drain(finished, first_timeout=0.0):  # every read queued before the stop, not one batch
                pass
            if self.marks is not None:
                self.marks.close()
            self._take_marks()
            self.processor.close(self._mono())
            self._navigate(self._mono(), final=True)
            if self.nmea is not None:
                self.nmea.close()
            self.output.close()
            ok = True
        except OutputError:
            self._reader_stop.set()
            raise
        finally:
            sys.setswitchinterval(switch)
            self._reader_stop.set()
            if self.marks is not None:
                self.marks.close()
            if not ok and self.output.failed is None:
                self.output.abort()
        dur = (self._mono() - self.start_mono) / 1e9
        dropped = dict(zip(self._names, self.dropped_bytes))
        devs = {n: {"messages": s.messages, "bytes": s.bytes, "reconnects": s.reconnects,
                    "ever_connected": s.ever_connected, "last_error": s.last_error, **s.errors(),
                    "dropped_bytes": dropped.get(n, 0)}
                for n, s in self.processor.devices.items()}
        return RecordResult(files=list(self.output.files), messages=self.output.messages, duration_s=dur,
                            devices=devs, stopped_by=self.stopped_by)

    def mark(self, text: str, label: str = "note", author: str = "") -> str:
        """Mark this moment (thread-safe; the loop writes it): the id of the annotation to be."""
        import uuid

        ident = uuid.uuid4().hex[:8]
        self._local_marks.put({"id": ident, "text": text, "label": label, "author": author,
                               "created_ns": self._wall(), "mono_ns": self._mono()})
        return ident

    def _take_marks(self) -> None:
        marks = self.marks.take() if self.marks is not None else []
        while True:
            try:
                marks.append(self._local_marks.get_nowait())
            except queue.Empty:
                break
        for mark in sorted(marks, key=lambda m: m["mono_ns"]):
            self._write_mark(mark)

    def _write_mark(self, mark: dict) -> None:
        """A mark from ``seatrial mark`` as an annotation at the recorder's (GNSS-disciplined) time of receipt."""
        from schemas.annotations import mark_messages

        t = self.clock.to_utc(mark["mono_ns"])
        for topic, message in mark_messages(t, mark, created_ns=mark["created_ns"] or self._wall()):
            self.output.write(topic, message, t)
        self._alert(f"mark {mark['id']}: {mark['label']}: {mark['text']}")

    def _drain(self, finished: set[int], first_timeout: float) -> int:
        """Take a batch of queued items (at most 2000, or about DRAIN_NS of work); returns how many."""
        q = self.queue
        try:
            item = q.get(timeout=first_timeout) if first_timeout > 0 else q.get_nowait()
        except queue.Empty:
            return 0
        if first_timeout > 0 and q.qsize() < COALESCE_BELOW:
            # Reads are stamped by the reader threads; the writer takes them
            # in batches, not one wake-up per read (at 20x the rates that is
            # 3,000 wake-ups a second, most of the writer's CPU).
            time.sleep(COALESCE_S)
        proc, names = self.processor, self._names
        started = self._mono()
        n = 0
        while True:
            kind = item[0]
            name = names[item[1]]
            if kind == DATA:
                self._budget.give(len(item[3]))
                proc.data(name, item[2], item[3], item[4])
            elif kind == PPS:
                self.clock.observe_pps(item[2])
            elif kind == CONNECTED:
                proc.connected(name, item[2], item[3])
            elif kind == DISCONNECTED:
                proc.disconnected(name, item[2], item[3])
            elif kind == ERROR:
                proc.error(name, item[2], item[3])
            elif kind == FINISHED:
                proc.finished(name, item[2])
                finished.add(item[1])
            elif kind == DROPPING:
                text = (f"{name}: the writer cannot keep up: dropping this device's reads beyond the "
                        f"{QUEUE_BYTES / 2**20:g} MiB queue (counted; the total is in the summary)")
                proc.note(text, item[2])
                self._alert(text)
            n += 1
            if n >= 2000 or (n % 16 == 0 and self._mono() - started > DRAIN_NS):  # come back for the flush,
                break                                                              # the status line, the duration
            try:
                item = q.get_nowait()
            except queue.Empty:
                break
        size = q.qsize()
        self.queue_peak = max(self.queue_peak, size)
        self.queue_peak_bytes = max(self.queue_peak_bytes, self._budget.peak)
        return n

    def _received(self) -> dict[str, int]:
        """Each device's last read time as its reader got it, whether or not the writer has reached it yet."""
        return {name: t for name, t in zip(self._names, self._last_rx) if t is not None}

    def _watch_resources(self, now: int) -> None:
        """Note (once a minute at most) a disk about to fill up, or a writer falling behind."""
        if now - self._last_warning_mono < 60_000_000_000:
            return
        elapsed = (now - self.start_mono) / 1e9
        rate = self.output.bytes_written() / elapsed if elapsed > 5 else 0.0
        free = self.output.disk_free()
        text = ""
        if rate > 0 and free / rate < LOW_DISK_S:
            text = f"disk space low: {free / 1e6:.0f} MB left, about {free / rate / 60:.0f} min at the current rate"
        elif self.queue.qsize() > BEHIND_READS:
            text = f"writer behind: {self.queue.qsize()} reads queued (nothing is lost while memory lasts)"
        if text:
            self._last_warning_mono = now
            self.warning = text
            self.processor.note(text, now)

    def _watch_host_clock(self, now: int) -> None:
        off = self._wall() - self._mono()  # read together: `now` is from before the loop's work
        step = off - self._last_host_offset
        if abs(step) > HOST_STEP_NS:
            self._last_host_offset = off
            self.processor.note(f"host clock stepped by {step / 1e9:+.3f} s (ignored: data is timed by the "
                                f"monotonic clock and GNSS)", now)


class _ByteBudget:
    """The bytes of data waiting in the queue, bounded: ``take`` before putting, ``give`` after taking out."""

    def __init__(self, limit: int):
        self.limit = limit
        self.used = 0
        self.peak = 0
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._waiting = 0  # readers waiting for room (capture files only)

    def take(self, n: int, wait: bool, stop: threading.Event) -> bool:
        """Room for n bytes (True), or False: no room and not to wait, or stopped while waiting."""
        with self._lock:  # the plain lock (C): Condition's own enter and exit are Python calls, twice a read
            while self.used and self.used + n > self.limit:  # one read larger than the bound still passes alone
                if not wait or stop.is_set():
                    return False
                self._waiting += 1
                try:
                    self._cond.wait(0.05)
                finally:
                    self._waiting -= 1
            used = self.used = self.used + n
            if used > self.peak:
                self.peak = used
            return True

    def give(self, n: int) -> None:
        with self._lock:
            self.used -= n
            if self._waiting:
                self._cond.notify_all()


class _AnyEvent:
    """is_set() of either of two events (for the PPS poller's stop)."""

    def __init__(self, a: threading.Event, b: threading.Event):
        self.a, self.b = a, b

    def is_set(self) -> bool:
        return self.a.is_set() or self.b.is_set()


__all__ = ["RecordResult", "Recorder"]
