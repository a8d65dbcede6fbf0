"""The virtual devices' wire formats: NMEA sentences (checksums, values back through pynmea2) and IMU frames."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pynmea2
import pytest

import sim
from schemas import imu_frame
from sim import wire

KN = wire.KNOT_MPS


@pytest.fixture(scope="module")
def result(sim_result):
    return sim_result("tokyo-bay-clean", seed=1, duration_s=60.0)


@pytest.fixture(scope="module")
def streams(result):
    return sim.trial_wire(result)


def _parse(payload: bytes):
    assert payload.endswith(b"\r\n") and payload.count(b"\r\n") == 1
    assert wire.checksum_ok(payload)
    return pynmea2.parse(payload.decode("ascii").strip(), check=True)


def test_devices_counts_and_timing(result, streams):
    assert set(streams) == {"gnss", "imu", "dvl", "gyrocompass", "fog"}
    assert len(streams["imu"]) == 6000 and len(streams["fog"]) == 300
    assert len(streams["gyrocompass"]) == 600  # HDT + ROT at 5 Hz
    assert streams["gnss"].kinds.count("ZDA") == 60 and streams["gnss"].kinds.count("GGA") == 300
    w = result.scenario["wire"]
    for dev, s in streams.items():
        assert len(s.t_ns) == len(s.payloads) == len(s.t_valid_ns) == len(s.kinds) == len(s.rows)
        assert np.all(np.diff(s.t_ns) >= 0), dev
        lat = (s.t_ns - s.t_valid_ns) / 1e9
        assert lat.min() == pytest.approx(w[f"{dev}_latency_s"], abs=1e-9)
        assert lat.max() < w[f"{dev}_latency_s"] + 0.05  # a whole epoch of sentences fits on the line


def test_every_sentence_has_a_valid_checksum_and_parses(streams):
    for dev in ("gnss", "dvl", "gyrocompass", "fog"):
        for payload, kind in zip(streams[dev].payloads, streams[dev].kinds):
            assert _parse(payload).sentence_type == kind
    assert not wire.checksum_ok(b"$GPHDT,10.00,T*00\r\n")


def test_gnss_values_back_to_wire_precision(result, streams):
    fix, vel = result.streams["gnss_fix"], result.streams["gnss_vel"]
    s = streams["gnss"]
    for payload, kind, row, tv in zip(s.payloads, s.kinds, s.rows, s.t_valid_ns):
        m = _parse(payload)
        when = dt.datetime.fromtimestamp(int(tv) // 10**9, dt.timezone.utc)
        if kind in ("GGA", "RMC", "ZDA", "GST"):
            assert m.timestamp.strftime("%H%M%S") == f"{when:%H%M%S}"
        if kind in ("GGA", "RMC"):
            assert m.latitude == pytest.approx(np.rad2deg(fix["lat_rad"][row]), abs=1e-9)
            assert m.longitude == pytest.approx(np.rad2deg(fix["lon_rad"][row]), abs=1e-9)
        if kind == "GGA":
            assert int(m.gps_qual) == 4 and int(m.num_sats) == fix["satellites"][row]
            assert float(m.altitude) + float(m.geo_sep) == pytest.approx(fix["height_m"][row], abs=1e-3)
            assert float(m.horizontal_dil) == pytest.approx(fix["hdop"][row], abs=0.05)
        elif kind == "RMC":
            assert m.status == "A" and m.datestamp == when.date()
            assert float(m.spd_over_grnd) * KN == pytest.approx(vel["speed_mps"][row], abs=0.0005 * KN + 1e-9)
            assert float(m.true_course) == pytest.approx(np.rad2deg(vel["course_rad"][row]), abs=0.005 + 1e-9)
        elif kind == "VTG":
            assert float(m.spd_over_grnd_kmph) / 3.6 == pytest.approx(vel["speed_mps"][row], abs=0.0005 / 3.6 + 1e-9)
        elif kind == "ZDA":
            assert (m.year, m.month, m.day) == (when.year, when.month, when.day)
        elif kind == "GST":
            assert float(m.std_dev_latitude) == pytest.approx(fix["sd_n_m"][row], abs=5e-4)
            assert float(m.std_dev_altitude) == pytest.approx(fix["sd_d_m"][row], abs=5e-4)


def test_gyrocompass_fog_dvl_values(result, streams):
    h = result.streams["heading"]
    for payload, kind, row in zip(streams["gyrocompass"].payloads, streams["gyrocompass"].kinds, streams["gyrocompass"].rows):
        m = _parse(payload)
        if kind == "HDT":
            d = (float(m.heading) - np.rad2deg(h["heading_rad"][row]) + 180) % 360 - 180
            assert abs(d) <= 0.005 + 1e-9
        else:
            assert float(m.rate_of_turn) == pytest.approx(np.rad2deg(h["rot_rad_s"][row]) * 60, abs=0.005 + 1e-9)
    a = result.streams["attitude_ref"]
    for payload, row in zip(streams["fog"].payloads, streams["fog"].rows):
        m = _parse(payload)
        t = {m.get_transducer(i).id: float(m.get_transducer(i).value) for i in range(m.num_transducers)}
        assert t["PITCH"] == pytest.approx(np.rad2deg(a["pitch_rad"][row]), abs=0.0005 + 1e-9)
        assert t["ROLL"] == pytest.approx(np.rad2deg(a["roll_rad"][row]), abs=0.0005 + 1e-9)
    d, dep = result.streams["dvl"], result.streams["depth"]
    for payload, kind, row in zip(streams["dvl"].payloads, streams["dvl"].kinds, streams["dvl"].rows):
        m = _parse(payload)
        if kind == "VBW":
            assert m.data_validity_grnd_spd == "A" and m.data_validity_water_spd == "A"
            assert float(m.lon_grnd_spd) * KN == pytest.approx(d["v_d"][row, 0], abs=0.0005 * KN + 1e-9)
            assert float(m.trans_grnd_spd) * KN == pytest.approx(d["v_d"][row, 1], abs=0.0005 * KN + 1e-9)
            assert float(m.lon_water_spd) * KN == pytest.approx(d["water_v_d"][row, 0], abs=0.0005 * KN + 1e-9)
        elif kind == "VHW":
            assert float(m.water_speed_knots) * KN == pytest.approx(d["water_v_d"][row, 0], abs=0.0005 * KN + 1e-9)
        elif kind == "DPT":
            assert float(m.depth) == pytest.approx(dep["depth_m"][row], abs=0.005 + 1e-9)
            assert float(m.offset) == pytest.approx(3.0)
        elif kind == "DBT":
            assert float(m.depth_meters) == pytest.approx(dep["depth_m"][row], abs=0.005 + 1e-9)
            assert float(m.depth_feet) * wire.FOOT_M == pytest.approx(dep["depth_m"][row], abs=0.005 * wire.FOOT_M + 1e-9)


def test_imu_frames_decode_to_the_samples(result, streams):
    s = result.streams["imu"]
    frames = streams["imu"].payloads
    assert all(len(f) == imu_frame.FRAME_LENGTH for f in frames)
    scanner = imu_frame.FrameScanner()
    assert len(scanner.feed(streams["imu"].data())) == len(frames) and scanner.garbage_bytes == 0
    for i in (0, 1, 2999, 5999):
        d = imu_frame.decode(frames[i])
        assert d.counter == s["sequence"][i]
        assert d.time_ns == s["t_ns"][i] == streams["imu"].t_valid_ns[i]
        np.testing.assert_allclose(d.gyro, s["omega_ib_b"][i], atol=0.5e-7 + 1e-15)
        np.testing.assert_allclose(d.accel, s["f_ib_b"][i], atol=0.5e-6 + 1e-15)
        assert d.temperature_c == pytest.approx(s["temperature_c"][i], abs=0.005 + 1e-9)


def test_no_bottom_lock_sends_status_v():
    profile = [[0.0, 300.0]]
    r = sim.simulate("tokyo-bay-clean", 1, 5.0, overrides={"sea.depth_profile": profile})
    s = wire.dvl_wire(r)
    vbw = [_parse(p) for p, k in zip(s.payloads, s.kinds) if k == "VBW"]
    assert len(vbw) == 5
    for m in vbw:
        assert m.data_validity_grnd_spd == "V" and m.lon_grnd_spd is None and m.data_validity_water_spd == "A"


def test_field_formatting_edges():
    # minutes that round up to 60 carry into the degrees
    assert wire.ddmm(35.99999999999, True) == ("3600.0000000", "N")
    assert wire.ddmm(-139.5, False) == ("13930.0000000", "W")
    assert wire.ddmm(-0.25, True) == ("0015.0000000", "S")
    # time of day rounds to 0.01 s and wraps at midnight; the date follows the same rounding
    t = int(dt.datetime(2020, 12, 31, 23, 59, 59, 996000, tzinfo=dt.timezone.utc).timestamp() * 1e9)
    assert wire.hhmmss(t) == "000000.00"
    assert _parse(wire.zda(t)).day == 1
    m = _parse(wire.gga(t, -33.5, -70.25, 10.0, 30.0))
    assert m.lat_dir == "S" and m.lon_dir == "W" and m.latitude == pytest.approx(-33.5)
    assert wire.hdt(359.996).startswith(b"$HEHDT,0.00,T*")
    assert wire.rot(-12.3456).startswith(b"$HEROT,-12.35,A*")
    assert _parse(wire.vbw(float("nan"), 0.0, 1.0, 0.5, water_valid=True)).data_validity_water_spd == "V"


def test_static_trial_has_only_the_imu_on_the_wire():
    r = sim.simulate("static", 1, 2.0)
    w = sim.trial_wire(r)
    assert set(w) == {"imu"} and len(w["imu"]) == 200
