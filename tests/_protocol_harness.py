"""Drive a recorder.protocols decoder as the recorder's Processor does: reads in, messages collected."""

from __future__ import annotations

from recorder.protocols import Context, decoder


def decode_reads(protocol: str, reads, *, device: str = "dev", options=None, latency_ns: int = 0,
                 t0_ns: int = 0, period_ns: int = 0, observe_time=None, rate_hz: float = 0.0):
    """Feed each read (bytes) to one decoder; returns (decoder, [(topic, message)], per-read message counts).

    Read k gets mono_ns = t_rx_ns = t0_ns + k * period_ns; ``flush()`` at the end, as at a device's end.
    """
    dec = decoder(protocol, Context(device=device, latency_ns=latency_ns, observe_time=observe_time, rate_hz=rate_hz,
                                    options=dict(options or {})))
    out, per_read = [], []
    for k, data in enumerate(reads):
        t = t0_ns + k * period_ns
        got = dec.feed(bytes(data), t, t)
        out += got
        per_read.append(len(got))
    out += dec.flush()
    return dec, out, per_read


def blocks(data: bytes, size: int):
    """The bytes cut into reads of ``size`` (frames cut anywhere)."""
    return [data[i : i + size] for i in range(0, len(data), size)]
