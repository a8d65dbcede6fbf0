"""recorder.protocols.xsens: Xbus MTData2 laid out by hand from the MT low-level protocol, errors, encoder."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from recorder.protocols import xsens
from schemas.imu_frame import utc_ns_to_gps
from tests._protocol_harness import blocks, decode_reads

GO_TO_CONFIG = bytes.fromhex("FAFF3000D1")  # the protocol document's own examples (checksum included)
GO_TO_MEASUREMENT = bytes.fromhex("FAFF1000F1")


def _mtdata2(items: bytes) -> bytes:
    body = bytes([0xFF, 0x36, len(items)]) + items
    return b"\xfa" + body + bytes([(-sum(body)) & 0xFF])


def _hand_message(counter=42, stf=123456, utc=None, acc=(0.1, -0.2, 9.81), xdi_acc=0x4020):
    items = bytes.fromhex("1020 02") + struct.pack(">H", counter)
    items += bytes.fromhex("1060 04") + struct.pack(">I", stf)
    if utc is not None:
        items += bytes.fromhex("1010 0C") + struct.pack(">IHBBBBBB", *utc)
    items += struct.pack(">HB", xdi_acc, 12) + struct.pack(">3f", *acc)
    items += bytes.fromhex("8020 0C") + struct.pack(">3f", 0.01, 0.02, -0.03)
    items += bytes.fromhex("0810 04") + struct.pack(">f", 25.5)
    items += bytes.fromhex("E020 04 00000003")
    return _mtdata2(items)


@pytest.mark.parametrize("size", [1, 9, 4096])
def test_a_hand_laid_message(size):
    utc = (250_000_000, 2024, 3, 5, 12, 30, 15, 0x07)
    stream = GO_TO_CONFIG + GO_TO_MEASUREMENT + _hand_message(utc=utc)
    dec, out, _ = decode_reads("xsens", blocks(stream, size), device="mti")
    assert len(out) == 1
    topic, m = out[0]
    assert topic == "/imu" and m.frame_id == "mti" and m.sequence == 42 and m.status == 3
    t = 1709641815_250_000_000  # 2024-03-05 12:30:15.25 UTC
    assert m.time_ns == t and (m.gps_week, m.gps_tow_ns) == tuple(int(x) for x in utc_ns_to_gps(t))
    # ENU sensor frame (x forward, y left, z up) -> b (FRD): y and z flip
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    assert (m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z) == (f32(0.1), f32(0.2), -f32(9.81))
    assert (m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z) == (f32(0.01), -f32(0.02), f32(0.03))
    assert m.temperature_c == 25.5
    c = dec.counts()
    assert c["unknown"] == 2 and c["checksum_errors"] == 0 and c["garbage_bytes"] == 0


def test_ned_setting_and_time_from_sample_time_fine():
    t_utc = (0, 2024, 3, 5, 12, 0, 0, 0x07)
    first = _hand_message(counter=1, stf=1000, utc=t_utc, xdi_acc=0x4024)
    later = _hand_message(counter=2, stf=1100, utc=(0, 0, 0, 0, 0, 0, 0, 0), xdi_acc=0x4024)  # UTC not valid
    _, out, _ = decode_reads("xsens", [first, later])
    a, b = out[0][1], out[1][1]
    assert b.time_ns - a.time_ns == 100 * 100_000  # 100 ticks of 10 kHz
    assert b.specific_force_b.z == pytest.approx(9.81, rel=1e-7)  # NED: as sent


def test_dropped_frames_bad_checksums_and_garbage():
    msgs = [_hand_message(counter=c, stf=1000 + 100 * c) for c in (65534, 65535, 0, 3, 4)]
    broken = bytearray(msgs[3])
    broken[10] ^= 0xFF
    stream = b"\x00\xfa\x01" + msgs[0] + msgs[1] + b"junk" + msgs[2] + bytes(broken) + msgs[4] + b"\xfa"
    dec, out, _ = decode_reads("xsens", blocks(stream, 7), rate_hz=0.0)
    c = dec.counts()
    assert [m.sequence for _, m in out] == [65534, 65535, 65536, 65540]  # unwrapped
    assert c["dropped"] == 3  # 1, 2 never sent; 3 arrived broken
    assert c["checksum_errors"] == 1 and c["garbage_bytes"] >= 3 + 4


def test_cut_item_is_a_parse_error():
    good = _hand_message()
    items = good[4:-1][:-2]  # the status word's value cut short
    dec, out, _ = decode_reads("xsens", [_mtdata2(items)])
    assert out == [] and dec.counts()["parse_errors"] == 1


@pytest.mark.parametrize("ned,float64,delta_v", [(False, False, False), (True, True, False), (False, False, True)])
def test_encoder_round_trip(ned, float64, delta_v):
    rng = np.random.default_rng(9)
    t0 = 1_700_000_000_000_000_000
    period = 0.01
    msgs, truth = [], []
    for k in range(50):
        w, f = rng.normal(0, 0.5, 3), rng.normal(0, 3, 3) + [0, 0, -9.8]
        t = t0 + k * 10_000_000
        msgs.append(xsens.encode_mtdata2(k, t, w, f, temperature_c=30.0 + k / 10, ned=ned, float64=float64,
                                         delta_v_period_s=period if delta_v else 0.0))
        truth.append((t, w, f))
    dec, out, _ = decode_reads("xsens", blocks(b"".join(msgs), 64), rate_hz=100.0)  # the config's rate: DeltaV's period
    assert len(out) == 50 and dec.counts()["dropped"] == 0
    rtol = 1e-15 if float64 else 1e-7
    for k, ((_, m), (t, w, f)) in enumerate(zip(out, truth)):
        assert m.time_ns == t and m.sequence == k
        assert np.allclose([m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z], w, rtol=rtol, atol=0)
        got = [m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z]
        assert np.allclose(got, f, rtol=rtol if not delta_v else 2e-7, atol=0)


# MTData2 payloads an MTi-300 sent, recorded with Xsens MT Manager, and MT Manager's own decoding of them
# (Scottapotamas/xsens-mti, docs/mtmanager_packets.md, examples 4 and 5: at rest on its side; a hard shake)
GOLDEN = [
    ("10 20 02 91 8D 10 60 04 01 36 3F A6 20 10 10 3F 35 E0 42 3F 31 CD 15 BD 9F 49 DB BD A9 38 CF 40 20 0C BD 63 5A 90"
     " 41 1D 08 D4 3E 5F AA 50 40 10 0C B9 11 68 00 3C C9 01 00 3A 0F 7D 00 40 30 0C BC 3B 29 80 3C 35 FC 00 3C A4 6E"
     " 00 80 20 0C 3C AE A2 41 BB 56 D8 00 BA D5 AC 01 80 30 10 3F 80 00 00 37 DF 88 01 B6 89 80 00 B6 08 C0 00 C0 20"
     " 0C BE FB FB F2 3F 33 C4 85 BF A0 A2 C1 08 10 04 42 16 80 00 30 10 04 00 01 86 E1 E0 20 04 00 40 00 03",
     37261, (-0.05550629, 9.81465530, 0.21842313), (0.02131760, -0.00327826, -0.00163019), 37.625, 0x00400003),
    ("10 20 02 FB 85 10 60 04 01 A4 98 DE 20 10 10 3F 2A 14 63 BE D7 EF A7 3C DE E5 08 3F 1D CE C9 40 20 0C C1 F2 46 C3"
     " C1 EC E0 76 C2 8F 85 3F 40 10 0C BD 93 2C CC BD 92 0A 16 BE 3A 6E EC 40 30 0C 42 51 94 64 C2 7B 5A 5A C1 CC C0"
     " AE 80 20 0C 40 85 4D 6D C1 25 55 9E C0 90 8E 1F 80 30 10 3F 7F F8 98 3B AA 9E E5 BC 53 9E C0 BB B9 06 0C C0 20"
     " 0C 3E DC 74 39 BE 75 2B 48 3F AF 9A 3F 30 10 04 00 01 86 DE E0 20 04 00 48 14 01",
     64389, (-30.28455162, -29.60960007, -71.76024628), (4.16570139, -10.33340263, -4.51734877), None, 0x00481401),
]


def test_mt_manager_golden_packets():
    frames = [_mtdata2(bytes.fromhex(hex_)) for hex_, *_ in GOLDEN]
    dec, out, _ = decode_reads("xsens", [b"".join(frames)])
    assert len(out) == 2 and dec.counts()["parse_errors"] == 0 and dec.counts()["unknown"] == 0
    for (_, m), (_hex, counter, acc, gyr, temp, status) in zip(out, GOLDEN):
        assert m.sequence == counter and m.status == status
        # MT Manager prints the sensor frame (ENU setting: x, y left, z up); the message is in b (FRD)
        got_f = (m.specific_force_b.x, -m.specific_force_b.y, -m.specific_force_b.z)
        got_w = (m.angular_velocity_b.x, -m.angular_velocity_b.y, -m.angular_velocity_b.z)
        assert np.allclose(got_f, acc, rtol=0, atol=6e-8 * max(1.0, max(map(abs, acc))))
        assert np.allclose(got_w, gyr, rtol=0, atol=6e-8 * max(1.0, max(map(abs, gyr))))
        if temp is not None:
            assert m.temperature_c == temp
