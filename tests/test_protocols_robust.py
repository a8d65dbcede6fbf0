"""Every device protocol of recorder.protocols: damaged streams are counted, never raised, good frames kept."""

from __future__ import annotations

import numpy as np
import pytest

from recorder.protocols import COUNT_KEYS, names, pd0, pd6, waterlinked, xsens
from tests._protocol_harness import blocks, decode_reads


def _streams() -> dict[str, bytes]:
    t0 = 1_700_000_000_000_000_000
    rng = np.random.default_rng(1)
    return {
        "pd0": b"".join(pd0.encode_ensemble(k, t0 + k * 10**9, bottom_velocity=tuple(rng.normal(0, 1, 4)),
                                            ranges_m=(10.0,) * 4, coordinates=c,
                                            vmdas_fix=(t0 + k * 10**9, 35.0, 139.0))
                        for k, c in zip(range(40), ["beam", "instrument", "ship", "earth"] * 10)),
        "pd6": b"".join(pd6.encode_ping(t0 + k * 10**9, tuple(rng.normal(0, 1, 3)), frame="ISE"[k % 3])
                        for k in range(40)),
        "waterlinked": b"".join(waterlinked.encode_velocity(t0 + k * 10**8, rng.normal(0, 1, 3))
                                + waterlinked.encode_position(t0 + k * 10**8, 1.0, 2.0, 3.0) for k in range(40)),
        "xsens": b"".join(xsens.encode_mtdata2(k, t0 + k * 10**7, rng.normal(0, 1, 3), rng.normal(0, 1, 3))
                          for k in range(40)),
    }


def test_every_protocol_module_is_registered():
    assert {"pd0", "pd6", "waterlinked", "xsens"} <= set(names())


@pytest.mark.parametrize("protocol", ["pd0", "pd6", "waterlinked", "xsens"])
def test_damaged_streams_never_raise(protocol):
    clean = _streams()[protocol]
    _, good, _ = decode_reads(protocol, [clean], rate_hz=100.0)
    assert len(good) >= 40
    rng = np.random.default_rng(2024)
    for trial in range(30):
        data = bytearray(clean)
        for _ in range(rng.integers(1, 40)):  # flipped bytes, inserted junk, cut-out spans
            kind = rng.integers(3)
            i = int(rng.integers(len(data)))
            if kind == 0:
                data[i] ^= int(rng.integers(1, 256))
            elif kind == 1:
                data[i:i] = rng.integers(0, 256, int(rng.integers(1, 50)), dtype=np.uint8).tobytes()
            else:
                del data[i : i + int(rng.integers(1, 80))]
        size = int(rng.integers(1, 700))
        dec, out, _ = decode_reads(protocol, blocks(bytes(data), size), rate_hz=100.0)
        c = dec.counts()
        assert set(COUNT_KEYS) <= set(c) and c["messages"] == len(out)
        assert all(v >= 0 for v in c.values())
        assert len(out) <= len(good) + 2  # damage never invents many messages
        for _topic, m in out:
            m.SerializeToString()  # a well-formed message


@pytest.mark.parametrize("protocol", ["pd0", "pd6", "waterlinked", "xsens"])
def test_random_bytes_never_raise(protocol):
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    dec, out, _ = decode_reads(protocol, blocks(noise, 997), rate_hz=100.0)
    c = dec.counts()
    assert c["messages"] == len(out) == 0 and c["garbage_bytes"] > 50_000
