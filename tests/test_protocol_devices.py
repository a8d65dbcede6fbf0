"""Vendor protocols through virtual devices: the bytes a pty or TCP socket delivers decode as sent.

The recorder end-to-end tests (tests/test_recorder_e2e.py) drive ``seatrial
record``; until its config takes these protocols (another branch), these
tests read the virtual devices here and feed the decoder each read as the
recorder's Processor does (tests/_protocol_harness.py).
"""

from __future__ import annotations

import socket
import time

import numpy as np
import serial

import sim
from recorder.protocols import waterlinked
from sim.devices import PtyDevice, TcpServerDevice
from sim.wire import WireStream
from tests._protocol_harness import decode_reads

SPEED = 25.0


def _read_pty(dev: PtyDevice, timeout_s: float) -> list[tuple[int, bytes]]:
    reads = []
    with serial.Serial(dev.path, 115200, timeout=0.02) as port:
        dev.start()
        end = time.monotonic() + timeout_s
        quiet = 0
        while time.monotonic() < end:
            data = port.read(4096)
            if data:
                reads.append((time.monotonic_ns(), data))
                quiet = 0
            elif dev.done.is_set():
                quiet += 1
                if quiet > 5:
                    break
    dev.stop()
    return reads


def test_pd0_dvl_on_a_pty(tmp_path):
    result = sim.simulate("tokyo-bay", 5, 40.0, overrides={"wire.dvl_protocol": "pd0"})
    wire = sim.trial_wire(result)["dvl"]
    dev = PtyDevice(wire, name="dvl", speed=SPEED, directory=str(tmp_path))
    reads = _read_pty(dev, 20.0)
    assert dev.error is None and (dev.sent_mono_ns >= 0).all()
    dec, out, _ = decode_reads("pd0", [d for _, d in reads], options={"time": "rtc"})
    assert b"".join(d for _, d in reads) == wire.data()  # a raw pty: binary bytes unchanged
    s = result.streams["dvl"]
    dvl = [m for t, m in out if t == "/dvl"]
    assert len(dvl) == 40 and dec.counts()["checksum_errors"] == 0 and dec.counts()["garbage_bytes"] == 0
    lock = s["bottom_lock"]
    v = np.array([[m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z] for m in dvl])
    assert np.max(np.abs(v[lock] - s["v_d"][lock])) <= 0.0005 + 1e-12


def test_xsens_imu_on_a_pty(tmp_path):
    result = sim.simulate("tokyo-bay", 5, 8.0, overrides={"wire.imu_protocol": "xsens"})
    wire = sim.trial_wire(result)["imu"]
    dev = PtyDevice(wire, name="imu", speed=SPEED / 5, directory=str(tmp_path))
    reads = _read_pty(dev, 20.0)
    dec, out, _ = decode_reads("xsens", [d for _, d in reads])
    assert len(out) == 800 and dec.counts()["dropped"] == 0 and dec.counts()["checksum_errors"] == 0
    assert [m.time_ns for _, m in out] == result.streams["imu"]["t_ns"].tolist()


def test_waterlinked_dvl_over_tcp():
    result = sim.simulate("tokyo-bay", 5, 30.0)
    s = result.streams["dvl"]
    t = s["t_ns"] - s["t_ns"] % 1000  # the protocol's us
    payloads = [waterlinked.encode_velocity(int(ti), v, valid=bool(ok), altitude_m=float(d))
                for ti, v, ok, d in zip(t.tolist(), s["v_d"], s["bottom_lock"], s["depth_m"])]
    wire = WireStream(t + 60_000_000, payloads, t, ["velocity"] * len(t), np.arange(len(t)))
    dev = TcpServerDevice(wire, name="a50", speed=SPEED)
    reads = []
    with socket.create_connection(dev.address, timeout=5) as conn:
        assert dev.wait_client()
        dev.start()
        conn.settimeout(0.05)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not (dev.done.is_set() and sum(map(len, reads)) >= len(wire.data())):
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            if not data:
                break
            reads.append(data)
    dev.stop()
    dec, out, _ = decode_reads("waterlinked", reads, device="a50")
    assert len(out) == 30 and dec.counts()["parse_errors"] == 0
    assert [m.time_ns for _, m in out] == t.tolist()
    lock = s["bottom_lock"]
    v = np.array([[m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z] for _, m in out])
    assert np.array_equal(v[lock], s["v_d"][lock]) and [m.bottom_lock for _, m in out] == lock.tolist()
