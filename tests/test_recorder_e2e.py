"""End to end, as at sea: the default trial through virtual devices into `seatrial record`.

Three minutes of the simulated tokyo-bay trial are played at 20 times real
rate through five virtual devices - GNSS and IMU on pseudo-terminals, the
gyrocompass as IEC 61162-450 UDP, the DVL as UDP multicast, the FOG through
pyserial's ``socket://`` URL - into a `seatrial record` subprocess stopped
with SIGINT. The recording must hold every message the simulator sent, with
its values to wire precision and its time of validity.
"""

from __future__ import annotations

import math
import pathlib
import signal
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import (
    angle_diff,
    col,
    free_udp_port,
    read_topics,
    record_devices,
    sent_rows,
    start_recorder,
    vec,
    wait_connected,
)

import sim
from schemas.dataset import DatasetReader
from sim.devices import PtyDevice, TcpServerDevice, UdpDevice, start_all
from sim.wire import KNOT_MPS

SPEED = 20.0
DURATION_S = 180.0
WARMUP_NS = 10 * 10**9
DEVICES = ("gnss", "imu", "gyrocompass", "dvl", "fog")


def _zda_latency_s(stream) -> float:
    k = np.array(stream.kinds) == "ZDA"
    return float(np.median(stream.t_ns[k] - stream.t_valid_ns[k])) / 1e9


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    result = sim.simulate("tokyo-bay-clean", seed=3, duration_s=DURATION_S)
    wire = sim.trial_wire(result)
    lat = result.scenario["wire"]
    gy_port, dvl_port = free_udp_port(), free_udp_port()
    devs = {
        "gnss": PtyDevice(wire["gnss"], name="gnss", speed=SPEED, directory=str(tmp)),
        "imu": PtyDevice(wire["imu"], name="imu", speed=SPEED, directory=str(tmp)),
        "gyrocompass": UdpDevice(wire["gyrocompass"], ("127.0.0.1", gy_port), iec450=True, name="gyrocompass", speed=SPEED),
        "dvl": UdpDevice(wire["dvl"], ("239.192.0.7", dvl_port), multicast_ttl=1, name="dvl", speed=SPEED),
        "fog": TcpServerDevice(wire["fog"], name="fog", speed=SPEED),
    }
    fog_host, fog_port = devs["fog"].address
    config = tmp / "trial.toml"
    config.write_text(f"""
[trial]
name = "e2e"
[clock]
source = "gnss"
max_drift_ppm = 2e7         # virtual devices at {SPEED:g}x real time look like a very fast clock
max_step_s = 2.0
[devices.gnss]
transport = "serial"
port = "{devs['gnss'].path}"
protocol = "nmea"
latency_s = {_zda_latency_s(wire['gnss'])!r}
[devices.imu]
transport = "serial"
port = "{devs['imu'].path}"
baudrate = 921600
protocol = "imu-frame"
rate_hz = 100
latency_s = {lat['imu_latency_s']}
[devices.gyrocompass]
transport = "udp"
bind = "127.0.0.1"
port = {gy_port}
latency_s = {lat['gyrocompass_latency_s']}
[devices.dvl]
transport = "udp"
group = "239.192.0.7"
interface = "127.0.0.1"
port = {dvl_port}
latency_s = {lat['dvl_latency_s']}
[devices.dvl.mounting]
lever_arm_m = [18.0, 0.0, 3.5]
misalignment_deg = [0.0, 0.0, 2.6]
[devices.fog]
transport = "serial"
port = "socket://{fog_host}:{fog_port}"
latency_s = {lat['fog_latency_s']}
""")
    out = tmp / "trial.mcap"
    rc, stdout, stderr = record_devices(config, out, devs, DURATION_S / SPEED + 30)
    for d in devs.values():
        assert d.error is None, d.error
    return {"result": result, "wire": wire, "devs": devs, "out": out, "tmp": tmp, "config": config,
            "rc": rc, "stdout": stdout.decode(), "stderr": stderr.decode(), "topics": read_topics(out)}


def test_sigint_finishes_the_file_cleanly(recording):
    assert recording["rc"] == 0, recording["stderr"]
    assert recording["stderr"] == ""
    assert "(SIGINT)" in recording["stdout"]
    summary = DatasetReader(recording["out"]).summary()  # raises on a file without footer
    assert not summary.truncated
    assert "config.toml" in [a[0] for a in summary.attachments]
    info = summary.dataset_info
    assert '"misalignment_deg": [0.0, 0.0, 2.6]' in info["mounting"]


def test_every_byte_is_kept_raw(recording):
    topics = recording["topics"]
    for name in DEVICES:
        raw = topics[f"/raw/{name}"]
        got = b"".join(m.data for m, _ in raw)
        dev = recording["devs"][name]
        sent = b"".join(p for p, t in zip(dev.payloads, dev.sent_mono_ns) if t >= 0)
        if name == "gyrocompass":
            assert got.count(b"UdPbC\x00") == len(dev.payloads)  # the datagrams as they came, header and all
            assert b"".join(x.split(b"\\")[-1] for x in got.split(b"UdPbC\x00")[1:]) == sent
        else:
            assert got == sent
        assert [m.sequence for m, _ in raw] == list(range(len(raw)))
        assert len(raw) <= len(dev.payloads)  # whole reads, never byte by byte
        mono = np.array([m.monotonic_ns for m, _ in raw])
        assert np.all(np.diff(mono) >= 0)


def test_imu_samples_exact(recording):
    r, dev = recording["result"].streams["imu"], recording["devs"]["imu"]
    msgs = recording["topics"]["/imu"]
    assert np.all(dev.sent_mono_ns >= 0)
    assert len(msgs) == len(r["t_ns"])
    np.testing.assert_array_equal(col(msgs, "time_ns"), r["t_ns"])
    np.testing.assert_array_equal(col(msgs, "sequence"), r["sequence"])
    np.testing.assert_allclose(vec(msgs, "angular_velocity_b"), r["omega_ib_b"], rtol=0, atol=0.51e-7)
    np.testing.assert_allclose(vec(msgs, "specific_force_b"), r["f_ib_b"], rtol=0, atol=0.51e-6)
    np.testing.assert_allclose(col(msgs, "temperature_c"), r["temperature_c"], rtol=0, atol=0.0051)


def test_gnss_fix_and_velocity(recording):
    res, wire, dev = recording["result"], recording["wire"]["gnss"], recording["devs"]["gnss"]
    fix, vel = res.streams["gnss_fix"], res.streams["gnss_vel"]
    topics = recording["topics"]
    rows = sent_rows(wire, dev, {"GGA"})
    assert len(rows) == len(fix["t_ns"])
    f = topics["/gnss/fix"]
    assert len(f) == len(rows) == len(topics["/gnss/location"])
    np.testing.assert_array_equal(col(f, "time_ns"), fix["t_ns"][rows])
    np.testing.assert_allclose(col(f, "latitude_deg"), np.rad2deg(fix["lat_rad"][rows]), rtol=0, atol=1e-7 / 60 * 0.51)
    np.testing.assert_allclose(col(f, "longitude_deg"), np.rad2deg(fix["lon_rad"][rows]), rtol=0, atol=1e-7 / 60 * 0.51)
    np.testing.assert_allclose(col(f, "height_m"), fix["height_m"][rows], rtol=0, atol=0.0011)
    np.testing.assert_array_equal(col(f, "quality"), fix["quality"][rows])
    np.testing.assert_array_equal(col(f, "satellites"), fix["satellites"][rows])
    for ours, theirs in (("sd_north_m", "sd_n_m"), ("sd_east_m", "sd_e_m"), ("sd_down_m", "sd_d_m")):
        np.testing.assert_allclose(col(f, ours), fix[theirs][rows], rtol=0, atol=0.00051)
    v = topics["/gnss/velocity"]
    assert len(v) == len(vel["t_ns"])
    np.testing.assert_array_equal(col(v, "time_ns"), vel["t_ns"])
    np.testing.assert_allclose(col(v, "speed_mps"), vel["speed_mps"], rtol=0, atol=0.00051 * KNOT_MPS)
    moving = vel["speed_mps"] > 0.5
    assert np.max(np.abs(angle_diff(col(v, "course_rad"), vel["course_rad"])[moving])) < math.radians(0.0051)


def _check_times(msgs, t_valid, tol_ns):
    # the first seconds are timed by the host clock, then by a clock fit that has not yet seen the
    # "drift" of the sped-up playback; at real rate the first ZDA alone gets within a millisecond
    warm = t_valid >= t_valid[0] + WARMUP_NS
    err = (col(msgs, "time_ns") - t_valid)[warm]
    # receive times are host times scaled by the playback speed: a 1 ms scheduling delay on this
    # shared machine is 20 ms of trial time here (the real-rate test below checks them closely)
    med, p95 = np.median(np.abs(err)), np.percentile(np.abs(err), 95)
    assert med < 5e6 + 2e6 * SPEED, f"median time error {med / 1e6:.1f} ms"
    assert p95 < tol_ns, f"95th percentile time error {p95 / 1e6:.1f} ms"
    # never back; two sentences without a time of their own that come in one read (a loaded host at 20x)
    # share that read's receive time, so equal neighbours are allowed, and rare
    steps = np.diff(col(msgs, "time_ns")[warm])
    assert np.all(steps >= 0) and np.mean(steps == 0) < 0.02


def test_heading_attitude_dvl_depth_values_and_times(recording):
    res, topics = recording["result"].streams, recording["topics"]
    tol = int(20e6 + 20e6 * SPEED)  # 20 ms + 20 ms of host jitter (a loaded machine), at the playback speed
    hd = res["heading"]
    h = topics["/heading"]
    assert len(h) == len(hd["t_ns"])
    assert np.max(np.abs(angle_diff(col(h, "heading_rad"), hd["heading_rad"]))) < math.radians(0.0051)
    np.testing.assert_allclose(col(h, "rate_of_turn_rad_s"), hd["rot_rad_s"], rtol=0, atol=math.radians(0.0051) / 60)
    assert all(col(h, "has_rate_of_turn"))
    np.testing.assert_array_equal(col(h, "valid"), hd["valid"])
    _check_times(h, hd["t_ns"], tol)

    at = res["attitude_ref"]
    a = topics["/attitude/reference"]
    assert len(a) == len(at["t_ns"])
    np.testing.assert_allclose(col(a, "roll_rad"), at["roll_rad"], rtol=0, atol=math.radians(0.00051))
    np.testing.assert_allclose(col(a, "pitch_rad"), at["pitch_rad"], rtol=0, atol=math.radians(0.00051))
    _check_times(a, at["t_ns"], tol)

    dv = res["dvl"]
    d = topics["/dvl"]
    assert len(d) == len(dv["t_ns"])
    lock = dv["bottom_lock"]
    np.testing.assert_array_equal(col(d, "bottom_lock"), lock)
    np.testing.assert_allclose(vec(d, "bottom_velocity_d")[lock, :2], dv["v_d"][lock, :2], rtol=0, atol=0.00051 * KNOT_MPS)
    wl = dv["water_lock"]
    np.testing.assert_allclose(vec(d, "water_velocity_d")[wl, :2], dv["water_v_d"][wl, :2], rtol=0, atol=0.00051 * KNOT_MPS)
    _check_times(d, dv["t_ns"], tol)
    assert len(topics["/dvl/water"]) == int(wl.sum())

    dp = res["depth"]
    z = topics["/depth"]
    assert len(z) == len(dp["t_ns"])  # DPT and DBT of one sounding: one message
    np.testing.assert_allclose(col(z, "depth_m"), dp["depth_m"], rtol=0, atol=0.0051)
    np.testing.assert_allclose(col(z, "offset_m"), dp["offset_m"], rtol=0, atol=0.0051)


def test_clock_model_and_diagnostics(recording):
    topics = recording["topics"]
    clocks = [m for m, _ in topics["/recorder/clock"]]
    assert clocks[-1].source == "gnss-zda" and clocks[-1].samples >= 32
    assert clocks[-1].drift_ppb == pytest.approx((SPEED - 1) * 1e9, rel=0.01)  # the sped-up playback, seen as drift
    diags = [m for m, _ in topics["/recorder/diagnostics"]]
    last = {d.device: d for d in diags[-1].devices}
    assert set(last) == set(DEVICES)
    for name, d in last.items():
        assert d.checksum_errors == 0 and d.parse_errors == 0 and d.reconnects == 0, (name, d)
    assert last["imu"].messages == len(topics["/imu"]) and last["imu"].dropped == 0
    assert "recording finished" in diags[-1].message
    t = np.array([m.time_ns for m in diags])
    t0 = recording["result"].streams["imu"]["t_ns"][0]
    synced = np.abs(t - t0) < 10**12  # before the first GNSS time, diagnostics carry the host's time
    assert synced[-1] and np.all(synced[np.argmax(synced):])
    assert np.all(np.diff(t[synced]) >= 0)


def test_reparse_reproduces_the_parsed_channels(recording, tmp_path):
    import subprocess

    out = tmp_path / "reparsed.mcap"
    r = subprocess.run([sys.executable, "-m", "seatrial", "reparse", str(recording["out"]), "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    again = read_topics(out)
    orig = recording["topics"]
    for topic in ("/gnss/fix", "/gnss/velocity", "/imu", "/heading", "/attitude/reference", "/dvl", "/depth", "/gnss/location"):
        a = [m.SerializeToString() for m, _ in orig[topic]]
        b = [m.SerializeToString() for m, _ in again[topic]]
        assert a == b, topic
    assert len(again["/raw/imu"]) == len(orig["/raw/imu"])
    assert DatasetReader(out).attachment("config.toml") is not None


def test_times_of_untimed_sentences_at_real_rate(tmp_path):
    """At the real rate, heading, attitude and DVL times are within a few ms of their time of validity."""
    result = sim.simulate("tokyo-bay-clean", seed=4, duration_s=6.0)
    wire = sim.trial_wire(result)
    lat = result.scenario["wire"]
    devs = {
        "gnss": PtyDevice(wire["gnss"], name="gnss", directory=str(tmp_path)),
        "gyrocompass": UdpDevice(wire["gyrocompass"], ("127.0.0.1", free_udp_port()), name="gyrocompass"),
        "fog": UdpDevice(wire["fog"], ("127.0.0.1", free_udp_port()), name="fog"),
    }
    config = tmp_path / "rt.toml"
    config.write_text(f"""
[devices.gnss]
transport = "serial"
port = "{devs['gnss'].path}"
latency_s = {_zda_latency_s(wire['gnss'])!r}
[devices.gyrocompass]
transport = "udp"
bind = "127.0.0.1"
port = {devs['gyrocompass'].address[1]}
latency_s = {lat['gyrocompass_latency_s']}
[devices.fog]
transport = "udp"
bind = "127.0.0.1"
port = {devs['fog'].address[1]}
latency_s = {lat['fog_latency_s']}
""")
    out = tmp_path / "rt.mcap"
    proc = start_recorder(config, out)
    try:
        wait_connected(out, set(devs), proc)
        start_all(devs.values())
        for d in devs.values():
            assert d.wait(30)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        for d in devs.values():
            d.stop()
    assert proc.returncode == 0
    topics = read_topics(out)
    for topic, stream in (("/heading", "heading"), ("/attitude/reference", "attitude_ref")):
        msgs = topics[topic]
        t_valid = result.streams[stream]["t_ns"]
        assert len(msgs) == len(t_valid)
        synced = t_valid >= t_valid[0] + 2 * 10**9  # after the second ZDA
        err = (col(msgs, "time_ns") - t_valid)[synced]
        assert np.median(np.abs(err)) < 3_000_000, (topic, np.median(err))
        assert np.percentile(np.abs(err), 95) < 10_000_000, (topic, np.percentile(np.abs(err), 95))
