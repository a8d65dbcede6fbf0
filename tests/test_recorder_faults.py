"""Fault tests, as at sea: unplugged devices, noise, kill -9, rotation, a full disk, clock steps."""

from __future__ import annotations

import pathlib
import resource
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import (
    col,
    free_udp_port,
    read_topics,
    start_recorder,
    wait_connected,
    wait_recorder_connected,
)

import sim
from recorder.config import parse_config
from recorder.session import Recorder
from schemas.dataset import DatasetReader, TruncatedDatasetError
from sim.devices import Fault, PtyDevice, TcpServerDevice, UdpDevice, start_all


@pytest.fixture(scope="module")
def trial():
    result = sim.simulate("tokyo-bay-clean", seed=5, duration_s=40.0)
    return result, sim.trial_wire(result)


def _index_at(stream, t_s: float) -> int:
    return int(np.searchsorted(stream.t_ns, stream.t_ns[0] + int(t_s * 1e9)))


def _gga_times(stream, device, before_mono=None, after_mono=None) -> np.ndarray:
    k = np.array(stream.kinds) == "GGA"
    sent = device.sent_mono_ns
    sel = k & (sent >= 0)
    if before_mono is not None:
        sel &= sent < before_mono
    if after_mono is not None:
        sel &= sent > after_mono
    return stream.t_valid_ns[sel]


# --------------------------------------------------------------------------- unplug, noise


def test_unplug_replug_noise_and_bad_sentences(trial, tmp_path):
    result, wire = trial
    speed = 6.0
    g = wire["gnss"]
    gnss_faults = [Fault(_index_at(g, 5), "garbage", 50), Fault(_index_at(g, 6), "bad_checksum"),
                   Fault(_index_at(g, 7), "bad_checksum"), Fault(_index_at(g, 8), "bad_checksum"),
                   Fault(_index_at(g, 9), "long_line", 400), Fault(_index_at(g, 10), "half"),
                   Fault(_index_at(g, 11), "half"), Fault(_index_at(g, 14), "unplug", 1.5)]
    imu_faults = [Fault(i, "binary", 200) for i in range(300, 5000, 900)] + [Fault(2000, "garbage", 30)]
    gy = wire["gyrocompass"]
    devs = {
        "gnss": PtyDevice(g, name="gnss", speed=speed, directory=str(tmp_path), faults=gnss_faults),
        "imu": PtyDevice(wire["imu"], name="imu", speed=speed, directory=str(tmp_path), faults=imu_faults, seed=9),
        "gyrocompass": TcpServerDevice(gy, name="gyrocompass", speed=speed, faults=[Fault(_index_at(gy, 20), "unplug", 0.3)]),
        "dvl": UdpDevice(wire["dvl"], ("127.0.0.1", free_udp_port()), name="dvl", speed=speed),
    }
    config = tmp_path / "trial.toml"
    config.write_text(f"""
[clock]
max_drift_ppm = 1e7
[devices.gnss]
transport = "serial"
port = "{devs['gnss'].path}"
reconnect_min_s = 0.05
reconnect_max_s = 0.2
[devices.imu]
transport = "serial"
port = "{devs['imu'].path}"
protocol = "imu-frame"
[devices.gyrocompass]
transport = "tcp"
host = "127.0.0.1"
port = {devs['gyrocompass'].address[1]}
reconnect_min_s = 0.05
reconnect_max_s = 0.2
[devices.dvl]
transport = "udp"
bind = "127.0.0.1"
port = {devs['dvl'].address[1]}
""")
    out = tmp_path / "faults.mcap"
    proc = start_recorder(config, out)
    try:
        wait_connected(out, set(devs), proc)
        start_all(devs.values())
        for d in devs.values():
            assert d.wait(60)
        time.sleep(0.8)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        for d in devs.values():
            d.stop()
    assert proc.returncode == 0, stderr.decode()
    assert "(SIGTERM)" in stdout.decode()
    topics = read_topics(out)

    # GNSS: everything sent before the unplug and after the replug (+ reconnect) is there
    gd = devs["gnss"]
    (u0, u1), = gd.unplugged_mono
    fixes = set(col(topics["/gnss/fix"], "time_ns").tolist())
    before = _gga_times(g, gd, before_mono=u0 - 200_000_000)
    after = _gga_times(g, gd, after_mono=u1 + 500_000_000)
    assert len(before) > 50 and len(after) > 50
    assert set(before.tolist()) <= fixes and set(after.tolist()) <= fixes
    assert len(fixes) == len(topics["/gnss/fix"])  # nothing twice
    diags = [m for m, _ in topics["/recorder/diagnostics"]]
    last = {d.device: d for d in diags[-1].devices}
    assert last["gnss"].checksum_errors == 3
    assert last["gnss"].parse_errors == 3  # two half sentences, one over-long line
    assert last["gnss"].reconnects >= 1
    assert 0 < last["gnss"].gap_start_ns < last["gnss"].gap_end_ns
    gap_s = (last["gnss"].gap_end_ns - last["gnss"].gap_start_ns) / 1e9
    assert 1.0 * speed < gap_s < 3.0 * speed  # 1.5 s of wall time at 6x, in trial time
    assert any("gnss disconnected" in m.message for m in diags)
    raw = b"".join(m.data for m, _ in topics["/raw/gnss"])
    assert raw.count(b"$GPXXX,") == 1 and b"A" * 400 in raw  # the noise itself is kept raw

    # IMU: noise costs no frame
    imu = topics["/imu"]
    assert len(imu) == len(wire["imu"].payloads)
    np.testing.assert_array_equal(col(imu, "time_ns"), result.streams["imu"]["t_ns"])
    assert last["imu"].checksum_errors >= 0 and last["imu"].dropped == 0

    # gyrocompass over TCP: the connection closed and came back; every heading it sent is there
    # (the device held the headings due while it was away and sent them on the new connection)
    gyd = devs["gyrocompass"]
    sent_hdt = (np.array(gy.kinds) == "HDT") & (gyd.sent_mono_ns >= 0)
    assert len(topics["/heading"]) == int(sent_hdt.sum())
    assert last["gyrocompass"].reconnects >= 1

    # the DVL went on through both gaps, losing nothing
    assert len(topics["/dvl"]) == len(result.streams["dvl"]["t_ns"])


# --------------------------------------------------------------------------- kill -9


def test_kill9_then_recover_keeps_everything_older_than_one_second(trial, tmp_path):
    result, wire = trial
    rng = np.random.default_rng(2024)
    speed = 8.0
    devs = {
        "gnss": PtyDevice(wire["gnss"], name="gnss", speed=speed, directory=str(tmp_path)),
        "imu": PtyDevice(wire["imu"], name="imu", speed=speed, directory=str(tmp_path)),
    }
    config = tmp_path / "trial.toml"
    config.write_text(f"""
[clock]
max_drift_ppm = 1e7
[devices.gnss]
transport = "serial"
port = "{devs['gnss'].path}"
[devices.imu]
transport = "serial"
port = "{devs['imu'].path}"
protocol = "imu-frame"
""")
    out = tmp_path / "killed.mcap"
    proc = start_recorder(config, out)
    try:
        wait_connected(out, set(devs), proc)
        start_all(devs.values())
        time.sleep(float(rng.uniform(2.5, 5.0)))
        kill_mono = time.monotonic_ns()
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        for d in devs.values():
            d.stop()
    with pytest.raises(TruncatedDatasetError):
        DatasetReader(out).summary()
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run([sys.executable, "-m", "seatrial", "recover", str(out), "-o", str(fixed)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "cut short" in r.stdout
    summary = DatasetReader(fixed).summary()  # a valid, complete file
    assert not summary.truncated
    topics = read_topics(fixed)
    cutoff = kill_mono - 1_000_000_000
    imu_dev = devs["imu"]
    old = np.flatnonzero((imu_dev.sent_mono_ns >= 0) & (imu_dev.sent_mono_ns < cutoff))
    assert len(old) > 500
    seq = set(col(topics["/imu"], "sequence").tolist())
    assert set(result.streams["imu"]["sequence"][old].tolist()) <= seq
    old_fix = _gga_times(wire["gnss"], devs["gnss"], before_mono=cutoff)
    assert set(old_fix.tolist()) <= set(col(topics["/gnss/fix"], "time_ns").tolist())
    assert DatasetReader(fixed).attachment("config.toml") is not None


# --------------------------------------------------------------------------- rotation


def test_rotation_loses_and_duplicates_nothing(trial, tmp_path):
    result, wire = trial
    dev = PtyDevice(wire["imu"], name="imu", speed=12.0, directory=str(tmp_path))
    cfg = parse_config(f"""
[devices.imu]
transport = "serial"
port = "{dev.path}"
protocol = "imu-frame"
""")
    rec = Recorder(cfg, tmp_path / "rot.mcap", rotate_bytes=120_000, fsync=False)
    th = threading.Thread(target=lambda: setattr(rec, "result", rec.run()))
    th.start()
    try:
        wait_recorder_connected(rec, ["imu"])
        dev.start()
        assert dev.wait(30)
        time.sleep(0.5)
    finally:
        rec.stop()
        th.join(30)
        dev.stop()
    files = rec.result.files
    assert len(files) >= 3
    assert [pathlib.Path(f).name for f in files[:2]] == ["rot-000.mcap", "rot-001.mcap"]
    seqs, raws = [], []
    for i, f in enumerate(files):
        s = DatasetReader(f).summary()
        assert not s.truncated and "config.toml" in [a[0] for a in s.attachments]
        t = read_topics(f)
        seqs += col(t["/imu"], "sequence").tolist()
        raws += [m.sequence for m, _ in t["/raw/imu"]]
        if i > 0:
            assert t["/recorder/clock"], f  # each file carries the clock model in force
    assert seqs == result.streams["imu"]["sequence"].tolist()  # every frame once, in order
    assert raws == list(range(len(raws)))
    # a later file re-parses on its own (its raw reads continue the device's stream mid-way)
    from recorder.reparse import reparse

    reparse(files[1], tmp_path / "re1.mcap")
    a, b = read_topics(files[1]), read_topics(tmp_path / "re1.mcap")
    assert [m.SerializeToString() for m, _ in a["/imu"]] == [m.SerializeToString() for m, _ in b["/imu"]]


# --------------------------------------------------------------------------- full disk


def test_full_disk_gives_one_line_and_a_valid_file(trial, tmp_path):
    _, wire = trial
    dev = PtyDevice(wire["imu"], name="imu", speed=10.0, directory=str(tmp_path))
    config = tmp_path / "trial.toml"
    config.write_text(f'[devices.imu]\ntransport = "serial"\nport = "{dev.path}"\nprotocol = "imu-frame"\n')
    out = tmp_path / "full.mcap"
    limit = 150_000

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = start_recorder(config, out, preexec_fn=small_disk)
    try:
        wait_connected(out, {"imu"}, proc)
        dev.start()
        stdout, stderr = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
        dev.stop()
    lines = stderr.decode().strip().splitlines()
    assert proc.returncode == 1
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"seatrial: {out}: file size limit reached")
    assert "the file is closed and valid" in lines[0]
    assert out.stat().st_size <= limit
    summary = DatasetReader(out).summary()  # no exception: a valid MCAP with a footer
    assert not summary.truncated
    seq = [m.sequence for m, _ in read_topics(out)["/imu"]]
    assert len(seq) > 200 and seq == list(range(len(seq)))  # what was written is whole


# --------------------------------------------------------------------------- host clock


def test_host_clock_step_neither_shifts_nor_reorders_data(tmp_path):
    from _recorder_streams import gyro_stream

    stream = gyro_stream(40.0)
    port = free_udp_port()
    dev = UdpDevice(stream, ("127.0.0.1", port), name="gyro", speed=10.0)
    cfg = parse_config(f'[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {port}\n')
    step = {"ns": 0}

    def wall():  # a host clock an NTP daemon steps by an hour in the middle of the run
        return time.time_ns() + step["ns"]

    rec = Recorder(cfg, tmp_path / "step.mcap", wall=wall, fsync=False)
    th = threading.Thread(target=lambda: setattr(rec, "result", rec.run()))
    th.start()
    try:
        wait_recorder_connected(rec, ["gyro"])
        dev.start()
        time.sleep(2.0)
        step["ns"] = 3600 * 10**9
        assert dev.wait(30)
        time.sleep(0.3)
    finally:
        rec.stop()
        th.join(30)
        dev.stop()
    topics = read_topics(tmp_path / "step.mcap")
    h = topics["/heading"]
    assert len(h) == 400
    t = col(h, "time_ns")
    dt = np.diff(t)
    assert np.all(dt > 0)
    assert np.max(dt) < 200_000_000  # 10 Hz at 10x: 10 ms apart; no jump of an hour
    sent = dev.sent_mono_ns[::2]  # HDT payloads
    err = (t - sent) - (t[0] - sent[0])
    assert np.max(np.abs(err)) < 50_000_000
    assert any("host clock stepped by +3600.000 s" in m.message for m, _ in topics["/recorder/diagnostics"])


# --------------------------------------------------------------------------- replay, bad ports, PPS


def test_capture_file_replay_and_a_missing_port(trial, tmp_path):
    _, wire = trial
    cap = tmp_path / "gnss.nmea"
    cap.write_bytes(wire["gnss"].data())
    cfg = parse_config(f"""
[devices.gnss]
transport = "file"
path = "{cap}"
chunk_bytes = 300
[devices.missing]
transport = "serial"
port = "{tmp_path / 'no-such-tty'}"
reconnect_min_s = 0.05
reconnect_max_s = 0.1
""")
    rec = Recorder(cfg, tmp_path / "replay.mcap", duration_s=2.5, fsync=False)
    res = rec.run()
    assert res.stopped_by == "duration reached"  # the missing port keeps it going
    topics = read_topics(tmp_path / "replay.mcap")
    n_gga = sum(1 for k in wire["gnss"].kinds if k == "GGA")
    assert len(topics["/gnss/fix"]) == n_gga
    last = {d.device: d for d in topics["/recorder/diagnostics"][-1][0].devices}
    assert "cannot open" in last["missing"].last_error and not last["missing"].connected
    # the recording's own raw channel replays too (an MCAP capture, paced by its monotonic times)
    cfg2 = parse_config(f"""
[devices.gnss]
transport = "file"
path = "{tmp_path / 'replay.mcap'}"
speed = 1000
""")
    res = Recorder(cfg2, tmp_path / "again.mcap", duration_s=20.0, fsync=False).run()
    assert res.stopped_by == "every capture file replayed"
    again = read_topics(tmp_path / "again.mcap")
    assert [m.SerializeToString() for m, _ in again["/gnss/fix"]] == [m.SerializeToString() for m, _ in topics["/gnss/fix"]]


def test_pps_edges_from_a_modem_line():
    import serial

    from recorder.transports import PpsLine

    port = serial.serial_for_url("loop://", timeout=0.1)  # loop://: CTS follows RTS
    port.rts = False
    pps = PpsLine(port, "cts", poll_s=0.0002)
    stop = threading.Event()
    edges, marks = [], []

    def pulse():
        for _ in range(3):
            time.sleep(0.05)
            marks.append(time.monotonic_ns())
            port.rts = True
            time.sleep(0.02)
            port.rts = False
        time.sleep(0.05)
        stop.set()

    threading.Thread(target=pulse).start()
    while not stop.is_set():
        t = pps.wait_edge(stop)
        if t is not None:
            edges.append(t)
    assert len(edges) == 3
    assert all(0 <= e - m < 5_000_000 for e, m in zip(edges, marks))


def test_record_command_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[devices.gnss]\ntransport = "serial"\n')
    r = subprocess.run([sys.executable, "-m", "seatrial", "record", str(bad), "-o", str(tmp_path / "x.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip() == f"seatrial: {bad}: devices.gnss.port: a serial device needs a port path or URL"
    r = subprocess.run([sys.executable, "-m", "seatrial", "recover", str(bad), "-o", str(tmp_path / "y.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and r.stderr.strip() == f"seatrial: {bad}: not an MCAP file"
    assert not (tmp_path / "y.mcap").exists()
    good = tmp_path / "good.toml"
    good.write_text('[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = 0\n')
    existing = tmp_path / "earlier-recording.mcap"
    existing.write_bytes(b"an hour of data")
    r = subprocess.run([sys.executable, "-m", "seatrial", "record", str(good), "-o", str(existing), "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip() == f"seatrial: {existing}: already exists; choose another name (or --overwrite)"
    assert existing.read_bytes() == b"an hour of data"
