"""Recorder framing, NMEA and IMU parsing, clock model: golden and adversarial inputs."""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
import pynmea2
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _recorder_streams as S

from recorder.clock import Clock
from recorder.config import parse_config
from recorder.errors import ConfigError
from recorder.protocols import Context
from recorder.protocols.imu_frame import ImuFrameDecoder
from recorder.protocols.nmea import KNOT_MPS, NmeaFramer, NmeaParser, nearest_day, strip_iec450, tag_block_valid
from schemas.imu_frame import STATUS_TIME_NOT_SYNCED, encode_many

GGA = b"$GPGGA,235930.00,3533.0000000,N,13948.0000000,E,4,14,0.8,3.210,M,36.700,M,1.0,0000*"


def _nmea(body: str) -> bytes:
    return str(pynmea2.parse(body)).encode() + b"\r\n"


def feed_all(framer, data: bytes, piece: int):
    out = []
    for i in range(0, len(data), piece):
        out += framer.feed(data[i:i + piece])
    return out


# --------------------------------------------------------------------------- framing


@pytest.mark.parametrize("piece", [1, 3, 7, 64, 4096])
def test_framer_cuts_sentences_in_any_pieces(piece):
    stream = S.gnss_stream(4.0)
    data = b"".join(stream.payloads)
    framer = NmeaFramer()
    out = feed_all(framer, data, piece)
    assert [s for _, s in out] == [p.rstrip(b"\r\n") for p in stream.payloads]
    assert framer.garbage_bytes == 0 and framer.half_sentences == 0 and framer.long_lines == 0


def test_framer_resyncs_on_garbage_noise_half_and_long_lines():
    rng = np.random.default_rng(7)
    good = [p for p in S.gnss_stream(2.0).payloads]
    noise = rng.integers(0, 256, 300, dtype=np.uint8).tobytes().replace(b"$", b"#").replace(b"!", b"#").replace(b"\\", b"#")
    data = (good[0] + b"hello world" + good[1] + noise + good[2] + good[3][:20] + good[4]
            + b"$GPXXX," + b"A" * 400 + b"\r\n" + good[5] + b"$GPGGA,1*" + good[6])
    framer = NmeaFramer(max_line=256)
    out = feed_all(framer, data, 5)
    sentences = [s for _, s in out]
    for k in (0, 1, 2, 4, 5, 6):  # good[3] was cut in half
        assert good[k].rstrip(b"\r\n") in sentences
    assert good[3].rstrip(b"\r\n") not in sentences
    assert framer.half_sentences == 2      # good[3] cut by good[4], "$GPGGA,1*" cut by good[6]
    assert framer.long_lines == 1
    assert framer.garbage_bytes >= len(b"hello world")
    assert framer.pending() == 0


def test_framer_memory_stays_bounded_on_endless_noise():
    framer = NmeaFramer(max_line=100)
    rng = np.random.default_rng(1)
    for _ in range(200):
        framer.feed(b"$" + rng.integers(65, 90, 1000, dtype=np.uint8).tobytes())
        assert framer.pending() <= 100 + 200
    assert framer.long_lines > 0


def test_iec450_header_and_tag_blocks():
    body = b"s:GP0001,n:17"
    cs = 0
    for b in body:
        cs ^= b
    sentence = _nmea("$HEHDT,123.40,T")
    datagram = b"UdPbC\x00\\" + body + b"*%02X\\" % cs + sentence
    framer = NmeaFramer()
    out = framer.feed(strip_iec450(datagram))
    assert out == [(body + b"*%02X" % cs, sentence.rstrip(b"\r\n"))]
    assert tag_block_valid(out[0][0])
    assert not tag_block_valid(body + b"*00")
    assert framer.garbage_bytes == 0


# --------------------------------------------------------------------------- NMEA


def parse_stream(stream, latency_ns=0, t_rx_shift_ns=0, observe=None):
    p = NmeaParser("dev", latency_ns, observe_time=observe)
    framer = NmeaFramer()
    out = []
    for t, payload in zip(stream.t_ns, stream.payloads):
        out += p.feed(framer.feed(payload), 0, int(t) + t_rx_shift_ns)
    out += p.flush()
    return p, out


def test_gnss_sentences_become_fix_and_velocity_with_fix_time_across_midnight():
    stream = S.gnss_stream(60.0)  # 23:59:30 .. 00:00:30
    obs = []
    p, out = parse_stream(stream, latency_ns=50_000_000, t_rx_shift_ns=50_000_000,
                          observe=lambda m, u, s: obs.append((u, s)))
    fixes = [m for t, m in out if t == "/gnss/fix"]
    vels = [m for t, m in out if t == "/gnss/velocity"]
    assert len(fixes) == len(vels) == 300
    t_fix = np.array([f.time_ns for f in fixes])
    expect = S.T0_NS + np.arange(300) * 200_000_000
    np.testing.assert_array_equal(t_fix, expect)  # exact, across the date change
    tr = S.truth((expect - S.T0_NS) / 1e9)
    lat = np.array([f.latitude_deg for f in fixes])
    lon = np.array([f.longitude_deg for f in fixes])
    np.testing.assert_allclose(lat, tr["lat"], atol=1e-9)  # 7 decimals of minutes: 2e-9 deg
    np.testing.assert_allclose(lon, tr["lon"], atol=1e-9)
    f = fixes[0]
    assert f.quality == 4 and f.satellites == 14 and f.hdop == pytest.approx(0.8)
    assert f.height_m == pytest.approx(3.21 + 36.7)
    assert (f.sd_north_m, f.sd_east_m, f.sd_down_m) == pytest.approx((0.012, 0.011, 0.025))
    assert all(x.sd_north_m == pytest.approx(0.012) for x in fixes)  # every GGA merged with its GST
    speed = np.array([v.speed_mps for v in vels])
    np.testing.assert_allclose(speed, tr["speed"], atol=0.0005 * KNOT_MPS + 1e-12)
    course = np.array([v.course_rad for v in vels])
    dc = np.angle(np.exp(1j * (course - tr["course"])))
    assert np.max(np.abs(dc)) < math.radians(0.006)
    assert vels[10].v_n.x == pytest.approx(vels[10].speed_mps * math.cos(vels[10].course_rad))
    # ZDA once a second is the clock observation (RMC ignored once ZDA is seen)
    zda = [u for u, s in obs if s == "gnss-zda"]
    assert len(zda) == 60
    assert zda[0] == S.T0_NS + 50_000_000
    assert p.counts["checksum_errors"] == p.counts["parse_errors"] == p.counts["unknown_sentences"] == 0


def test_heading_attitude_dvl_depth():
    lat = 30_000_000
    _, out = parse_stream(S.gyro_stream(5.0), latency_ns=lat, t_rx_shift_ns=lat)
    heads = [m for t, m in out if t == "/heading"]
    assert len(heads) == 50
    t = np.array([h.time_ns for h in heads])
    np.testing.assert_array_equal(t, S.T0_NS + np.arange(50) * 100_000_000)
    tr = S.truth((t - S.T0_NS) / 1e9)
    hd = np.array([h.heading_rad for h in heads])
    assert np.max(np.abs(np.angle(np.exp(1j * (hd - tr["heading"]))))) < math.radians(0.006)
    assert all(h.has_rate_of_turn and h.valid for h in heads)
    np.testing.assert_allclose([h.rate_of_turn_rad_s for h in heads], tr["rot"], atol=math.radians(0.006) / 60)

    _, out = parse_stream(S.fog_stream(3.0))
    att = [m for t, m in out if t == "/attitude/reference"]
    assert len(att) == 30
    tr = S.truth(np.arange(30) * 0.1)
    np.testing.assert_allclose([a.roll_rad for a in att], tr["roll"], atol=math.radians(0.0006))
    np.testing.assert_allclose([a.pitch_rad for a in att], tr["pitch"], atol=math.radians(0.0006))

    _, out = parse_stream(S.dvl_stream(5.0))
    dvl = [m for t, m in out if t == "/dvl"]
    water = [m for t, m in out if t == "/dvl/water"]
    depth = [m for t, m in out if t == "/depth"]
    assert len(dvl) == len(water) == len(depth) == 5
    tr = S.truth(np.arange(5.0))
    np.testing.assert_allclose([d.bottom_velocity_d.x for d in dvl], tr["vx"], atol=0.0005 * KNOT_MPS + 1e-9)
    np.testing.assert_allclose([d.bottom_velocity_d.y for d in dvl], tr["vy"], atol=0.0005 * KNOT_MPS + 1e-9)
    assert all(d.bottom_lock and d.water_lock for d in dvl)
    np.testing.assert_allclose([d.depth_m for d in depth], tr["depth"], atol=0.005)
    assert math.isnan(dvl[0].depth_m) and dvl[1].depth_m == pytest.approx(depth[0].depth_m)
    assert water[0].water_velocity_d.x == pytest.approx(tr["vx"][0] - 0.2 * KNOT_MPS, abs=1e-3)


def test_lone_hdt_rot_before_hdt_and_unknown_and_bad_sentences_are_counted():
    p = NmeaParser("g")
    fr = NmeaFramer()
    data = (_nmea("$HEHDT,10.0,T") + _nmea("$HEHDT,11.0,T") + _nmea("$HEROT,30.0,A") + _nmea("$HEROT,60.0,A")
            + _nmea("$HEHDT,12.0,T") + _nmea("$PASHR,1,2,3") + _nmea("$GPGSV,1,1,00")
            + b"$HEHDT,13.0,T*00\r\n" + b"$HEHDT,abc,T\r\n" + _nmea("$YXXDR,C,20.1,C,TEMP")
            + b"$HEHDT,\xff\xfe,T\r\n")
    out = p.feed(fr.feed(data), 0, 10**18)
    out += p.flush()
    h = [m for _, m in out]
    assert [round(math.degrees(x.heading_rad), 3) for x in h] == [10.0, 11.0, 12.0]
    assert not h[0].has_rate_of_turn
    assert h[1].rate_of_turn_rad_s == pytest.approx(math.radians(0.5))
    assert h[2].rate_of_turn_rad_s == pytest.approx(math.radians(1.0))  # ROT right before HDT
    assert p.counts["unknown_sentences"] == 3  # PASHR, GSV, XDR of temperature
    assert p.counts["checksum_errors"] == 1
    assert p.counts["parse_errors"] == 2


def test_nearest_day():
    day = 86_400 * 10**9
    d0 = 18_000 * day
    assert nearest_day(23 * 3600 * 10**9 + 59 * 60 * 10**9, d0 + day + 10**9) == d0 + 23 * 3600 * 10**9 + 59 * 60 * 10**9
    assert nearest_day(5 * 10**9, d0 - 10**9) == d0 + 5 * 10**9


# --------------------------------------------------------------------------- IMU


def test_imu_frames_with_noise_gaps_and_unsynced_counter_timing():
    n = 300
    t = S.T0_NS + np.arange(n) * 10_000_000
    rng = np.random.default_rng(3)
    gyro = rng.normal(0, 0.1, (n, 3))
    accel = rng.normal(0, 1, (n, 3))
    status = np.zeros(n, np.uint8)
    status[200:] = STATUS_TIME_NOT_SYNCED
    frames = encode_many(np.arange(n), t, gyro, accel, np.full(n, 21.5), status)
    L = len(frames) // n
    keep = [i for i in range(n) if not 50 <= i < 55]  # 5 frames lost by the device
    data = b"".join(frames[i * L:(i + 1) * L] + (rng.integers(0, 256, 7, dtype=np.uint8).tobytes() if i % 37 == 0 else b"")
                    for i in keep)
    p = ImuFrameDecoder(Context("imu", latency_ns=0, rate_hz=100.0))
    out = []
    for i in range(0, len(data), 61):
        out += p.feed(data[i:i + 61], 0, 0)
    assert len(out) == len(keep)
    assert p.counts()["dropped"] == 5
    got_t = np.array([m.time_ns for _, m in out])
    np.testing.assert_array_equal(got_t, t[keep])  # synced: exact; unsynced: from counter at 100 Hz
    g = np.array([[m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z] for _, m in out])
    np.testing.assert_allclose(g, gyro[keep], atol=0.5e-7 + 1e-12)
    a = np.array([[m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z] for _, m in out])
    np.testing.assert_allclose(a, accel[keep], atol=0.5e-6 + 1e-12)
    assert out[0][1].temperature_c == pytest.approx(21.5)
    assert [m.sequence for _, m in out] == keep


# --------------------------------------------------------------------------- clock


def test_clock_fits_offset_and_drift_and_ignores_jitter_outliers():
    rng = np.random.default_rng(11)
    true_off, drift = 1_700_000_000 * 10**9, 40e-6
    clk = Clock(true_off + 3 * 10**9, window=64, max_drift_ppm=500)  # host clock 3 s wrong
    mono0 = 5 * 10**12
    for k in range(120):
        mono = mono0 + k * 10**9 + int(rng.exponential(200_000))  # read delay, ~0.2 ms
        if k == 60:
            mono += 30_000_000  # one read delayed 30 ms
        utc = mono0 + k * 10**9 + true_off + int(drift * k * 10**9)
        assert clk.observe(mono, utc, "gnss-zda") is None
    m = mono0 + 130 * 10**9
    want = m + true_off + int(drift * 130 * 10**9)
    assert abs(clk.to_utc(m) - want) < 1_000_000  # within 1 ms after extrapolating 10 s
    assert clk.drift == pytest.approx(drift, abs=5e-6)
    assert clk.source == "gnss-zda" and clk.samples == 64
    msg = clk.message(m)
    assert msg.drift_ppb == pytest.approx(clk.drift * 1e9) and msg.offset_sd_ns < 1e6


def test_clock_step_needs_confirmation_and_pps_takes_over():
    off = 10**18
    clk = Clock(off, window=16)
    for k in range(10):
        clk.observe(k * 10**9, off + k * 10**9 + 60_000_000, "gnss-zda")
    # one wild time is an outlier, not a step
    assert clk.observe(10 * 10**9, off + 10 * 10**9 + 3600 * 10**9, "gnss-zda") is None
    assert abs(clk.to_utc(10 * 10**9) - (off + 10 * 10**9 + 60_000_000)) < 1_000_000
    # three consistent ones are a real step
    events = [clk.observe(k * 10**9, off + k * 10**9 + 7 * 10**9, "gnss-zda") for k in (11, 12, 13)]
    assert events[:2] == [None, None] and "stepped by +6.940" in events[2]
    assert abs(clk.to_utc(14 * 10**9) - (off + 21 * 10**9)) < 1_000_000
    # PPS edges 200 ms before the NMEA-implied second boundary name that second exactly
    for k in range(14, 20):
        assert clk.observe_pps(k * 10**9 - 60_000_000 + 1000)
    assert clk.source == "pps"
    assert abs(clk.to_utc(20 * 10**9 - 60_000_000) - (off + 27 * 10**9)) < 10_000


def test_host_source_until_gnss_and_bad_config_lines():
    clk = Clock(123)
    assert clk.to_utc(1000) == 1123 and not clk.synced
    with pytest.raises(ConfigError, match="devices.gnss.transport"):
        parse_config('[devices.gnss]\ntransport = "usb"\n', "t.toml")
    with pytest.raises(ConfigError, match="unknown key 'baud'"):
        parse_config('[devices.gnss]\ntransport = "serial"\nport = "/dev/x"\nbaud = 9600\n', "t.toml")
    with pytest.raises(ConfigError, match="nothing to record"):
        parse_config('[trial]\nname = "x"\n', "t.toml")
    with pytest.raises(ConfigError, match="not a multicast"):
        parse_config('[devices.a]\ntransport = "udp"\nport = 10110\ngroup = "10.0.0.1"\n', None)
    with pytest.raises(ConfigError, match="lever_arm_m"):
        parse_config('[devices.a]\ntransport = "tcp"\nhost = "h"\nport = 1\n[devices.a.mounting]\nlever_arm_m = [1, 2]\n', None)
    with pytest.raises(ConfigError, match="clock.source: 'imu' is not an nmea device"):
        parse_config('[clock]\nsource = "imu"\n[devices.imu]\ntransport = "udp"\nport = 1\nprotocol = "imu-frame"\n', None)
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_config("[devices", None)


def test_example_config_parses():
    from recorder.config import load_config

    cfg = load_config(pathlib.Path(__file__).parents[1] / "recorder" / "example_trial.toml")
    names = [d.name for d in cfg.devices]
    assert {"gnss", "imu", "dvl", "gyrocompass", "fog"} <= set(names)
    assert cfg.device("dvl").mounting.misalignment_rad[2] == pytest.approx(math.radians(2.6))
    info = cfg.dataset_info()
    assert info["mounting"]["dvl"]["misalignment_deg"][2] == pytest.approx(2.6)


# --------------------------------------------------------------------------- a mixed capture


def _cs(body: str, lower: bool = False) -> bytes:
    c = 0
    for ch in body.encode():
        c ^= ch
    return f"${body}*{c:02x}\r\n".encode() if lower else f"${body}*{c:02X}\r\n".encode()


UBX = bytes.fromhex("b562010710") + bytes(range(40)) + b"$$\r\n!!" + bytes.fromhex("a55a0129")  # binary on the line


def mixed_capture() -> bytes:
    """Sentences as receivers send them, the odd ones included, with binary between them."""
    return b"".join([
        _cs("GNGGA,235959.00,,,,,0,00,99.99,,,,,,"),                                   # no fix yet
        _cs("GPRMC,235959.00,V,,,,,,,121119,,,N"),                                   # void RMC
        UBX,
        _cs("GNZDA,000000.00,13,11,2019,00,00"),
        _cs("GNGGA,000000.00,3533.0000000,N,13948.0000000,E,5,12,1.1,3.0,M,36.7,M,2.0,0042"),  # RTK float
        _cs("GNGST,000000.00,,,,,0.5,0.4,"),                                          # partly empty GST
        _cs("GNRMC,000000.00,A,3533.0000000,N,13948.0000000,E,0.000,,131119,,,D", lower=True),  # no course
        _cs("PTNL,AVR,000000.00,+1.0,Yaw,-0.5,Tilt,,,1.2,3,1.0,12"),               # proprietary
        _cs("GPGSV,3,1,12,01,40,083,46,02,17,308,41,12,07,344,39,14,22,228,45"),
        b"!AIVDM,1,1,,A,13u?etPv2;0n:dDPwUM1U1Cb069D,0*24\r\n",                       # AIS
        _cs("HEHDT,,T"), _cs("HEROT,-12.5,V"),                                       # gyro not settled
        b"$HEHDT,359.99,T\r\n",                                                      # no checksum: accepted
        _cs("YXXDR,A,1.250,D,ROLL,A,-0.500,D,PTCH"),
        _cs("SDDBT,98.4,f,,M,,F"),                                                    # feet only
        _cs("VDVBW,,,V,1.000,-0.100,A"),                                              # bottom track only
    ])


def test_mixed_capture_golden():
    p = NmeaParser("dev", 0)
    fr = NmeaFramer()
    t_rx = 1_573_603_200 * 10**9 + 500_000_000  # 2019-11-13 00:00:00.5
    out = []
    for i in range(0, len(mixed_capture()), 17):
        out += p.feed(fr.feed(mixed_capture()[i:i + 17]), 0, t_rx)
    out += p.flush()
    by = {}
    for topic, m in out:
        by.setdefault(topic, []).append(m)
    fixes = by["/gnss/fix"]
    assert [f.quality for f in fixes] == [0, 5]
    assert math.isnan(fixes[0].latitude_deg) and fixes[0].satellites == 0
    assert fixes[0].time_ns == 1_573_603_199 * 10**9  # 23:59:59 of the day before, not the day after
    f = fixes[1]
    assert f.time_ns == 1_573_603_200 * 10**9
    assert f.latitude_deg == pytest.approx(35.55) and f.longitude_deg == pytest.approx(139.8)
    assert f.correction_age_s == pytest.approx(2.0) and f.height_m == pytest.approx(39.7)
    assert (f.sd_north_m, f.sd_east_m) == pytest.approx((0.5, 0.4)) and math.isnan(f.sd_down_m)
    (v,) = by["/gnss/velocity"]  # the void RMC gives none
    assert v.speed_mps == 0.0 and math.isnan(v.course_rad)
    heads = by["/heading"]
    assert len(heads) == 2
    assert not heads[0].valid and heads[0].has_rate_of_turn and heads[0].rate_of_turn_rad_s == pytest.approx(math.radians(-12.5) / 60)
    assert heads[1].valid and heads[1].heading_rad == pytest.approx(math.radians(359.99))
    (a,) = by["/attitude/reference"]
    assert (a.roll_rad, a.pitch_rad) == pytest.approx((math.radians(1.25), math.radians(-0.5)))
    (d,) = by["/depth"]
    assert d.depth_m == pytest.approx(98.4 * 0.3048)
    (dv,) = by["/dvl"]
    assert dv.bottom_lock and not dv.water_lock and dv.bottom_velocity_d.x == pytest.approx(1852 / 3600)
    assert p.counts["unknown_sentences"] == 3  # PTNL, GSV, AIS
    assert p.counts["checksum_errors"] == 0
    assert p.counts["parse_errors"] == 1  # the "$" line inside the binary block
    assert fr.garbage_bytes > 30 and fr.half_sentences >= 1  # the binary block (its "$" and "!" start fake sentences)


def test_truncated_captures_never_raise_and_lose_only_the_cut():
    data = mixed_capture()
    rng = np.random.default_rng(12)
    for cut in [len(data)] + sorted(rng.integers(1, len(data), 25).tolist()):
        p, fr = NmeaParser("dev", 0), NmeaFramer()
        out = p.feed(fr.feed(data[:cut]), 0, 1_573_603_200 * 10**9) + p.flush()
        # a cut capture gives a prefix of the full one's messages (the GGA whose GST was cut is
        # emitted without it, so compare the kinds of message and their order)
        kinds = [t for t, _ in out]
        assert kinds == [t for t, _ in p_full_kinds(data)][:len(kinds)]


def p_full_kinds(data: bytes):
    p, fr = NmeaParser("dev", 0), NmeaFramer()
    return p.feed(fr.feed(data), 0, 1_573_603_200 * 10**9) + p.flush()
