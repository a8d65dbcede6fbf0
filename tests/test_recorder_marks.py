"""``seatrial mark``: a mark from another terminal reaches the running recorder
through a private socket and lands on /annotations with who made it and when."""

from __future__ import annotations

import os
import pathlib
import socket
import stat
import sys
import threading
import time

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import free_udp_port

from recorder.config import parse_config
from recorder.marks import MarkError, send_mark
from recorder.session import Recorder
from schemas import annotations as A
from schemas.dataset import DatasetReader
from seatrial.cli import main


def _config():
    return parse_config(f"""
[devices.gyro]
transport = "udp"
port = {free_udp_port()}
""")


@pytest.fixture
def private(tmp_path):
    d = tmp_path / "sock"
    d.mkdir(mode=0o700)
    return d


def test_marks_reach_the_recording(tmp_path, private, capsys):
    sock = private / "record-1.sock"
    out = tmp_path / "live.mcap"
    alerts = []
    rec = Recorder(_config(), str(out), mark_socket=str(sock), on_alert=alerts.append)
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        for _ in range(100):
            if sock.exists():
                break
            time.sleep(0.05)
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
        before = time.time_ns()
        assert main(["mark", "GNSS interference on the ECDIS", "--socket", str(sock)]) == 0
        reply = send_mark("buoy abeam", label="nav-aid", path=str(sock), author="mate")
        after = time.time_ns()
        time.sleep(0.3)
    finally:
        rec.stop()
        th.join(timeout=10)
    assert not sock.exists()  # the recorder removes its socket
    anns = A.read_annotations(out)
    assert [(a.label, a.text) for a in anns] == [("note", "GNSS interference on the ECDIS"), ("nav-aid", "buoy abeam")]
    buoy = anns[1]
    assert buoy.id == reply["id"] and buoy.author == "mate" and before <= buoy.created_ns <= after
    assert before - 10**9 <= buoy.start_ns <= after + 10**9 and buoy.end_ns == buoy.start_ns  # the recorder's clock
    assert anns[0].author  # the user who ran `seatrial mark`
    logs = [o.message for _, o, _ in DatasetReader(out).decoded(["/annotations/log"])]
    assert logs == ["note: GNSS interference on the ECDIS", "nav-aid: buoy abeam"]
    assert any("mark " + reply["id"] in a for a in alerts)


def test_mark_without_a_recorder_one_line(private, capsys):
    assert main(["mark", "hello", "--socket", str(private / "record-9.sock")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and "no recorder is running" in err and err.count("\n") == 1


def test_socket_folder_must_be_private(tmp_path):
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    os.chmod(open_dir, 0o777)
    with pytest.raises(MarkError, match="not a private folder"):
        send_mark("x", path=str(open_dir / "record-1.sock"))
    alerts = []
    rec = Recorder(_config(), str(tmp_path / "o.mcap"), mark_socket=str(open_dir / "record-1.sock"), on_alert=alerts.append,
                   duration_s=0.3)
    rec.run()  # records without marks, and says so
    assert any("not a private folder" in a for a in alerts)
    assert not (open_dir / "record-1.sock").exists()


def test_bad_request_is_refused(tmp_path, private):
    sock = private / "record-2.sock"
    rec = Recorder(_config(), str(tmp_path / "o.mcap"), mark_socket=str(sock))
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        for _ in range(100):
            if sock.exists():
                break
            time.sleep(0.05)
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.connect(str(sock))
        c.sendall(b"not json\n")
        assert b'"ok": false' in c.recv(4096)
        c.close()
    finally:
        rec.stop()
        th.join(timeout=10)
    assert A.read_annotations(tmp_path / "o.mcap") == []


def test_status_line_key_marks(tmp_path):
    """`m` pressed in the recorder's terminal (a pty here) marks the moment; the terminal is restored."""
    import termios

    from recorder.marks import KeyMarks

    master, slave = os.openpty()
    saved = termios.tcgetattr(slave)
    out = tmp_path / "k.mcap"
    rec = Recorder(_config(), str(out))
    keys = KeyMarks(slave, lambda: rec.mark("marked from the status line", author="mate"))
    assert keys.start()
    assert not termios.tcgetattr(slave)[3] & termios.ICANON  # cbreak while recording
    th = threading.Thread(target=rec.run)
    th.start()
    try:
        os.write(master, b"xm")
        time.sleep(0.3)
        os.write(master, b"m")
        time.sleep(0.3)
    finally:
        keys.close()
        rec.stop()
        th.join(timeout=10)
        restored = termios.tcgetattr(slave)
        os.close(master)
        os.close(slave)
    assert restored == saved
    anns = A.read_annotations(out)
    assert [(a.label, a.text, a.author) for a in anns] == [("note", "marked from the status line", "mate")] * 2
    assert anns[0].start_ns < anns[1].start_ns and anns[0].id != anns[1].id


def test_key_marks_off_without_a_terminal(tmp_path):
    from recorder.marks import KeyMarks

    with open(tmp_path / "f", "w+b") as f:
        assert KeyMarks(f.fileno(), lambda: None).start() is False
