"""GNSS receivers' binary protocols: u-blox UBX (pyubx2) and Septentrio SBF (pysbf2).

Decoders against the encoders beside them (both built by the vendor parsers' own message
builders), cut anywhere, with noise and bad checksums; an import; and a recording of the
simulator's UBX receiver through a virtual serial device, checked to wire precision.
"""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import col, read_topics, record_devices, vec

import sim
from recorder import protocols
from recorder.log_import import import_logs
from recorder.processor import RAW_PIN_MAX_NS
from recorder.protocols import sbf, ubx
from recorder.protocols.nmea import gga
from sim.devices import PtyDevice

T0 = 1_603_846_800 * 10**9  # 2020-10-28T01:00:00Z


def _feed(dec, data: bytes, piece: int, t_rx: int = T0):
    out = []
    for i in range(0, len(data), piece):
        out += dec.feed(data[i:i + piece], i, t_rx)
    return out + dec.flush()


def _fixes(n: int, rng):
    rows = []
    for k in range(n):
        rows.append(dict(t=T0 + k * 200_000_000 + int(rng.integers(0, 10**6)), lat=35.5 + rng.uniform(-0.1, 0.1),
                         lon=139.8 + rng.uniform(-0.1, 0.1), h=rng.uniform(30, 50), n=36.7,
                         v=(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-0.1, 0.1)),
                         cog=rng.uniform(0, 360), q=int(rng.choice([1, 2, 4, 5, 6]))))
    return rows


@pytest.mark.parametrize("piece", [1, 7, 100, 4096])
def test_ubx_nav_pvt_to_fix_and_velocity_cut_anywhere(piece):
    rng = np.random.default_rng(5)
    rows = _fixes(40, rng)
    data = b"".join(ubx.nav_pvt(r["t"], r["lat"], r["lon"], r["h"], r["n"], quality=r["q"], satellites=17,
                                sd_h_m=0.05, sd_v_m=0.08, vel_ned_mps=r["v"], course_deg=r["cog"]) for r in rows)
    seen = []
    dec = protocols.decoder("ubx", protocols.Context("gnss", latency_ns=20_000_000,
                                                     observe_time=lambda *a: seen.append(a)))
    out = _feed(dec, data, piece)
    fixes = [m for t, m in out if t == "/gnss/fix"]
    vels = [m for t, m in out if t == "/gnss/velocity"]
    assert len(fixes) == len(vels) == 40 and dec.counts()["garbage_bytes"] == 0
    assert [f.time_ns for f in fixes] == [r["t"] for r in rows]
    assert np.max(np.abs([f.latitude_deg - r["lat"] for f, r in zip(fixes, rows)])) <= 0.5e-7
    assert np.max(np.abs([f.longitude_deg - r["lon"] for f, r in zip(fixes, rows)])) <= 0.5e-7
    assert np.max(np.abs([f.height_m - r["h"] for f, r in zip(fixes, rows)])) <= 0.0005 + 1e-12
    assert all(abs(f.geoid_separation_m - 36.7) < 0.0011 for f in fixes)
    assert [f.quality for f in fixes] == [r["q"] for r in rows] and not any(f.invalid for f in fixes)
    assert all(f.satellites == 17 and math.isnan(f.hdop) for f in fixes)
    assert all(abs(math.hypot(f.sd_north_m, f.sd_east_m) - 0.05) < 1e-12 and f.sd_down_m == 0.08 for f in fixes)
    v = np.array([[m.v_n.x, m.v_n.y, m.v_n.z] for m in vels])
    np.testing.assert_allclose(v, [r["v"] for r in rows], rtol=0, atol=0.0005 + 1e-12)
    course = np.degrees([m.course_rad for m in vels])
    assert np.max(np.abs((course - [r["cog"] for r in rows] + 180) % 360 - 180)) <= 0.6e-5
    assert [s[1] for s in seen] == [r["t"] + 20_000_000 for r in rows]  # clock: receive = validity + latency


def test_ubx_no_fix_is_kept_invalid_noise_and_bad_checksums_are_counted():
    good = ubx.nav_pvt(T0, 35.5, 139.8, 40.0, 36.7, quality=4)
    nofix = ubx.nav_pvt(T0 + 10**9, 0.0, 0.0, 0.0, 0.0, quality=0)
    bad = bytearray(good)
    bad[30] ^= 0x55
    data = b"\x00\xb5noise\xb5" + good + bytes(bad) + b"$GPTXT,01,01,02,hello*00\r\n" + nofix + good
    dec = protocols.decoder("ubx", protocols.Context("gnss"))
    out = _feed(dec, data, 13)
    fixes = [m for t, m in out if t == "/gnss/fix"]
    assert [f.invalid for f in fixes] == [False, True, False] and fixes[1].quality == 0
    assert [t for t, _ in out].count("/gnss/velocity") == 2  # a no-fix epoch has no velocity
    c = dec.counts()
    assert c["checksum_errors"] == 1 and c["garbage_bytes"] > 0 and c["messages"] == 5


def test_ubx_port_with_nmea_when_asked():
    data = ubx.nav_pvt(T0, 35.5, 139.8, 40.0, 36.7) + gga(T0, 35.5, 139.8, 3.3, 36.7)
    dec = protocols.decoder("ubx", protocols.Context("gnss", options={"nmea": True}))
    out = _feed(dec, data, 9)
    fixes = [m for t, m in out if t == "/gnss/fix"]
    assert len(fixes) == 2 and abs(fixes[0].latitude_deg - fixes[1].latitude_deg) < 1e-7
    assert dec.counts()["garbage_bytes"] == 0


def test_ubx_esf_raw_and_esf_meas_to_imu():
    rng = np.random.default_rng(2)
    gyro = rng.uniform(-0.5, 0.5, (30, 3))
    acc = rng.uniform(-12, 12, (30, 3))
    data = b"".join(ubx.esf_raw([(5000 + 10 * (3 * k + j), gyro[3 * k + j], acc[3 * k + j], 31.25)
                                 for j in range(3)]) for k in range(10))
    dec = protocols.decoder("ubx", protocols.Context("imu", latency_ns=5_000_000))
    out = _feed(dec, data, 50)
    imu = [m for t, m in out if t == "/imu"]
    assert len(imu) == 30 and dec.counts()["parse_errors"] == 0
    np.testing.assert_allclose(vec([(m, 0) for m in imu], "angular_velocity_b"), gyro, rtol=0,
                               atol=math.radians(2.0 ** -13) + 1e-15)
    np.testing.assert_allclose(vec([(m, 0) for m in imu], "specific_force_b"), acc, rtol=0, atol=2.0 ** -11 + 1e-15)
    assert all(m.temperature_c == 31.25 for m in imu)
    assert [m.sequence for m in imu] == [5000 + 10 * i for i in range(30)]
    # the first sample at its receive time minus the latency, the others 10 ms apart by their tags
    assert [m.time_ns for m in imu] == [T0 - 5_000_000 + 10_000_000 * i for i in range(30)]
    import struct

    from pyubx2 import GET, UBXMessage

    words = b"".join(struct.pack("<I", (k << 24) | (v & 0xFFFFFF))
                     for k, v in ((14, 4096), (13, -4096), (5, 0), (16, 1024), (17, 0), (18, -10240)))
    meas = UBXMessage("ESF", "ESF-MEAS", GET, payload=struct.pack("<IHH", 777, 6 << 11, 0) + words).serialize()
    assert [t for t, _ in _feed(protocols.decoder("ubx", protocols.Context("imu")), meas, 64)] == []  # off by default
    out = _feed(protocols.decoder("ubx", protocols.Context("imu", options={"esf_meas": True})), meas, 64)
    (m,) = [m for _, m in out]
    assert (m.angular_velocity_b.x, m.angular_velocity_b.y) == (math.radians(1.0), -math.radians(1.0))
    assert (m.specific_force_b.x, m.specific_force_b.z, m.sequence) == (1.0, -10.0, 777)


def test_sbf_pvt_geodetic_and_att_euler():
    rng = np.random.default_rng(8)
    rows = _fixes(20, rng)
    for r in rows:
        r["t"] -= r["t"] % 1_000_000  # SBF's TOW is in ms
        r["q"] = int(rng.choice([1, 2, 4, 5]))
    data = b"".join(sbf.pvt_geodetic(r["t"], r["lat"], r["lon"], r["h"], r["n"], quality=r["q"], satellites=21,
                                     sd_h_m=0.04, sd_v_m=0.06, vel_ned_mps=r["v"], course_deg=r["cog"])
                    + sbf.att_euler(r["t"], r["cog"], 1.5, -2.25, 0.75) for r in rows)
    bad = bytearray(sbf.pvt_geodetic(T0, 35.0, 139.0, 1.0, 1.0))
    bad[40] ^= 1
    data = bytes(bad) + data
    seen = []
    dec = protocols.decoder("sbf", protocols.Context("gnss", observe_time=lambda *a: seen.append(a[1])))
    out = _feed(dec, data, 11)
    fixes = [m for t, m in out if t == "/gnss/fix"]
    vels = [m for t, m in out if t == "/gnss/velocity"]
    heads = [m for t, m in out if t == "/heading"]
    atts = [m for t, m in out if t == "/attitude/reference"]
    assert len(fixes) == len(vels) == len(heads) == len(atts) == 20
    assert dec.counts()["checksum_errors"] == 1
    assert [f.time_ns for f in fixes] == [r["t"] for r in rows] == seen
    assert np.max(np.abs([f.latitude_deg - r["lat"] for f, r in zip(fixes, rows)])) < 1e-12
    assert np.max(np.abs([f.height_m - r["h"] for f, r in zip(fixes, rows)])) < 1e-9
    assert [f.quality for f in fixes] == [r["q"] for r in rows]
    assert all(abs(math.hypot(f.sd_north_m, f.sd_east_m) - 0.04) < 0.005 and abs(f.sd_down_m - 0.06) < 0.005
               for f in fixes)
    np.testing.assert_allclose([[m.v_n.x, m.v_n.y, m.v_n.z] for m in vels], [r["v"] for r in rows], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.degrees([h.heading_rad for h in heads]), [r["cog"] for r in rows], rtol=0, atol=1e-4)
    assert all(h.valid and h.has_rate_of_turn and abs(h.rate_of_turn_rad_s - math.radians(0.75)) < 1e-9 for h in heads)
    assert all(abs(math.degrees(a.roll_rad) + 2.25) < 1e-6 and abs(math.degrees(a.pitch_rad) - 1.5) < 1e-6 for a in atts)


def test_import_ubx_and_sbf_logs(tmp_path):
    for name, enc in (("ubx", ubx.nav_pvt), ("sbf", sbf.pvt_geodetic)):
        log = tmp_path / f"rx.{name}"
        log.write_bytes(b"".join(enc(T0 + k * 10**9, 35.5, 139.8, 40.0, 36.7) for k in range(30)))
        r = import_logs(name, [log], tmp_path / f"{name}.mcap", device="gnss")
        topics = read_topics(tmp_path / f"{name}.mcap")
        assert [m.time_ns for m, _ in topics["/gnss/fix"]] == [T0 + k * 10**9 for k in range(30)]
        assert b"".join(m.data for m, _ in topics["/raw/gnss"]) == log.read_bytes()
        assert r.time_form == "none" and r.counts["checksum_errors"] == 0


# --------------------------------------------------------------------------- a recording


SPEED = 10.0
DURATION_S = 60.0


def test_a_ubx_receiver_records_end_to_end(tmp_path):
    result = sim.simulate("tokyo-bay", seed=4, duration_s=DURATION_S, overrides={"wire.gnss_protocol": "ubx"})
    wire = sim.trial_wire(result)
    assert set(wire["gnss"].kinds) == {"NAV-PVT"}
    dev = PtyDevice(wire["gnss"], name="gnss", speed=SPEED, directory=str(tmp_path))
    imu = PtyDevice(wire["imu"], name="imu", speed=SPEED, directory=str(tmp_path))
    config = tmp_path / "trial.toml"
    latency = result.scenario["wire"]["gnss_latency_s"]
    config.write_text(f"""
[clock]
source = "gnss"
max_drift_ppm = 2e7
max_step_s = 2.0
[devices.gnss]
transport = "serial"
port = "{dev.path}"
protocol = "ubx"
latency_s = {latency!r}
[devices.imu]
transport = "serial"
port = "{imu.path}"
protocol = "imu-frame"
rate_hz = 100
""")
    out = tmp_path / "ubx.mcap"
    rc, _, stderr = record_devices(config, out, {"gnss": dev, "imu": imu}, DURATION_S / SPEED + 30)
    assert rc == 0, stderr.decode()
    topics = read_topics(out)
    fix, vel = result.streams["gnss_fix"], result.streams["gnss_vel"]
    f, v = topics["/gnss/fix"], topics["/gnss/velocity"]
    assert len(f) == len(fix["t_ns"]) == len(v) == len(topics["/gnss/location"])
    np.testing.assert_array_equal(col(f, "time_ns"), fix["t_ns"])
    np.testing.assert_allclose(col(f, "latitude_deg"), np.rad2deg(fix["lat_rad"]), rtol=0, atol=0.51e-7)
    np.testing.assert_allclose(col(f, "longitude_deg"), np.rad2deg(fix["lon_rad"]), rtol=0, atol=0.51e-7)
    np.testing.assert_allclose(col(f, "height_m"), fix["height_m"], rtol=0, atol=0.00051)
    np.testing.assert_allclose(col(f, "geoid_separation_m"), fix["geoid_separation_m"], rtol=0, atol=0.0011)
    np.testing.assert_array_equal(col(f, "quality"), fix["quality"])
    np.testing.assert_array_equal(col(f, "satellites"), fix["satellites"])
    np.testing.assert_allclose(np.hypot(col(f, "sd_north_m"), col(f, "sd_east_m")), np.hypot(fix["sd_n_m"], fix["sd_e_m"]),
                               rtol=0, atol=0.00051)
    np.testing.assert_allclose(col(f, "sd_down_m"), fix["sd_d_m"], rtol=0, atol=0.00051)
    np.testing.assert_array_equal(col(v, "time_ns"), vel["t_ns"])
    np.testing.assert_allclose(vec(v, "v_n"), vel["v_n"], rtol=0, atol=0.00051)
    assert b"".join(m.data for m, _ in topics["/raw/gnss"]) == wire["gnss"].data()
    clock = [m for m, _ in topics["/recorder/clock"]]
    assert clock[-1].source.startswith("gnss-ubx")  # NAV-PVT disciplined the clock
    np.testing.assert_array_equal(col(topics["/imu"], "time_ns"), result.streams["imu"]["t_ns"])
    # the simulated trial is in 2020, this host's clock years later: at the first GNSS time the
    # clock steps back by more than a host clock could be wrong by (RAW_PIN_MAX_NS); the raw log
    # times never go back, they run that far ahead of the receive times from there on
    for name in ("gnss", "imu"):
        log = np.array([t for _, t in topics[f"/raw/{name}"]])
        rx = np.array([m.time_ns for m, _ in topics[f"/raw/{name}"]])
        assert np.all(np.diff(log) >= 0), name
        offset = log - rx
        assert offset[0] == 0 and offset[-1] > RAW_PIN_MAX_NS, name
        late = offset[len(offset) // 2:]
        assert np.all(late == late[0]), name  # one constant offset once the clock is GNSS time
    notes = " ".join(m.message for m, _ in topics["/recorder/diagnostics"])
    assert "log times run" in notes and "ahead of receive times" in notes
    # reparse finds the ubx decoder in the registry and reproduces the parsed channels byte for byte
    from recorder.reparse import reparse
    from schemas.dataset import DatasetReader

    reparse(out, tmp_path / "again.mcap")

    def parsed(path):
        return [(t, raw.data) for t, _, raw in DatasetReader(path).decoded() if t in ("/gnss/fix", "/gnss/velocity", "/imu")]

    assert parsed(tmp_path / "again.mcap") == parsed(out)


def test_protocol_options_in_the_config_reach_the_decoder():
    from recorder.clock import Clock
    from recorder.config import parse_config
    from recorder.errors import ConfigError
    from recorder.processor import Processor

    cfg = parse_config('[devices.gnss]\ntransport = "udp"\nport = 1\nprotocol = "ubx"\n'
                       '[devices.gnss.protocol_options]\nnmea = true\n')
    assert cfg.devices[0].protocol_options == {"nmea": True}
    out = []
    p = Processor(cfg, Clock(T0), lambda topic, m, t: out.append(topic), write_bookkeeping=False)
    p.data("gnss", 1, ubx.nav_pvt(T0, 35.5, 139.8, 40.0, 36.7) + gga(T0, 35.5, 139.8, 3.3, 36.7))
    p.close(2)
    assert out.count("/gnss/fix") == 2  # the GGA between the UBX frames too, as asked
    with pytest.raises(ConfigError, match="protocol_options: expected a table"):
        parse_config('[devices.gnss]\ntransport = "udp"\nport = 1\nprotocol_options = 3\n')
    with pytest.raises(ConfigError, match=r"protocol: expected one of .*nmea.*ubx.*got 'pd9'"):
        parse_config('[devices.gnss]\ntransport = "udp"\nport = 1\nprotocol = "pd9"\n')


def test_the_simulators_sbf_receiver_decodes_back():
    result = sim.simulate("tokyo-bay", seed=2, duration_s=10.0, overrides={"wire.gnss_protocol": "sbf"})
    wire = sim.trial_wire(result)["gnss"]
    assert set(wire.kinds) == {"PVTGeodetic"}
    out = _feed(protocols.decoder("sbf", protocols.Context("gnss")), wire.data(), 333)
    fixes = [m for t, m in out if t == "/gnss/fix"]
    fix = result.streams["gnss_fix"]
    np.testing.assert_array_equal([f.time_ns for f in fixes], fix["t_ns"])  # on whole ms already
    np.testing.assert_allclose([f.latitude_deg for f in fixes], np.rad2deg(fix["lat_rad"]), rtol=0, atol=1e-12)
    np.testing.assert_allclose([f.height_m for f in fixes], fix["height_m"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal([f.quality for f in fixes], fix["quality"])
