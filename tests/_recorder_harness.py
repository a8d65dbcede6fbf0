"""Helpers for the recorder's end-to-end tests: virtual devices, a recorder subprocess, reading back."""

from __future__ import annotations

import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict

import numpy as np

from schemas.dataset import DatasetError, DatasetReader

ROOT = pathlib.Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_recorder(config: pathlib.Path, output: pathlib.Path, *extra: str, preexec_fn=None) -> subprocess.Popen:
    """`seatrial record` as a subprocess (stdout, stderr piped)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "seatrial", "record", str(config), "-o", str(output), "--no-status", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(ROOT), preexec_fn=preexec_fn,
    )


def record_devices(config: pathlib.Path, output: pathlib.Path, devices: dict, wait_s: float, *extra: str,
                   connect_timeout: float = 20.0, settle_s: float = 1.0, stop_timeout: float = 30.0,
                   start_delay_s: float = 0.2) -> tuple[int, bytes, bytes]:
    """`seatrial record` of virtual devices (``sim.devices``) from their first to their last byte.

    ``devices``: {name in the config: virtual device}. Starts the recorder, waits for every device to be connected, plays the devices (``start_delay_s``
    apart), waits up to ``wait_s`` for each to finish, lets the recorder take the last bytes for
    ``settle_s``, then Ctrl-C. The devices are stopped whatever happens. Returns (returncode, stdout, stderr).
    """
    from sim.devices import start_all

    names, devices = set(devices), list(devices.values())
    proc = start_recorder(config, output, *extra)
    try:
        wait_connected(output, names, proc, timeout=connect_timeout)
        start_all(devices, start_delay_s)
        for d in devices:
            assert d.wait(wait_s), f"{d.name} did not finish within {wait_s} s"
        time.sleep(settle_s)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=stop_timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
        for d in devices:
            d.stop()
    return proc.returncode, stdout, stderr


def feed_live(path, nav, poll_every_ns: int = 100_000_000) -> list:
    """A recorded file's messages to a ``nav.live.LiveNav`` in file order, as the recorder hands them over,
    polling every ``poll_every_ns`` of IMU time; every message it gave, ``finish`` included."""
    out, last = [], None
    for topic, m, raw in DatasetReader(path).decoded():
        nav.add(topic, m, raw.log_time)
        if topic == "/imu" and (last is None or m.time_ns - last >= poll_every_ns):
            last = m.time_ns
            out += nav.poll()
    return out + nav.finish()


def wait_connected(path: pathlib.Path, devices: set[str], proc: subprocess.Popen | None = None, timeout: float = 20.0) -> None:
    """Wait until the recording's diagnostics show every device connected (file flushed twice a second)."""
    end = time.monotonic() + timeout
    seen: set[str] = set()
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"recorder exited early: {proc.stderr.read().decode()}")
        if path.exists() and path.stat().st_size > 0:
            try:
                for _t, msg, _raw in DatasetReader(path).decoded(["/recorder/diagnostics"], allow_truncated=True):
                    seen |= {d.device for d in msg.devices if d.connected}
            except DatasetError:
                pass
            if devices <= seen:
                return
        time.sleep(0.1)
    raise AssertionError(f"devices never connected: {sorted(devices - seen)}")


def wait_recorder_connected(rec, names, timeout: float = 15.0) -> None:
    """Wait until an in-process Recorder has opened these devices (pyserial's open purges the port)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        devs = rec.processor.devices
        if all(devs[n].connected for n in names):
            return
        time.sleep(0.02)
    raise AssertionError(f"devices never connected: {names}")


def read_topics(*paths) -> dict[str, list]:
    """topic -> [(message, log_time_ns)] over one or more files, in file order."""
    out: dict[str, list] = defaultdict(list)
    for path in paths:
        for topic, msg, raw in DatasetReader(path).decoded():
            out[topic].append((msg, raw.log_time))
    return out


def sent_rows(stream, device, kinds: set[str]) -> np.ndarray:
    """Rows of the sim stream whose payload of one of these kinds was handed to the OS."""
    k = np.array(stream.kinds)
    sel = np.isin(k, list(kinds)) & (device.sent_mono_ns >= 0)
    return np.asarray(stream.rows)[sel]


def angle_diff(a, b) -> np.ndarray:
    return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))


def vec(msgs, field: str) -> np.ndarray:
    return np.array([[getattr(m, field).x, getattr(m, field).y, getattr(m, field).z] for m, _ in msgs])


def col(msgs, field: str) -> np.ndarray:
    return np.array([getattr(m, field) for m, _ in msgs])
