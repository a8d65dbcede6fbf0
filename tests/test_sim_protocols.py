"""The simulator's devices speaking vendor protocols: ``[wire] dvl_protocol = "pd0"``, ``imu_protocol = "xsens"``."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.dataset import DatasetReader
from sim import simulate, write_trial
from sim.errors import ScenarioError
from sim.wire import trial_wire
from tests._protocol_harness import decode_reads


@pytest.mark.parametrize("coordinates", ["instrument", "ship"])
def test_simulated_pd0_dvl_round_trip(tmp_path, coordinates):
    """simulate -> PD0 bytes (/raw/dvl) -> recorder.protocols.pd0 -> /dvl equals the simulated DVL to PD0 precision."""
    result = simulate("tokyo-bay", 3, 40.0, overrides={"wire.dvl_protocol": "pd0",
                                                       "wire.dvl_pd0_coordinates": coordinates})
    s = result.streams["dvl"]
    out = tmp_path / "t.mcap"
    write_trial(result, out)
    dvl, raw = [], b""
    for topic, msg, _rec in DatasetReader(out).decoded(["/dvl", "/raw/dvl"]):
        if topic == "/dvl":
            dvl.append(msg)
        else:
            raw += msg.data
    assert len(dvl) == len(s["t_ns"]) == 40
    assert [m.time_ns for m in dvl] == s["t_ns"].tolist()  # receive time minus the latency: the time of validity
    lock = np.array([m.bottom_lock for m in dvl])
    assert lock.tolist() == s["bottom_lock"].tolist() and lock.any()
    frame = 0 if coordinates == "instrument" else 1
    assert {m.velocity_frame for m in dvl} == {frame}
    v = np.array([[m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z] for m in dvl])
    assert np.max(np.abs(v[lock] - s["v_d"][lock])) <= 0.0005 + 1e-12  # 1 mm/s counts
    wl = np.array([m.water_lock for m in dvl])
    assert wl.tolist() == s["water_lock"].tolist()
    vw = np.array([[m.water_velocity_d.x, m.water_velocity_d.y, m.water_velocity_d.z] for m in dvl])
    assert np.max(np.abs(vw[wl] - s["water_v_d"][wl]), initial=0) <= 0.0005 + 1e-12
    depth = np.array([m.depth_m for m in dvl])
    assert np.max(np.abs(depth[lock] - s["depth_m"][lock])) <= 0.005 + 1e-9  # 1 cm
    head = result.streams["heading"]
    h = np.interp(s["t_ns"], head["t_ns"], np.unwrap(head["heading_rad"])) % (2 * np.pi)
    dh = np.angle(np.exp(1j * (np.array([m.heading_rad for m in dvl]) - h)))
    assert np.max(np.abs(dh)) <= np.radians(0.005) + 1e-12  # 0.01 deg
    # the raw bytes are the wire stream, and decode again to the same messages
    assert raw == trial_wire(result)["dvl"].data()
    dec, again, _ = decode_reads("pd0", [raw[i : i + 100] for i in range(0, len(raw), 100)],
                                 options={"time": "rtc"})
    assert dec.counts()["checksum_errors"] == 0 and dec.counts()["garbage_bytes"] == 0
    assert [m.ensemble for _t, m in again] == list(range(1, 41))
    assert max(abs(m.time_ns - t) for (_t, m), t in zip(again, s["t_ns"].tolist())) <= 5_000_000  # RTC 0.01 s


def test_unknown_dvl_protocol_is_one_clear_error(tmp_path):
    result = simulate("tokyo-bay", 3, 5.0, overrides={"wire.dvl_protocol": "pd9"})
    with pytest.raises(ScenarioError, match="wire.dvl_protocol: expected one of nmea, pd0, got 'pd9'"):
        write_trial(result, tmp_path / "t.mcap")


def test_simulated_xsens_imu_round_trip(tmp_path):
    """simulate -> Xsens MTData2 (/raw/imu) -> recorder.protocols.xsens -> /imu equals the simulated IMU to float32."""
    result = simulate("tokyo-bay", 4, 20.0, overrides={"wire.imu_protocol": "xsens"})
    s = result.streams["imu"]
    out = tmp_path / "t.mcap"
    write_trial(result, out)
    imu, raw = [], b""
    for topic, msg, _rec in DatasetReader(out).decoded(["/imu", "/raw/imu"]):
        if topic == "/imu":
            imu.append(msg)
        else:
            raw += msg.data
    assert len(imu) == len(s["t_ns"]) == 2000
    assert [m.time_ns for m in imu] == s["t_ns"].tolist()
    seq = np.array([m.sequence for m in imu], dtype=np.int64)  # the 16-bit PacketCounter, unwrapped
    assert np.array_equal(seq - seq[0], s["sequence"] - s["sequence"][0])
    w = np.array([[m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z] for m in imu])
    f = np.array([[m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z] for m in imu])
    assert np.allclose(w, s["omega_ib_b"], rtol=6e-8, atol=1e-12)
    assert np.allclose(f, s["f_ib_b"], rtol=6e-8, atol=1e-12)
    assert np.allclose([m.temperature_c for m in imu], s["temperature_c"], rtol=6e-8)
    assert raw == trial_wire(result)["imu"].data()
    dec, again, _ = decode_reads("xsens", [raw[i : i + 500] for i in range(0, len(raw), 500)])
    assert len(again) == 2000 and dec.counts()["dropped"] == 0 and dec.counts()["checksum_errors"] == 0


def test_unknown_imu_protocol_is_one_clear_error(tmp_path):
    result = simulate("tokyo-bay", 3, 2.0, overrides={"wire.imu_protocol": "vn100"})
    with pytest.raises(ScenarioError, match="wire.imu_protocol: expected frame or xsens, got 'vn100'"):
        write_trial(result, tmp_path / "t.mcap")
