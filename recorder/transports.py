"""Blocking byte sources for device reader threads.

Every transport has ``open()``, ``read() -> (bytes, source)`` (``b""`` when
nothing arrived within its short timeout) and ``close()``. A device that went
away raises :class:`recorder.errors.DeviceDisconnected`; the reader thread
closes it, records the gap and reopens with backoff.

- :class:`SerialTransport`: pyserial ``serial_for_url``: a device path or a
  URL (``socket://host:port``, ``rfc2217://host:port``, ``loop://``).
- :class:`UdpTransport`: unicast or multicast datagrams (IEC 61162-450 style
  NMEA on a ship's network); each datagram is one read, its sender the source.
- :class:`TcpTransport`: a TCP client.
- :class:`FileTransport`: a raw capture for replay: a plain byte file (paced
  at ``bytes_per_s``, or as fast as possible) or a seatrial MCAP's
  ``/raw/<device>`` channel (paced by its monotonic times / ``speed``).
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import socket
import struct
import termios
import time

from recorder.config import DeviceConfig
from recorder.errors import CaptureFinished, DeviceDisconnected, DeviceError

READ_TIMEOUT_S = 0.2
UDP_MAX = 65535


class Transport:
    def __init__(self, device: DeviceConfig):
        self.device = device

    def open(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def read(self) -> tuple[bytes, str]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class SerialTransport(Transport):
    """A pyserial port: ``serial_for_url`` with the config's port (a path or a URL).

    pyserial's ``socket://`` handler reports ``in_waiting`` as 0 or 1 ("at
    least one byte"), so reading through its API costs a read, a queue entry
    and a raw record per byte; for that handler the bytes are taken from its
    socket directly, as many as have arrived.
    """

    def __init__(self, device: DeviceConfig):
        super().__init__(device)
        self._ser = None
        self._sock = None
        self._fd: int | None = None

    def open(self) -> None:
        import serial

        o = self.device.options
        try:
            ser = serial.serial_for_url(
                o["port"], baudrate=int(o.get("baudrate", 115200)), bytesize=int(o.get("bytesize", 8)),
                parity=str(o.get("parity", "N")), stopbits=float(o.get("stopbits", 1)),
                rtscts=bool(o.get("rtscts", False)), xonxoff=bool(o.get("xonxoff", False)),
                timeout=READ_TIMEOUT_S, do_not_open=True,
            )
            if hasattr(ser, "exclusive") and ser.__class__.__module__.startswith("serial.serialposix"):
                ser.exclusive = True  # a second program on the port would steal bytes
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            # pyserial wraps the OSError ("could not open port X: [Errno 2] ..."): name just the reason
            errno_ = getattr(exc, "errno", None)
            reason = os.strerror(errno_) if isinstance(errno_, int) and errno_ > 0 else _short(exc)
            raise DeviceError(f"cannot open {o['port']}: {reason}") from None
        self._ser = ser
        if str(o["port"]).startswith("socket://"):
            self._sock = getattr(ser, "_socket", None)
        elif ser.__class__.__module__ == "serial.serialposix" and isinstance(getattr(ser, "fd", None), int):
            self._fd = ser.fd  # a local port: read its descriptor directly (one select and one read a read)

    @property
    def serial(self):
        return self._ser

    def read(self) -> tuple[bytes, str]:
        import serial

        ser = self._ser
        if self._sock is not None:
            return self._read_socket(), ""
        if self._fd is not None:
            return self._read_fd(), ""
        try:
            waiting = ser.in_waiting
            data = ser.read(waiting if waiting > 0 else 1)
            if data and not waiting:
                more = ser.in_waiting
                if more:
                    data += ser.read(more)
        except (serial.SerialException, OSError, termios.error) as exc:
            raise DeviceDisconnected(f"read failed: {_short(exc)}") from None
        return data, ""

    def _read_fd(self) -> bytes:
        """What has arrived on a local port, as pyserial's read would give it, without its per-call overhead.

        pyserial's ``in_waiting`` + ``read`` cost an ioctl, a select and a
        dozen Python calls per read; at 20 times the real rates that was
        the IMU reader's whole CPU. The errors are pyserial's.
        """
        try:
            ready, _, _ = select.select([self._fd], [], [], READ_TIMEOUT_S)
            if not ready:
                return b""
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return b""
        except (OSError, ValueError) as exc:
            raise DeviceDisconnected(f"read failed: {_short(exc)}") from None
        if not data:  # readable but nothing: pyserial's "device disconnected or multiple access on port?"
            raise DeviceDisconnected("read failed: the port is readable but returned no data (unplugged?)")
        return data

    def _read_socket(self) -> bytes:
        try:
            ready, _, _ = select.select([self._sock], [], [], READ_TIMEOUT_S)
            if not ready:
                return b""
            data = self._sock.recv(65536)
        except OSError as exc:
            raise DeviceDisconnected(f"read failed: {_short(exc)}") from None
        if not data:
            raise DeviceDisconnected("socket disconnected")
        return data

    def close(self) -> None:
        self._sock = None
        self._fd = None
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing a port that went away
                pass
            self._ser = None


class UdpTransport(Transport):
    def __init__(self, device: DeviceConfig):
        super().__init__(device)
        self._sock: socket.socket | None = None

    def open(self) -> None:
        o = self.device.options
        group = o.get("group")
        bind = o.get("bind", "0.0.0.0")
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            except OSError:
                pass
            if group:
                s.bind(("" if bind in ("0.0.0.0", "") else group, int(o["port"])))
                iface = o.get("interface", "0.0.0.0")
                mreq = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton(iface))
                s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            else:
                s.bind((bind, int(o["port"])))
            s.settimeout(READ_TIMEOUT_S)
        except OSError as exc:
            raise DeviceError(f"cannot listen on udp {group or bind}:{o['port']}: {_short(exc)}") from None
        self._sock = s

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def read(self) -> tuple[bytes, str]:
        try:
            data, addr = self._sock.recvfrom(UDP_MAX)
        except TimeoutError:
            return b"", ""
        except OSError as exc:
            raise DeviceDisconnected(f"udp receive failed: {_short(exc)}") from None
        return data, f"{addr[0]}:{addr[1]}"

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class TcpTransport(Transport):
    def __init__(self, device: DeviceConfig):
        super().__init__(device)
        self._sock: socket.socket | None = None

    def open(self) -> None:
        o = self.device.options
        try:
            s = socket.create_connection((o["host"], int(o["port"])), timeout=float(o.get("connect_timeout_s", 2.0)))
            s.settimeout(READ_TIMEOUT_S)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        except OSError as exc:
            raise DeviceError(f"cannot connect to {o['host']}:{o['port']}: {_short(exc)}") from None
        self._sock = s

    def read(self) -> tuple[bytes, str]:
        try:
            data = self._sock.recv(65536)
        except TimeoutError:
            return b"", ""
        except OSError as exc:
            raise DeviceDisconnected(f"tcp receive failed: {_short(exc)}") from None
        if not data:
            raise DeviceDisconnected("connection closed by the device")
        return data, ""


    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


class FileTransport(Transport):
    """Replay a raw capture. A plain file is cut in ``chunk_bytes`` pieces."""

    def __init__(self, device: DeviceConfig):
        super().__init__(device)
        o = device.options
        self.path = o["path"]
        self.bytes_per_s = float(o.get("bytes_per_s", 0))
        self.chunk = int(o.get("chunk_bytes", 256))
        self.speed = float(o.get("speed", 1.0))
        self.topic = o.get("topic") or f"/raw/{device.name}"
        self.loop = bool(o.get("loop", False))
        self._f = None
        self._records = None
        self._t0 = None
        self._sent = 0

    def open(self) -> None:
        try:
            with open(self.path, "rb") as f:
                head = f.read(8)
        except OSError as exc:
            raise DeviceError(f"cannot open capture {self.path}: {_short(exc)}") from None
        self._t0 = time.monotonic()
        self._sent = 0
        if head == b"\x89MCAP0\r\n":
            self._records = self._mcap_records()
        else:
            self._f = open(self.path, "rb")

    def _mcap_records(self):
        from schemas.dataset import DatasetReader

        reader = DatasetReader(self.path)
        first = None
        for _topic, msg, _raw in reader.decoded([self.topic], allow_truncated=True):
            if first is None:
                first = msg.monotonic_ns
            yield (msg.monotonic_ns - first) / 1e9, bytes(msg.data), msg.source

    def read(self) -> tuple[bytes, str]:
        if self._records is not None:
            try:
                t, data, source = next(self._records)
            except StopIteration:
                return self._end()
            wait = self._t0 + t / self.speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            return data, source
        data = self._f.read(self.chunk)
        if not data:
            return self._end()
        self._sent += len(data)
        if self.bytes_per_s > 0:
            wait = self._t0 + self._sent / self.bytes_per_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        return data, ""

    def _end(self):
        if self.loop:
            self.close()
            self.open()
            return b"", ""
        raise CaptureFinished("end of capture file")

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        self._records = None


def make_transport(device: DeviceConfig) -> Transport:
    return {"serial": SerialTransport, "udp": UdpTransport, "tcp": TcpTransport, "file": FileTransport}[device.transport](device)


def check_captures(devices) -> None:
    """Every ``file`` device's capture can be opened: a replay of a file that is not there is
    one error line before the recording starts (DeviceError ``<path>: cannot open capture of
    <device>: <reason>``), never a reconnect loop; serial ports and sockets are retried."""
    for d in devices:
        if d.transport != "file":
            continue
        path = d.options["path"]
        try:
            with open(path, "rb"):
                pass
        except OSError as exc:
            reason = exc.strerror or _short(exc)
            raise DeviceError(f"{path}: cannot open capture of device {d.name!r}: {reason}") from None


# --------------------------------------------------------------------------- PPS

_LINES = {"dcd": termios.TIOCM_CD, "cts": termios.TIOCM_CTS, "dsr": termios.TIOCM_DSR, "ri": termios.TIOCM_RI}
_TIOCMIWAIT = 0x545C  # Linux: wait for a modem line change


class PpsLine:
    """Rising edges of a PPS wired to a serial modem line (DCD, CTS, DSR or RI).

    ``wait_edge(stop)`` blocks until the line goes high and returns the
    monotonic time of the edge, or None when asked to stop. On a real UART
    it sleeps in the kernel (TIOCMIWAIT); where that is not supported (USB
    adapters without it, pyserial URL ports) it polls the line every
    ``poll_s``.
    """

    def __init__(self, serial_port, line: str, poll_s: float = 0.0005):
        if line not in _LINES:
            raise ValueError(f"unknown modem line {line!r}")
        self.ser = serial_port
        self.line = line
        self.poll_s = poll_s
        self._mask = _LINES[line]
        self._fd = getattr(serial_port, "fd", None)
        self._kernel_wait = self._fd is not None
        self._last = self._state()

    def _state(self) -> bool:
        return bool(getattr(self.ser, self.line))

    def wait_edge(self, stop) -> int | None:
        while not stop.is_set():
            if self._kernel_wait:
                try:
                    fcntl.ioctl(self._fd, _TIOCMIWAIT, self._mask)
                    t = time.monotonic_ns()
                    state = self._state()
                    rising = state and not self._last
                    self._last = state
                    if rising:
                        return t
                    continue
                except OSError as exc:
                    if exc.errno not in (errno.EINVAL, errno.ENOTTY, errno.ENOIOCTLCMD if hasattr(errno, "ENOIOCTLCMD") else errno.EINVAL):
                        raise DeviceDisconnected(f"PPS line: {_short(exc)}") from None
                    self._kernel_wait = False
            state = self._state()
            if state and not self._last:
                self._last = state
                return time.monotonic_ns()
            self._last = state
            time.sleep(self.poll_s)
        return None


def _short(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


__all__ = [
    "FileTransport", "PpsLine", "SerialTransport", "TcpTransport", "Transport", "UdpTransport",
    "check_captures", "make_transport",
]
