"""Decode rates of recorder.protocols' device decoders (one core, 4 KiB reads, as the recorder feeds them).

    python bench/bench_device_protocols.py

PD0 on the shared real files (../shared/data/pd0); PD6, Water Linked and
Xsens on encoded streams of the same kind as the simulator's.
"""

from __future__ import annotations

import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from recorder.protocols import Context, decoder, pd6, waterlinked, xsens  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "pd0"
if not DATA.is_dir():
    DATA = pathlib.Path("/work/shared/data/pd0")


def rate(protocol: str, data: bytes, options=None, rate_hz: float = 0.0) -> tuple[float, float, int]:
    """(MB/s, messages/s, messages) of one pass in 4 KiB reads (best of 3)."""
    best = None
    for _ in range(3):
        dec = decoder(protocol, Context("dev", rate_hz=rate_hz, options=dict(options or {})))
        n = 0
        t0 = time.perf_counter()
        for i in range(0, len(data), 4096):
            n += len(dec.feed(data[i : i + 4096], 0, 0))
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return len(data) / best / 1e6, n / best, n


def main() -> int:
    rows = []
    for name in ("RDI_withBT.000", "winriver01.PD0", "vmdas01_wh.ENX", "RDI_7f79.000"):
        path = DATA / name
        if path.exists():
            rows.append((f"pd0 {name}", *rate("pd0", path.read_bytes(), {"time": "rtc"})))
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000_000_000_000
    pd6_data = b"".join(pd6.encode_ping(t0 + k * 10**9, tuple(rng.normal(0, 1, 3))) for k in range(5000))
    rows.append(("pd6 (SA TS BI BD)", *rate("pd6", pd6_data)))
    wl = b"".join(waterlinked.encode_velocity(t0 + k * 10**8, rng.normal(0, 1, 3)) for k in range(5000))
    rows.append(("waterlinked velocity", *rate("waterlinked", wl)))
    xs = b"".join(xsens.encode_mtdata2(k, t0 + k * 10**7, rng.normal(0, 1, 3), rng.normal(0, 1, 3))
                  for k in range(20000))
    rows.append(("xsens MTData2", *rate("xsens", xs, rate_hz=100.0)))
    print(f"{'stream':<28} {'MB/s':>8} {'messages/s':>12} {'messages':>9}")
    for name, mbs, mps, n in rows:
        print(f"{name:<28} {mbs:8.1f} {mps:12.0f} {n:9d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
