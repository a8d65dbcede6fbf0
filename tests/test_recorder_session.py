"""The writer-side processor, the session's wall-clock flush, and the status line."""

from __future__ import annotations

import pathlib
import socket
import sys
import threading
import time

import pynmea2
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import free_udp_port, wait_recorder_connected

from recorder.clock import Clock
from recorder.config import parse_config
from recorder.processor import Processor
from recorder.session import Recorder
from recorder.status import status_text
from schemas.dataset import DatasetReader

CFG = """
[output]
diagnostics_interval_s = 1.0
[devices.gyro]
transport = "udp"
port = 1
silence_s = 2.0
latency_s = 0.1
[devices.raw]
transport = "udp"
port = 2
protocol = "raw"
"""


def _hdt(deg: float) -> bytes:
    return (str(pynmea2.HDT("HE", "HDT", (f"{deg:.2f}", "T"))) + "\r\n").encode()


def test_processor_raw_parsed_gaps_and_diagnostics():
    cfg = parse_config(CFG)
    out = []
    clock = Clock(10**18)
    p = Processor(cfg, clock, lambda topic, m, t: out.append((topic, m, t)))
    s = 10**9
    p.tick(0)
    p.connected("gyro", 0)
    p.connected("raw", 0)
    p.data("gyro", 1 * s, _hdt(10) + _hdt(11)[:5], "10.0.0.1:5000")
    p.data("gyro", 1 * s + 1000, _hdt(11)[5:])
    p.data("raw", 1 * s + 2000, b"\x00\x01binary")
    p.tick(int(1.5 * s))
    p.tick(4 * s)           # gyro silent for more than 2 s: a gap opens
    p.data("gyro", 6 * s, _hdt(12))
    p.disconnected("raw", 7 * s, "connection closed by the device")
    p.close(8 * s)
    raw = [m for t, m, _ in out if t == "/raw/gyro"]
    assert [m.sequence for m in raw] == [0, 1, 2] and raw[0].source == "10.0.0.1:5000"
    assert raw[0].time_ns == 10**18 + s and raw[0].monotonic_ns == s
    assert [m.data for t, m, _ in out if t == "/raw/raw"] == [b"\x00\x01binary"]
    heads = [m for t, m, _ in out if t == "/heading"]
    assert [round(h.heading_rad * 180 / 3.141592653589793, 2) for h in heads] == [10.0, 11.0, 12.0]
    assert heads[0].time_ns == 10**18 + s - 10**8  # receive time minus the latency
    diags = [m for t, m, _ in out if t == "/recorder/diagnostics"]
    text = " | ".join(d.message for d in diags)
    assert "gyro: silent for 2 s" in text and "gyro: gap of" in text and "raw disconnected" in text
    last = {d.device: d for d in diags[-1].devices}
    assert last["gyro"].gap_start_ns == 10**18 + 1 * s + 1000
    assert last["gyro"].gap_end_ns == 10**18 + 6 * s
    assert last["gyro"].messages == 3 and last["gyro"].bytes == len(_hdt(10) + _hdt(11) + _hdt(12))
    assert not last["raw"].connected and last["raw"].last_error == "connection closed by the device"
    assert [t for t, _, _ in out].count("/recorder/clock") >= 2


def test_slow_data_reaches_the_disk_within_a_second(tmp_path, monkeypatch):
    import io
    import os

    from rich.console import Console

    from recorder.status import StatusLine

    fsyncs = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(time.monotonic()), real_fsync(fd)))
    port = free_udp_port()
    cfg = parse_config(f'[output]\nflush_interval_s = 0.5\n[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {port}\n')
    screen = io.StringIO()
    status = StatusLine(Console(file=screen, force_terminal=True, width=200))
    rec = Recorder(cfg, tmp_path / "slow.mcap", on_status=status)
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        wait_recorder_connected(rec, ["gyro"])
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(_hdt(42.0), ("127.0.0.1", port))
        s.close()
        time.sleep(1.0)  # one datagram, nothing after it: the flush is by wall time
        assert "gyro+" in status_text(rec) and "clock host" in status_text(rec)
        got = [m for _, m, _ in DatasetReader(tmp_path / "slow.mcap").decoded(["/heading"], allow_truncated=True)]
        assert len(got) == 1 and abs(got[0].heading_rad - 0.7330382858376184) < 1e-9
        recent = [t for t in fsyncs if t > time.monotonic() - 1.0]
        assert len(recent) >= 1  # fsynced within the last second although nothing came
    finally:
        rec.stop()
        th.join(10)
        status.stop()
    assert "gyro+" in screen.getvalue() and "MB" in screen.getvalue()
    assert not DatasetReader(tmp_path / "slow.mcap").summary().truncated


def test_a_parser_bug_costs_parsed_messages_not_the_recording():
    cfg = parse_config(CFG)
    out = []
    p = Processor(cfg, Clock(0), lambda topic, m, t: out.append((topic, m)))

    def broken(*_a, **_k):
        raise ZeroDivisionError("a bug")

    p.devices["gyro"].decoder.feed = broken
    p.data("gyro", 1, _hdt(1.0))
    p.data("gyro", 2, _hdt(2.0))
    assert [t for t, _ in out] == ["/raw/gyro", "/raw/gyro"]
    st = p.devices["gyro"]
    assert st.parser_failures == 2 and st.errors()["parse_errors"] == 2
    assert "parser failed: ZeroDivisionError: a bug" in st.last_error
    assert any("seatrial reparse" in e for e in p.events)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pyserial's rfc2217 uses setDaemon()
def test_serial_over_rfc2217_url(tmp_path):
    import sim
    from sim.devices import Rfc2217Device

    result = sim.simulate("tokyo-bay-clean", seed=6, duration_s=10.0)
    stream = sim.trial_wire(result)["gyrocompass"]
    dev = Rfc2217Device(stream, name="gyro", speed=10.0)
    cfg = parse_config(f'[devices.gyro]\ntransport = "serial"\nport = "{dev.url}"\nbaudrate = 38400\n')
    rec = Recorder(cfg, tmp_path / "rfc.mcap", fsync=False)
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        wait_recorder_connected(rec, ["gyro"])  # the client purges the port while it negotiates
        time.sleep(0.2)
        dev.start()
        assert dev.wait(20)
        time.sleep(0.5)
    finally:
        rec.stop()
        th.join(15)
        dev.stop()
    heads = [m for _, m, _ in DatasetReader(tmp_path / "rfc.mcap").decoded(["/heading"])]
    assert len(heads) == len(result.streams["heading"]["t_ns"])
    assert abs(heads[5].heading_rad - result.streams["heading"]["heading_rad"][5]) < 1e-4


def test_pps_on_a_modem_line_disciplines_the_clock(tmp_path):
    """loop:// echoes what is written and its CTS follows RTS: ZDA on the data, PPS on CTS."""
    cfg = parse_config('[clock]\nsource = "gnss"\n[devices.gnss]\ntransport = "serial"\nport = "loop://"\n'
                       'pps = "cts"\nlatency_s = 0.2\n')  # ZDA says 200 ms, it comes after 50: only PPS is right
    rec = Recorder(cfg, tmp_path / "pps.mcap", fsync=False)
    th = threading.Thread(target=rec.run)
    th.start()
    utc0 = 1_603_846_800 * 10**9
    edges = []
    try:
        wait_recorder_connected(rec, ["gnss"])
        ser = rec.transports["gnss"].serial
        ser.rts = False
        time.sleep(0.1)
        t_next = time.monotonic()
        for k in range(5):
            time.sleep(max(0.0, t_next - time.monotonic()))
            ser.rts = True
            edges.append(time.monotonic_ns())
            time.sleep(0.05)
            ser.rts = False
            zda = pynmea2.ZDA("GP", "ZDA", (time.strftime("%H%M%S.00", time.gmtime(utc0 / 1e9 + k)), "28", "10", "2020", "00", "00"))
            ser.write((str(zda) + "\r\n").encode())
            t_next += 1.0  # the first pulse comes before any ZDA: it cannot be named, the others can
        time.sleep(0.3)
        clock = rec.clock
        assert clock.source == "pps" and clock.samples >= 3
        for k in (2, 3, 4):  # each edge is mapped onto its whole second
            assert abs(clock.to_utc(edges[k]) - (utc0 + k * 10**9)) < 1_000_000
    finally:
        rec.stop()
        th.join(10)
    models = [m for _, m, _ in DatasetReader(tmp_path / "pps.mcap").decoded(["/recorder/clock"])]
    assert models[-1].source == "pps"


def test_rotation_by_duration(tmp_path):
    from _recorder_streams import gyro_stream

    from sim.devices import UdpDevice

    port = free_udp_port()
    dev = UdpDevice(gyro_stream(15.0), ("127.0.0.1", port), name="gyro", speed=12.0)
    cfg = parse_config(f'[output]\nrotate_duration_s = 0.4\n[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {port}\n')
    rec = Recorder(cfg, tmp_path / "r.mcap", fsync=False)
    th = threading.Thread(target=lambda: setattr(rec, "result", rec.run()))
    th.start()
    try:
        wait_recorder_connected(rec, ["gyro"])
        dev.start()
        assert dev.wait(20)
        time.sleep(0.3)
    finally:
        rec.stop()
        th.join(10)
        dev.stop()
    files = rec.result.files
    assert len(files) >= 3 and all(pathlib.Path(f).name.startswith("r-") for f in files)
    heads, raws = [], []
    for f in files:
        for topic, m, _ in DatasetReader(f).decoded(["/heading", "/raw/gyro"]):
            (heads if topic == "/heading" else raws).append(m)
    assert len(heads) == 150 and [m.sequence for m in raws] == list(range(300))
    # the set re-parsed as one recording (its files given in any order): one dataset, every raw record once
    from seatrial.cli import main

    out = tmp_path / "again" / "r.mcap"
    out.parent.mkdir()
    assert main(["reparse", *files[::-1], "-o", str(out)]) == 0
    again = [m for _, m, _ in DatasetReader(out).decoded(["/heading"])]
    assert [(m.time_ns, m.heading_rad) for m in again] == [(m.time_ns, m.heading_rad) for m in heads]
    assert main(["reparse", str(tmp_path / "r-*.mcap"), "-o", str(out)]) == 1  # exists: refused before the merge
    assert sorted(p.name for p in out.parent.iterdir()) == ["r.mcap"]  # the merge let go
    assert main(["recover", str(tmp_path), "-o", str(tmp_path / "x.mcap")]) == 1  # one damaged file at a time


def test_low_disk_warning(tmp_path, monkeypatch):
    cfg = parse_config('[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = 0\n')
    rec = Recorder(cfg, tmp_path / "w.mcap", fsync=False)
    monkeypatch.setattr(rec.output, "disk_free", lambda: 2_000_000)
    monkeypatch.setattr(rec.output, "bytes_written", lambda: 100_000_000)  # 10 MB/s over the first 10 s
    rec._watch_resources(rec.start_mono + 10 * 10**9)
    assert rec.warning == "disk space low: 2 MB left, about 0 min at the current rate"
    assert rec.warning in rec.processor.events
    assert rec.warning in status_text(rec)
    rec.output.close()


def test_iec450_line_numbers_count_lost_datagrams(tmp_path):
    from _recorder_streams import gyro_stream

    from sim.devices import UdpDevice

    port = free_udp_port()
    lost = [10, 11, 12, 57]
    dev = UdpDevice(gyro_stream(10.0), ("127.0.0.1", port), iec450=True, name="gyro", speed=10.0, lose=lost)
    cfg = parse_config(f'[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {port}\n')
    rec = Recorder(cfg, tmp_path / "lost.mcap", fsync=False)
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        wait_recorder_connected(rec, ["gyro"])
        dev.start()
        assert dev.wait(20)
        time.sleep(0.3)
    finally:
        rec.stop()
        th.join(10)
        dev.stop()
    st = rec.processor.devices["gyro"]
    assert st.errors()["dropped"] == len(lost)
    assert st.reads == 200 - len(lost)
    last = [m for _, m, _ in DatasetReader(tmp_path / "lost.mcap").decoded(["/recorder/diagnostics"])][-1]
    assert {d.device: d for d in last.devices}["gyro"].dropped == len(lost)


def test_topic_prefix_for_a_second_receiver():
    cfg = parse_config('[devices.gnss2]\ntransport = "udp"\nport = 1\ntopic_prefix = "/gnss2/"\n')
    out = []
    p = Processor(cfg, Clock(0), lambda topic, m, t: out.append(topic))
    body = "GPGGA,000000.00,3533.0000000,N,13948.0000000,E,4,12,0.8,3.0,M,36.7,M,1.0,0000"
    c = 0
    for ch in body.encode():
        c ^= ch
    p.data("gnss2", 1, f"${body}*{c:02X}\r\n".encode())
    p.close(2)
    assert "/gnss2/gnss/fix" in out and "/raw/gnss2" in out and "/gnss/fix" not in out


def test_every_read_queued_at_the_stop_is_recorded(tmp_path):
    """A writer behind its readers at Ctrl-C still writes every queued read (the final drain took one
    batch of at most 2000 before)."""
    from recorder.session import DATA

    cfg = parse_config(f'[devices.gyro]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {free_udp_port()}\n')
    rec = Recorder(cfg, tmp_path / "backlog.mcap", fsync=False)
    t0 = rec.start_mono
    n = 5000
    for i in range(n):  # as the reader thread queues them, the writer not yet there
        data = _hdt(i % 360)
        rec._budget.take(len(data), False, rec._reader_stop)
        rec.queue.put((DATA, 0, t0 + i * 1_000_000, data, ""))
    rec.stop()
    result = rec.run()
    reader = DatasetReader(tmp_path / "backlog.mcap")
    raw = [m for _, m, _ in reader.decoded(["/raw/gyro"])]
    headings = [m for _, m, _ in reader.decoded(["/heading"])]
    assert [m.sequence for m in raw] == list(range(n))
    assert len(headings) == n and result.devices["gyro"]["bytes"] == sum(len(_hdt(i % 360)) for i in range(n))
