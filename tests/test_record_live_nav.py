"""`seatrial record --nav both`: live navigation on virtual devices gives what `replay` of the file gives.

Two and a half minutes of the simulated tokyo-bay trial at 10 times real
rate: GNSS and IMU on pseudo-terminals, the DVL on UDP, into a `seatrial
record --nav both` subprocess whose config stops GNSS for the navigation at
90 s (``[nav] gnss_until``) and sends the Method 2 solution as NMEA to a UDP
port this test listens on. The recording must hold the live solutions on
``/nav/method1/solution`` and ``/nav/method2/solution`` and the outage-start
annotation (and Method 1's provisional rows, within 1 m of its final ones); ``replay`` of the file (its marked outage) must give the same
positions to 1 mm; the NMEA must parse (pynmea2, checksums checked) and say
dead reckoning (mode E) once GNSS is cut.
"""

from __future__ import annotations

import pathlib
import socket
import sys
import threading

import numpy as np
import pynmea2
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import free_udp_port, read_topics, record_devices

import sim
from nav import replay
from sim.devices import PtyDevice, UdpDevice

SPEED = 10.0
DURATION_S = 150.0
GNSS_UNTIL_S = 90.0
DEVICES = ("gnss", "imu", "dvl")
R_EARTH = 6.371e6


def _zda_latency_s(stream) -> float:
    k = np.array(stream.kinds) == "ZDA"
    return float(np.median(stream.t_ns[k] - stream.t_valid_ns[k])) / 1e9


class _Listener:
    """Every datagram arriving on a local UDP port, in a thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.data: list[bytes] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                self.data.append(self.sock.recv(65536))
            except TimeoutError:
                continue

    def close(self):
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("livenav")
    result = sim.simulate("tokyo-bay-clean", seed=3, duration_s=DURATION_S)
    wire = sim.trial_wire(result)
    lat = result.scenario["wire"]
    dvl_port = free_udp_port()
    devs = {
        "gnss": PtyDevice(wire["gnss"], name="gnss", speed=SPEED, directory=str(tmp)),
        "imu": PtyDevice(wire["imu"], name="imu", speed=SPEED, directory=str(tmp)),
        "dvl": UdpDevice(wire["dvl"], ("127.0.0.1", dvl_port), name="dvl", speed=SPEED),
    }
    listener = _Listener()
    config = tmp / "trial.toml"
    config.write_text(f"""
[trial]
name = "live-nav"
[clock]
source = "gnss"
max_drift_ppm = 2e7         # virtual devices at {SPEED:g}x real time look like a very fast clock
max_step_s = 2.0
[nav]
gnss_until = {GNSS_UNTIL_S}
holdback_s = 5.0            # data time: at {SPEED:g}x real time the streams' arrival spreads {SPEED:g} times wider
[output.nmea]
transport = "udp://127.0.0.1:{listener.port}"
rate_hz = 1.0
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
[devices.dvl]
transport = "udp"
bind = "127.0.0.1"
port = {dvl_port}
latency_s = {lat['dvl_latency_s']}
[devices.dvl.mounting]
lever_arm_m = [18.0, 0.0, 3.5]
misalignment_deg = [0.0, 0.0, 2.6]
""")
    out = tmp / "trial.mcap"
    try:  # the recorder warms the methods up before it connects
        rc, stdout, stderr = record_devices(config, out, devs, DURATION_S / SPEED + 30, "--nav", "both",
                                            connect_timeout=120.0, settle_s=1.5, stop_timeout=120.0)
    finally:
        listener.close()
    assert rc == 0, stderr.decode()
    return out, stdout.decode(), stderr.decode(), listener.data


def _solution_rows(topics, name):
    rows = topics[f"/nav/{name}/solution"]
    t = np.array([m.time_ns for m, _ in rows], np.int64)
    lat = np.radians([m.latitude_deg for m, _ in rows])
    lon = np.radians([m.longitude_deg for m, _ in rows])
    denied = np.array([m.gnss_denied for m, _ in rows])
    return t, lat, lon, denied


def test_live_solutions_are_the_replay_of_the_file(recording):
    out, stdout, stderr, _ = recording
    assert "live navigation:" in stdout and "stopped" not in stdout, stdout + stderr
    assert "arrived after the horizon" not in stdout, stdout
    topics = read_topics(out)
    marks = [m for m, _ in topics["/annotations"] if m.label == "gnss-outage-start"]
    assert len(marks) == 1
    t_out = marks[0].start_ns
    imu_t0 = topics["/imu"][0][0].time_ns
    assert abs(t_out - imu_t0 - GNSS_UNTIL_S * 1e9) < 1e6          # the configured moment, from the first IMU sample
    _, traces, summary = replay.replay(out, "both")                  # the file's marked outage
    assert summary["outage_start_ns"] == t_out
    for name in ("method1", "method2"):
        t, lat, lon, denied = _solution_rows(topics, name)
        tr = traces[name]
        T, LAT, LON = tr["solution/lat_rad"].t_ns, tr["solution/lat_rad"].values, tr["solution/lon_rad"].values
        assert len(t) > 0.9 * len(T) and len(T) > 100, (name, len(t), len(T))
        assert np.array_equal(t, T[:len(t)]) or np.array_equal(t, T), name       # the same epochs, in order
        k = np.searchsorted(T, t)
        d = np.hypot((lat - LAT[k]) * R_EARTH, (lon - LON[k]) * R_EARTH * np.cos(LAT[k]))
        assert d.max() < 1e-3, (name, float(d.max()))
        assert np.all(denied == (t >= t_out)), name
    # Method 1's provisional rows (its current position for the crew): at its final rows' epochs, within 1 m
    rows = topics["/nav/method1/provisional"]
    t_p = np.array([m.time_ns for m, _ in rows], np.int64)
    t, lat, lon, _ = _solution_rows(topics, "method1")
    # (a row a poll: at 10x real time a poll every ~0.5 s of data)
    assert len(t_p) > 0.1 * len(t) and np.all(np.diff(t_p) > 0) and np.all(np.isin(t_p, t))
    k = np.searchsorted(t, t_p)
    d = np.hypot((np.radians([m.latitude_deg for m, _ in rows]) - lat[k]) * R_EARTH,
                 (np.radians([m.longitude_deg for m, _ in rows]) - lon[k]) * R_EARTH * np.cos(lat[k]))
    assert d.max() < 1.0 and all(m.gnss_denied for m, _ in rows), float(d.max())
    # Method 1 dead-reckons from the outage start only; Method 2 from its alignment
    assert _solution_rows(topics, "method1")[0][0] >= t_out
    assert _solution_rows(topics, "method2")[0][0] < t_out - 30e9


def test_readers_take_the_live_solution_channels(recording, capsys):
    from seatrial.cli import main

    out = recording[0]
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "/nav/method1/solution" in text and "/nav/method2/solution" in text
    assert main(["export", str(out), "--format", "csv", "-o", str(out.parent / "csv")]) == 0
    assert (out.parent / "csv").is_dir() and any("nav" in p.name for p in (out.parent / "csv").iterdir())


def test_nmea_out_on_udp_parses_and_says_dead_reckoning(recording):
    out, stdout, _, data = recording
    lines = [ln for d in data for ln in d.decode("ascii").split("\r\n") if ln]
    assert len(lines) > 4 * 50, (len(lines), stdout)            # GGA, RMC, VTG, HDT once a second of data
    msgs = [pynmea2.parse(ln, check=True) for ln in lines]   # check=True: a bad checksum raises
    assert {m.sentence_type for m in msgs} == {"GGA", "RMC", "VTG", "HDT"}
    assert all(ln.startswith("$IN") for ln in lines)
    rmc = [m for m in msgs if m.sentence_type == "RMC"]
    vtg = [m for m in msgs if m.sentence_type == "VTG"]
    gga = [m for m in msgs if m.sentence_type == "GGA"]
    topics = read_topics(out)
    t_out = next(m.start_ns for m, _ in topics["/annotations"] if m.label == "gnss-outage-start")
    # after the cut: dead reckoning (mode E, RMC status V, GGA quality 6); before: GNSS-aided (A, 1)
    assert rmc[-1].mode_indicator == "E" and rmc[-1].status == "V" and vtg[-1].faa_mode == "E", lines[-4:]
    assert gga[-1].gps_qual == 6 and rmc[0].mode_indicator == "A" and gga[0].gps_qual == 1, lines[:4] + lines[-4:]
    n_e = sum(m.mode_indicator == "E" for m in rmc)
    assert abs(n_e - (DURATION_S - GNSS_UNTIL_S)) <= 5, (n_e, len(rmc), stdout)
    # the positions are Method 2's live solution (to the sentence's 1e-4 minute)
    import datetime as dt

    t, lat, lon, _ = _solution_rows(topics, "method2")
    for m in (rmc[0], rmc[len(rmc) // 2], rmc[-1]):           # the row of the sentence's time (to its 10 ms)
        when = dt.datetime.combine(m.datestamp, m.timestamp).replace(tzinfo=dt.UTC)
        t_cs = round(when.timestamp() * 100)
        k = np.flatnonzero(t // 10_000_000 == t_cs)
        assert len(k) == 1, (m, len(k))
        assert abs(np.degrees(lat[k[0]]) - m.latitude) < 1e-5 and abs(np.degrees(lon[k[0]]) - m.longitude) < 1e-5
    assert t_out > 0
