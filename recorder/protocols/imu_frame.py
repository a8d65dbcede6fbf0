"""The IMU binary frame of ``schemas/imu_frame.md``: decoder (to ``/imu``) and encoder.

Registered as ``imu-frame``. The codec itself (spec, CRC, ``encode_many`` the
simulator uses, ``FrameScanner``) is ``schemas.imu_frame``, built from the
machine-readable spec; this file is the protocol's one entry point.

Frames are found by :class:`schemas.imu_frame.FrameScanner` (resync on the
sync word, CRC checked) and unpacked with a ``struct`` built from the same
machine-readable spec (``schemas/imu_frame.toml``): a read holds one or a few
frames, where numpy's per-call overhead (``decode_many``) would cost more
than the frames. Each
sample's time of validity comes from the GNSS time of week the IMU latched
with its counter; a frame flagged "GNSS time not synchronized" is timed from
its counter and the last synchronized frame at the configured rate, or, with
no synchronized frame yet, from its receive time minus the device latency.
Counter jumps (frames the device sent that never arrived) are counted as
``dropped``.
"""

from __future__ import annotations

import struct

from recorder.protocols import Context, Protocol, register
from schemas.imu_frame import (
    FRAME_LENGTH,
    SCALES,
    SPEC,
    STATUS_TIME_NOT_SYNCED,
    FrameScanner,
    encode_many,
    gps_to_utc_ns,
)
from schemas.messages import Imu

_U32 = 1 << 32
_FIELDS = [f["name"] for f in SPEC["field"]]
_FRAME = struct.Struct("<" + "".join(f["type"] for f in SPEC["field"]))
_IX = {name: i for i, name in enumerate(_FIELDS)}
_G = SCALES["gyro_x"], SCALES["gyro_y"], SCALES["gyro_z"]
_A = SCALES["accel_x"], SCALES["accel_y"], SCALES["accel_z"]
_T = SCALES["temperature"]
_GPS0_NS = int(gps_to_utc_ns(0, 0))
_WEEK_NS = 604_800 * 10**9


class ImuFrameDecoder:
    """Decode one IMU device's byte stream (see :mod:`recorder.protocols`).

    From the context: ``device`` (frame_id), ``latency_ns`` (receive time minus time of
    validity, only for unsynchronized frames), ``rate_hz`` (counter-based timing of
    unsynchronized frames), ``topic_prefix``.
    """

    def __init__(self, context: Context):
        self.device = context.device
        self.latency_ns = int(context.latency_ns)
        rate_hz = context.rate_hz
        self.period_ns = int(round(1e9 / rate_hz)) if rate_hz > 0 else 0
        self.topic = context.topic_prefix + "/imu"
        self.scanner = FrameScanner()
        self._last_counter: int | None = None
        self._anchor: tuple[int, int] | None = None  # (counter, time_ns) of the last synced frame
        self._messages = self._dropped = self.unsynced = 0

    def counts(self) -> dict[str, int]:
        sc = self.scanner
        return {"checksum_errors": sc.crc_errors, "parse_errors": 0, "unknown": 0,
                "garbage_bytes": sc.garbage_bytes, "dropped": self._dropped, "messages": self._messages}

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list[tuple[str, Imu]]:
        frames = self.scanner.feed(data)
        if not frames:
            return []
        out = []
        topic, name = self.topic, self.device
        ix = _IX
        ic, iw, ims, ius = ix["counter"], ix["gps_week"], ix["tow_ms"], ix["tow_us"]
        igx, iax, itemp, ist = ix["gyro_x"], ix["accel_x"], ix["temperature"], ix["status"]
        gx, gy, gz = _G
        ax, ay, az = _A
        n = len(frames)
        for i, frame in enumerate(frames):
            v = _FRAME.unpack(frame)
            c = v[ic]
            last = self._last_counter
            if last is not None:
                gap = (c - last) % _U32
                if 1 < gap < _U32 // 2:
                    self._dropped += gap - 1
            self._last_counter = c
            st = v[ist]
            week = v[iw]
            tow = (v[ims] * 1000 + v[ius]) * 1000
            if st & STATUS_TIME_NOT_SYNCED:
                self.unsynced += 1
                if self._anchor is not None and self.period_ns:
                    ac, at = self._anchor
                    dc = (c - ac) % _U32
                    if dc >= _U32 // 2:
                        dc -= _U32
                    t = at + dc * self.period_ns
                else:  # frames of one read arrive together: spread them back from the receive time
                    t = t_rx_ns - self.latency_ns - (n - 1 - i) * self.period_ns
            else:
                t = _GPS0_NS + week * _WEEK_NS + tow
                self._anchor = (c, t)
            m = Imu(time_ns=t, frame_id=name, temperature_c=v[itemp] * _T, sequence=c, status=st,
                    gps_week=week, gps_tow_ns=tow)
            w = m.angular_velocity_b
            w.x, w.y, w.z = v[igx] * gx, v[igx + 1] * gy, v[igx + 2] * gz
            f = m.specific_force_b
            f.x, f.y, f.z = v[iax] * ax, v[iax + 1] * ay, v[iax + 2] * az
            out.append((topic, m))
        self._messages += n
        return out

    def has_pending(self) -> bool:
        return False

    def flush(self) -> list:
        return []


register(Protocol("imu-frame", ImuFrameDecoder, "the IMU binary frame of schemas/imu_frame.md"))

__all__ = ["FRAME_LENGTH", "ImuFrameDecoder", "encode_many"]
