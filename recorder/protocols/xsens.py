"""Xsens MTi: Xbus MTData2 messages (MT Low-Level Communication Protocol) to ``/imu``.

An Xbus message is ``FA FF MID LEN DATA CS`` (LEN 0xFF: a two-byte length
follows, big-endian), CS making the sum of every byte after the preamble 0
modulo 256. MTData2 (MID 0x36) data is a list of ``XDI (2 bytes) size (1)
value`` items, big-endian. Decoded items:

========  ==============================================================
0x1020    PacketCounter (u16): ``Imu.sequence`` (unwrapped past 2^16); a jump
          is ``dropped``
0x1060    SampleTimeFine (u32, 10 kHz ticks): timing between UTC stamps
0x1010    UtcTime (ns u32, year, month, day, hour, minute, second,
          flags; flags & 0x04: UTC valid): the time of validity
0x4020    Acceleration, m/s^2 (specific force); or 0x4010 DeltaV, m/s over
          the sample period (from SampleTimeFine, else the device rate)
0x8020    RateOfTurn, rad/s
0x0810    Temperature, degC
0xE020    StatusWord (u32): ``Imu.status`` as sent (Xsens's bits)
========  ==============================================================

Values come as float32, float64, FP12.20 or FP16.32 (the XDI's low two
bits). Frames: the sensor frame is x forward, y left, z up (ENU/NWU output
setting) and is turned into b (FRD) as (x, -y, -z); with the NED setting
(XDI bits 0x4) the device already gives x forward, y right, z down.

Time: UtcTime when valid; else the last valid UtcTime plus the
SampleTimeFine ticks since; else receive time minus the device latency.
Other messages with a good checksum (acknowledgements, errors, MTData2
without inertial data) are ``unknown``.

Written here: the maintained Xsens parsers are C (xsens-mti), Rust
(xsens-mti crate) or ROS drivers bound to a serial port; none is a Python
library that decodes bytes without owning the device.
"""

from __future__ import annotations

import datetime as _dt
import math
import struct

from recorder.protocols import COUNT_KEYS, Context, Decoder, Protocol, register
from schemas.imu_frame import utc_ns_to_gps
from schemas.messages import Imu

PREAMBLE, BID, MTDATA2 = 0xFA, 0xFF, 0x36
PACKET_COUNTER, SAMPLE_TIME_FINE, UTC_TIME = 0x1020, 0x1060, 0x1010
ACCELERATION, DELTA_V, RATE_OF_TURN, TEMPERATURE, STATUS_WORD = 0x4020, 0x4010, 0x8020, 0x0810, 0xE020
UTC_VALID = 0x04
TICK_NS = 100_000  # SampleTimeFine: 10 kHz
MAX_DATA = 2048
_EPOCH = _dt.datetime(1970, 1, 1)
_SIZE = {0: 4, 1: 4, 2: 6, 3: 8}  # bytes per value: float32, fp1220, fp1632, float64


class XsensError(ValueError):
    """An MTData2 message with a good checksum whose items cannot be read."""


def checksum(body: bytes | bytearray | memoryview) -> int:
    """The byte that makes sum(BID .. CS) a multiple of 256 (body: BID, MID, LEN(s), DATA)."""
    return (-sum(body)) & 0xFF


def _values(data: memoryview, fmt: int, n: int) -> tuple[float, ...]:
    size = _SIZE[fmt]
    if len(data) != size * n:
        raise XsensError(f"{len(data)} bytes for {n} values of format {fmt}")
    if fmt == 0:
        return struct.unpack(f">{n}f", data)
    if fmt == 3:
        return struct.unpack(f">{n}d", data)
    if fmt == 1:
        return tuple(v / 1048576.0 for v in struct.unpack(f">{n}i", data))
    out = []
    for k in range(n):  # FP16.32: 4 bytes fraction, 2 bytes signed integer part
        frac, whole = struct.unpack_from(">Ih", data, 6 * k)
        out.append(whole + frac / 4294967296.0)
    return tuple(out)


def parse_mtdata2(data: bytes | bytearray | memoryview) -> dict:
    """The items of one MTData2 payload: {XDI base (format bits cleared): (format, coords NED?, values)}.

    Raises XsensError when an item runs past the payload.
    """
    b = memoryview(data)
    items: dict = {}
    i = 0
    while i < len(b):
        if i + 3 > len(b):
            raise XsensError("an item header cut short")
        xdi = (b[i] << 8) | b[i + 1]
        size = b[i + 2]
        v = b[i + 3 : i + 3 + size]
        if len(v) != size:
            raise XsensError(f"item {xdi:#06x} of {size} bytes runs past the message")
        i += 3 + size
        base, fmt, ned = xdi & 0xFFF0, xdi & 0x3, bool(xdi & 0x4)
        if base == PACKET_COUNTER:
            items[base] = struct.unpack(">H", v)[0]
        elif base == SAMPLE_TIME_FINE:
            items[base] = struct.unpack(">I", v)[0]
        elif base == STATUS_WORD:
            items[base] = struct.unpack(">I", v)[0]
        elif base == UTC_TIME:
            if size != 12:
                raise XsensError(f"UtcTime of {size} bytes")
            items[base] = struct.unpack(">IHBBBBBB", v)
        elif base in (ACCELERATION, DELTA_V, RATE_OF_TURN):
            items[base] = (ned, _values(v, fmt, 3))
        elif base == TEMPERATURE:
            items[base] = _values(v, fmt, 1)[0]
    return items


def _to_b(ned: bool, v) -> tuple[float, float, float]:
    return (v[0], v[1], v[2]) if ned else (v[0], -v[1], -v[2])


def _utc_ns(u) -> int | None:
    ns, year, month, day, hour, minute, second, flags = u
    if not flags & UTC_VALID:
        return None
    try:
        t = _dt.datetime(year, month, day, hour, minute, min(second, 59))
    except ValueError:
        raise XsensError(f"UtcTime {year}-{month}-{day} {hour}:{minute}:{second}") from None
    return ((t - _EPOCH) // _dt.timedelta(seconds=1) + (second - min(second, 59))) * 10**9 + ns


class XsensDecoder(Decoder):
    """One Xsens MTi: Xbus bytes in, ``/imu`` out (one message per MTData2 with inertial data)."""

    def __init__(self, context: Context):
        self.context = context
        self.topic = context.topic_prefix + "/imu"
        self.period_ns = int(round(1e9 / context.rate_hz)) if context.rate_hz > 0 else 0
        self._buf = bytearray()
        self._counter: int | None = None
        self._sequence = 0
        self._anchor: tuple[int, int] | None = None  # (SampleTimeFine, UTC ns) of the last valid UtcTime
        self._last_stf: int | None = None
        self._counts = dict.fromkeys(COUNT_KEYS, 0)
        self.last_error = ""

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list:
        buf = self._buf
        buf += data
        out: list = []
        counts = self._counts
        pos, n = 0, len(buf)
        while True:
            i = buf.find(b"\xfa\xff", pos)
            if i < 0:
                keep = n - 1 if n > pos and buf[n - 1] == PREAMBLE else n  # a preamble at the very end waits
                counts["garbage_bytes"] += keep - pos
                pos = keep
                break
            counts["garbage_bytes"] += i - pos
            pos = i
            if n - i < 4:
                break
            length, head = buf[i + 3], 4
            if length == 0xFF:
                if n - i < 6:
                    break
                length, head = (buf[i + 4] << 8) | buf[i + 5], 6
            if length > MAX_DATA:
                counts["garbage_bytes"] += 1
                pos = i + 1
                continue
            end = i + head + length + 1
            if n < end:
                break
            if sum(buf[i + 1 : end]) & 0xFF:
                counts["checksum_errors"] += 1
                counts["garbage_bytes"] += 1
                pos = i + 1
                continue
            mid = buf[i + 2]
            pos = end
            if mid != MTDATA2:
                counts["unknown"] += 1
                continue
            self._message(memoryview(bytes(buf[i + head : end - 1])), t_rx_ns, out)
        del buf[:pos]
        counts["messages"] += len(out)
        return out


    # ---- internals

    def _message(self, data: memoryview, t_rx_ns: int, out: list) -> None:
        try:
            items = parse_mtdata2(data)
            if RATE_OF_TURN not in items and ACCELERATION not in items and DELTA_V not in items:
                self._counts["unknown"] += 1
                return
            m = self._imu(items, t_rx_ns)
        except XsensError as exc:
            self._counts["parse_errors"] += 1
            self.last_error = str(exc)
            return
        out.append((self.topic, m))

    def _imu(self, items: dict, t_rx_ns: int) -> Imu:
        stf = items.get(SAMPLE_TIME_FINE)
        utc = _utc_ns(items[UTC_TIME]) if UTC_TIME in items else None
        if utc is not None:
            t = utc
            if stf is not None:
                self._anchor = (stf, utc)
        elif stf is not None and self._anchor is not None:
            t = self._anchor[1] + ((stf - self._anchor[0]) & 0xFFFFFFFF) * TICK_NS
        else:
            t = t_rx_ns - self.context.latency_ns
        m = Imu(time_ns=t, frame_id=self.context.device)
        counter = items.get(PACKET_COUNTER)
        if counter is not None:
            if self._counter is None:
                self._sequence = counter
            else:
                step = (counter - self._counter) & 0xFFFF
                self._counts["dropped"] += (step - 1) & 0xFFFF
                self._sequence += step
            self._counter = counter
            m.sequence = self._sequence & 0xFFFFFFFF  # the 16-bit counter unwrapped
        if RATE_OF_TURN in items:
            m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z = _to_b(*items[RATE_OF_TURN])
        period = 0
        if stf is not None and self._last_stf is not None:
            period = ((stf - self._last_stf) & 0xFFFFFFFF) * TICK_NS
        if stf is not None:
            self._last_stf = stf
        if ACCELERATION in items:
            m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z = _to_b(*items[ACCELERATION])
        elif DELTA_V in items:
            period = period or self.period_ns
            if not period:
                raise XsensError("DeltaV without a sample period (no SampleTimeFine and no rate_hz)")
            ned, dv = items[DELTA_V]
            f = _to_b(ned, dv)
            m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z = (x / (period * 1e-9) for x in f)
        m.temperature_c = items.get(TEMPERATURE, math.nan)
        m.status = items.get(STATUS_WORD, 0)
        if utc is not None:
            week, tow = utc_ns_to_gps(utc)
            m.gps_week, m.gps_tow_ns = int(week), int(tow)
        return m


# --------------------------------------------------------------------------- encoder


def _item(xdi: int, payload: bytes) -> bytes:
    return struct.pack(">HB", xdi, len(payload)) + payload


def frame(mid: int, data: bytes) -> bytes:
    """An Xbus message (preamble, bus id, MID, length, data, checksum)."""
    head = bytes([BID, mid]) + (bytes([len(data)]) if len(data) < 0xFF else struct.pack(">BH", 0xFF, len(data)))
    body = head + data
    return bytes([PREAMBLE]) + body + bytes([checksum(body)])


def encode_mtdata2(counter: int, t_ns: int | None, omega_b, f_b, *, temperature_c: float = 25.0, status: int = 0,
                   sample_time_fine: int | None = None, ned: bool = False, delta_v_period_s: float = 0.0,
                   float64: bool = False) -> bytes:
    """One MTData2 message: PacketCounter, SampleTimeFine, UtcTime, Acceleration (or DeltaV), RateOfTurn,
    Temperature, StatusWord.

    Parameters
    ----------
    counter : packet counter (16 bits)
    t_ns : UTC of the sample, ns (None: UtcTime flagged invalid)
    omega_b, f_b : angular rate (rad/s) and specific force (m/s^2) in b (FRD)
    sample_time_fine : 10 kHz tick count (default from t_ns)
    ned : output in the NED convention (else ENU: y, z flipped)
    delta_v_period_s : > 0 sends DeltaV = f * period instead of Acceleration
    float64 : values as float64 (else float32, 1e-7 relative)
    """
    fmt, code = (">3d", 3) if float64 else (">3f", 0)
    frame_bits = code | (0x4 if ned else 0)
    conv = (lambda v: (v[0], v[1], v[2])) if ned else (lambda v: (v[0], -v[1], -v[2]))
    if sample_time_fine is None:
        sample_time_fine = ((t_ns or 0) // TICK_NS) & 0xFFFFFFFF
    if t_ns is not None:
        sec, ns = divmod(int(t_ns), 10**9)
        d = _EPOCH + _dt.timedelta(seconds=sec)
        utc = struct.pack(">IHBBBBBB", ns, d.year, d.month, d.day, d.hour, d.minute, d.second, 0x07)
    else:
        utc = struct.pack(">IHBBBBBB", 0, 0, 0, 0, 0, 0, 0, 0)
    data = _item(PACKET_COUNTER, struct.pack(">H", counter & 0xFFFF))
    data += _item(SAMPLE_TIME_FINE, struct.pack(">I", sample_time_fine))
    data += _item(UTC_TIME, utc)
    if delta_v_period_s > 0:
        data += _item(DELTA_V | frame_bits, struct.pack(fmt, *(x * delta_v_period_s for x in conv(f_b))))
    else:
        data += _item(ACCELERATION | frame_bits, struct.pack(fmt, *conv(f_b)))
    data += _item(RATE_OF_TURN | frame_bits, struct.pack(fmt, *conv(omega_b)))
    data += _item(TEMPERATURE | code, struct.pack(">d" if float64 else ">f", temperature_c))
    data += _item(STATUS_WORD, struct.pack(">I", status & 0xFFFFFFFF))
    return frame(MTDATA2, data)


register(Protocol("xsens", XsensDecoder, "Xsens MTi Xbus MTData2 (counter, UTC, acceleration/DeltaV, rate of "
                  "turn, temperature, status)", import_name="xsens"))

__all__ = ["XsensDecoder", "XsensError", "checksum", "encode_mtdata2", "frame", "parse_mtdata2"]
