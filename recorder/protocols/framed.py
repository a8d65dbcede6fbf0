"""What the binary GNSS protocols share: frames found by a sync word and a length.

:class:`FramedDecoder` is the byte-stream half of a decoder whose frames
start with a fixed sync word and say their own length in a fixed header
(u-blox UBX, Septentrio SBF); the subclass says how long a frame is and
decodes one through the vendor's maintained parser. It keeps the bytes a
frame is cut in across reads, resynchronizes after the sync word of a frame
that fails its checksum, and hands the bytes between frames (a receiver's
port also carries NMEA) to an NMEA decoder when the ``nmea`` protocol option
is true, else counts them as ``garbage_bytes``.
"""

from __future__ import annotations

import math

from recorder.protocols import COUNT_KEYS, Context
from recorder.protocols.nmea import NmeaDecoder


class FramedDecoder:
    """Base class: subclasses set ``SYNC`` and ``HEADER`` and define ``frame_length`` and ``frame``."""

    SYNC = b""
    HEADER = 0  # bytes from the sync word on that tell the frame's length

    def __init__(self, context: Context):
        o = context.options
        self.device = context.device
        self.latency_ns = int(context.latency_ns)
        self.observe_time = context.observe_time
        self.prefix = context.topic_prefix
        self.nmea = NmeaDecoder(context) if o.get("nmea") else None
        self._buf = bytearray()
        self.n = dict.fromkeys(COUNT_KEYS, 0)

    # ---- for the subclass

    def frame_length(self, header: bytes) -> int:
        """The whole frame's length in bytes from its header, or 0 if the header is not one."""
        raise NotImplementedError

    def frame(self, frame: bytes, mono_ns: int, t_rx_ns: int, out: list) -> bool:
        """Decode one frame into ``out``; False when its checksum fails (the stream resyncs)."""
        raise NotImplementedError

    # ---- the decoder interface

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list[tuple[str, object]]:
        buf = self._buf
        buf += data
        out: list[tuple[str, object]] = []
        sync, header = self.SYNC, self.HEADER
        pos, n = 0, len(buf)
        while pos < n:
            s = buf.find(sync, pos)
            if s < 0:
                keep = 1 if buf[-1:] == sync[:1] else 0  # a sync word may be cut in two
                self._other(bytes(buf[pos:n - keep]), mono_ns, t_rx_ns, out)
                pos = n - keep
                break
            if s > pos:
                self._other(bytes(buf[pos:s]), mono_ns, t_rx_ns, out)
            if n - s < header:
                pos = s
                break
            length = self.frame_length(bytes(buf[s:s + header]))
            if not length:
                self.n["garbage_bytes"] += len(sync)
                pos = s + len(sync)
                continue
            end = s + length
            if end > n:
                pos = s
                break
            if self.frame(bytes(buf[s:end]), mono_ns, t_rx_ns, out):
                pos = end
            else:  # not a frame after all: resync after its sync word
                self.n["garbage_bytes"] += len(sync)
                pos = s + len(sync)
        del buf[:pos]
        self.n["messages"] += len(out)
        return out

    def has_pending(self) -> bool:
        return self.nmea is not None and self.nmea.has_pending()

    def flush(self) -> list[tuple[str, object]]:
        out = self.nmea.flush() if self.nmea is not None else []
        self.n["messages"] += len(out)
        return out

    def counts(self) -> dict[str, int]:
        c = dict(self.n)
        if self.nmea is not None:
            for k, v in self.nmea.counts().items():
                if k != "messages":
                    c[k] += v
        return c

    def _other(self, data: bytes, mono_ns: int, t_rx_ns: int, out: list) -> None:
        if not data:
            return
        if self.nmea is not None:
            out += self.nmea.feed(data, mono_ns, t_rx_ns)
        else:
            self.n["garbage_bytes"] += len(data) - data.count(b"\n") - data.count(b"\r")


def scaled(value: float, resolution: float) -> float:
    """A value for pyubx2's and pysbf2's message builders, which store ``int(value / resolution)``
    (truncation): the nearest step plus a quarter step, so that the stored step is the nearest."""
    q = round(value / resolution)
    return (q + math.copysign(0.25, q)) * resolution


__all__ = ["FramedDecoder", "scaled"]
