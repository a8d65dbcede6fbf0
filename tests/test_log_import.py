"""``seatrial import <protocol> LOG...``: device logs through the recorder's own decoders."""

from __future__ import annotations

import datetime as dt
import pathlib
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _recorder_streams as S

from recorder.errors import LogImportError
from recorder.log_import import detect_line_times, import_logs
from schemas.dataset import DatasetReader

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _read(path):
    out: dict[str, list] = {}
    for topic, msg, raw in DatasetReader(path).decoded():
        out.setdefault(topic, []).append((msg, raw.log_time))
    return out


def _gga_times(wire) -> np.ndarray:
    return np.array([t for t, p in zip(wire.t_ns, wire.payloads) if p[3:6] == b"GGA"], np.int64)


def test_an_untimed_log_takes_its_date_from_rmc_zda_and_crosses_midnight(tmp_path):
    gnss = S.gnss_stream(60.0)  # starts 23:59:30: half of it on the next day
    log = tmp_path / "gnss.nmea"
    log.write_bytes(b"".join(gnss.payloads))
    r = import_logs("nmea", [log], tmp_path / "t.mcap", device="gnss")
    assert r.time_form == "none"
    topics = _read(tmp_path / "t.mcap")
    fixes = [m for m, _ in topics["/gnss/fix"]]
    np.testing.assert_array_equal([m.time_ns for m in fixes], _gga_times(gnss))
    assert not any(m.invalid for m in fixes) and all(m.frame_id == "gnss" for m in fixes)
    assert len(topics["/gnss/location"]) == len(fixes)
    assert all(abs(m.sd_north_m - 0.012) < 1e-12 for m in fixes)  # GST merged into its GGA
    vel = [m for m, _ in topics["/gnss/velocity"]]
    assert len(vel) == 300 and vel[0].time_ns == S.T0_NS
    raw = [m for m, _ in topics["/raw/gnss"]]
    assert b"".join(m.data for m in raw) == log.read_bytes()  # every byte kept
    logs = [t for _, t in topics["/raw/gnss"]]
    assert np.all(np.diff(logs) >= 0)
    assert r.counts["parse_errors"] == r.counts["checksum_errors"] == 0
    reader = DatasetReader(tmp_path / "t.mcap")
    for _ in reader.records():
        pass
    (raw_ch,) = [c for c in reader.channels.values() if c.topic == "/raw/gnss"]
    assert raw_ch.metadata["protocol"] == "nmea"


@pytest.mark.parametrize("form", ["iso", "iso-z", "epoch"])
def test_line_times_are_the_receive_times(tmp_path, form):
    gyro = S.gyro_stream(10.0)
    lines = []
    for t, p in zip(gyro.t_ns, gyro.payloads):
        t_rx = int(t) + 50_000_000
        if form == "epoch":
            stamp = f"{t_rx // 10**9}.{t_rx % 10**9 // 10**6:03d}"
        else:
            d = dt.datetime.fromtimestamp(t_rx // 10**9, tz=dt.UTC) + dt.timedelta(milliseconds=t_rx % 10**9 // 10**6)
            stamp = d.isoformat(timespec="milliseconds")
            if form == "iso-z":
                stamp = stamp.replace("+00:00", "Z")
        lines.append(stamp.encode() + b" " + p)
    log = tmp_path / "gyro.log"
    log.write_bytes(b"".join(lines))
    assert detect_line_times(log.read_bytes()) == form.split("-")[0]
    r = import_logs("nmea", [log], tmp_path / "g.mcap", device="gyro", latency_s=0.05)
    heads = [m for m, _ in _read(tmp_path / "g.mcap")["/heading"]]
    assert len(heads) == 100 and r.time_form == form.split("-")[0]
    # HDT carries no time: receive time (the line's) minus the latency given
    np.testing.assert_array_equal([h.time_ns for h in heads], gyro.t_ns[::2])
    raw = [m for m, _ in _read(tmp_path / "g.mcap")["/raw/gyro"]]
    assert b"".join(m.data for m in raw) == b"".join(gyro.payloads)  # the prefixes are not device bytes


def _gga_only(tmp_path) -> pathlib.Path:
    gnss = S.gnss_stream(4.0)
    log = tmp_path / "gga.nmea"
    log.write_bytes(b"".join(p for p in gnss.payloads if p[3:6] == b"GGA"))
    return log


def test_a_time_of_day_only_log_needs_a_date(tmp_path):
    log = _gga_only(tmp_path)
    with pytest.raises(LogImportError, match="no date in the log"):
        import_logs("nmea", [log], tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()
    import_logs("nmea", [log], tmp_path / "x.mcap", date="2019-11-12")
    fixes = [m for m, _ in _read(tmp_path / "x.mcap")["/gnss/fix"]]
    np.testing.assert_array_equal([m.time_ns for m in fixes], _gga_times(S.gnss_stream(4.0)))


def test_the_command_line_says_it_in_one_line(tmp_path):
    log = _gga_only(tmp_path)
    cmd = [sys.executable, "-m", "seatrial", "import", "nmea", str(log), "-o", str(tmp_path / "y.mcap")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines() == [
        f"seatrial: {log}: no date in the log (no RMC or ZDA) and no time on its lines: "
        "give the date of the trial with --date YYYY-MM-DD"]
    r = subprocess.run(cmd + ["--date", "2019-11-12"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "wrote 20 messages" in r.stderr
