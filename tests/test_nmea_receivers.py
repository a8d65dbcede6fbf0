"""What 116 real receivers' NMEA logs showed (issue 13), one test each, on real sentences.

The sentences are written out by hand, checksums included (the first test checks every one
of them), so that a test fails if the decoder, not the test, gets a sentence wrong.
"""

from __future__ import annotations

import datetime as dt
import math
import pathlib
import subprocess
import sys

import numpy as np

from recorder import protocols
from recorder.clock import Clock
from recorder.config import parse_config
from recorder.processor import Processor, write_message
from recorder.protocols.nmea import checksum_ok
from schemas.dataset import DatasetReader, DatasetWriter

ROOT = pathlib.Path(__file__).resolve().parents[1]
S = 10**9
T_RX = int(dt.datetime(1994, 3, 23, 12, 35, 30, tzinfo=dt.timezone.utc).timestamp()) * S

EMPTY_HEMISPHERE = b"$GPGGA,123519,4807.038,,01131.000,,1,08,0.9,545.4,M,46.9,M,,*4C"
BAD_HEMISPHERE = b"$GPGGA,123520,4807.038,X,01131.000,Y,1,08,0.9,545.4,M,46.9,M,,*47"
LAT_9999 = b"$GPGGA,123521,9999.000,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4C"
LON_181 = b"$GPGGA,123522,4807.038,N,18131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
ALT_1E308 = b"$GPGGA,123523,4807.038,N,01131.000,E,1,08,0.9,1e308,M,46.9,M,,*0F"
NEG_HDOP = b"$GPGGA,123524,4807.038,N,01131.000,E,1,08,-0.9,545.4,M,46.9,M,,*64"
QUALITY_0 = b"$GPGGA,123525,4807.038,N,01131.000,E,0,00,,,M,,M,,*5D"
NO_POSITION = b"$GPGGA,123526,,,,,1,08,0.9,,M,,M,,*49"
GOOD = b"$GPGGA,123527,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4A"
NEG_GST = b"$GPGST,123527.00,1.0,1.5,1.0,0.0,-1.2,0.8,2.0*77"
HDT_M400 = b"$HEHDT,-400.0,T*06"
HDT_400 = b"$HEHDT,400.0,T*2B"
HDT_GOOD = b"$HEHDT,274.07,T*19"
RMC_NEG_SPEED = b"$GPRMC,123528.00,A,4807.038,N,01131.000,E,-5.0,084.4,230394,,,A*7C"
RMC_COURSE_400 = b"$GPRMC,123529.00,A,4807.038,N,01131.000,E,5.0,400.0,230394,,,A*5C"
LEAP = [
    b"$GPZDA,235959.00,31,12,2016,00,00*63",
    b"$GPGGA,235959.50,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*60",
    b"$GPRMC,235960.00,A,4807.038,N,01131.000,E,5.0,084.4,311216,,,A*5C",
    b"$GPGGA,235960.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*6F",
    b"$GPGGA,235960.50,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*6A",
    b"$GPZDA,000000.00,01,01,2017,00,00*62",
    b"$GPGGA,000000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*64",
]
NOT_LEAP = [b"$GPGGA,235961.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*6E",
            b"$GPGGA,125960.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*6D"]
ALL = [EMPTY_HEMISPHERE, BAD_HEMISPHERE, LAT_9999, LON_181, ALT_1E308, NEG_HDOP, QUALITY_0, NO_POSITION, GOOD,
       NEG_GST, HDT_M400, HDT_400, HDT_GOOD, RMC_NEG_SPEED, RMC_COURSE_400, *LEAP, *NOT_LEAP]


def decode(*sentences: bytes, t_rx: int = T_RX):
    """Every message the registered nmea decoder makes of these sentences, and its counts."""
    dec = protocols.decoder("nmea", protocols.Context("gnss"))
    out = []
    for i, s in enumerate(sentences):
        out += dec.feed(s + b"\r\n", i * S // 10, t_rx + i * S // 10)
    out += dec.flush()
    return out, dec.counts()


def fixes(out):
    return [m for topic, m in out if topic == "/gnss/fix"]


def test_every_sentence_here_has_a_correct_checksum():
    assert all(checksum_ok(s) for s in ALL)
    _, counts = decode(*ALL)
    assert counts["checksum_errors"] == 0


def test_empty_or_invalid_hemisphere_is_no_position_not_0_0():
    for sentence in (EMPTY_HEMISPHERE, BAD_HEMISPHERE):
        out, counts = decode(sentence)
        (fix,) = fixes(out)
        assert math.isnan(fix.latitude_deg) and math.isnan(fix.longitude_deg)
        assert fix.invalid
        assert counts["parse_errors"] == 1


def test_out_of_range_values_are_rejected_or_marked_invalid_and_counted():
    for sentence in (LAT_9999, LON_181):  # 9999 would be 99 deg 99 min = 100.65 deg
        out, counts = decode(sentence)
        (fix,) = fixes(out)
        assert math.isnan(fix.latitude_deg) and fix.invalid and counts["parse_errors"] == 1
    out, counts = decode(ALT_1E308)
    (fix,) = fixes(out)
    assert math.isnan(fix.height_m) and fix.invalid and counts["parse_errors"] == 1
    out, counts = decode(NEG_HDOP)
    (fix,) = fixes(out)
    assert math.isnan(fix.hdop) and not fix.invalid and counts["parse_errors"] == 1  # the position is good
    assert fix.latitude_deg == 48 + 7.038 / 60
    out, counts = decode(GOOD, NEG_GST)
    (fix,) = fixes(out)
    assert math.isnan(fix.sd_north_m) and fix.sd_east_m == 0.8 and fix.sd_down_m == 2.0
    assert counts["parse_errors"] == 1
    for sentence in (HDT_M400, HDT_400):  # -400 is not 320 deg
        out, counts = decode(sentence)
        assert [t for t, _ in out] == [] and counts["parse_errors"] == 1
    out, counts = decode(HDT_GOOD)
    assert [t for t, _ in out] == ["/heading"] and out[0][1].valid
    assert abs(math.degrees(out[0][1].heading_rad) - 274.07) < 1e-9
    for sentence in (RMC_NEG_SPEED, RMC_COURSE_400):
        out, counts = decode(sentence)
        assert [t for t, _ in out] == [] and counts["parse_errors"] == 1


def test_a_good_fix_is_valid():
    out, counts = decode(GOOD)
    (fix,) = fixes(out)
    assert not fix.invalid and fix.quality == 1 and counts["parse_errors"] == 0
    assert fix.latitude_deg == 48 + 7.038 / 60 and fix.longitude_deg == 11 + 31.0 / 60
    assert abs(fix.height_m - (545.4 + 46.9)) < 1e-9


def test_no_fix_is_kept_marked_invalid_and_kept_off_the_map_and_the_methods(tmp_path):
    out, counts = decode(QUALITY_0, NO_POSITION, GOOD)
    q0, nopos, good = fixes(out)
    assert q0.invalid and q0.quality == 0 and q0.latitude_deg == 48 + 7.038 / 60  # kept as sent
    assert nopos.invalid and math.isnan(nopos.latitude_deg)
    assert not good.invalid
    assert counts["parse_errors"] == 0  # the receiver said so: not an error
    path = tmp_path / "fixes.mcap"
    with DatasetWriter(path) as w:
        for topic, m in out:
            write_message(w, topic, m, m.time_ns)
    topics = [t for t, _, _ in DatasetReader(path).decoded()]
    assert topics.count("/gnss/fix") == 3 and topics.count("/gnss/location") == 1
    (loc,) = [m for t, m, _ in DatasetReader(path).decoded(["/gnss/location"])]
    assert loc.latitude == good.latitude_deg
    from nav.dataset import load

    trial = load(path, streams=("gnss_fix",))
    assert len(trial.gnss_fix["t_ns"]) == 1
    assert trial.gnss_fix["lat_rad"][0] == math.radians(good.latitude_deg)


def _utc(*a) -> int:
    return int(dt.datetime(*a, tzinfo=dt.timezone.utc).timestamp()) * S


def test_the_leap_second_is_accepted_and_its_fixes_stay_in_order():
    out, counts = decode(*LEAP, t_rx=_utc(2016, 12, 31, 23, 59, 59))
    times = [m.time_ns for m in fixes(out)]
    day_end = _utc(2017, 1, 1)
    assert counts["parse_errors"] == 0
    assert times == [day_end - S // 2, day_end - 1_000_000, day_end - 1_000_000 + 500_000, day_end]
    assert np.all(np.diff(times) > 0)
    (vel,) = [m for t, m in out if t == "/gnss/velocity"]  # the RMC of the leap second
    assert vel.time_ns == day_end - 1_000_000
    out, counts = decode(*NOT_LEAP)  # 61 s, or 60 s at another minute, is no leap second
    assert fixes(out) == [] and counts["parse_errors"] == 2


HOLD_CFG = """
[devices.gnss]
transport = "udp"
port = 1
[devices.gyro]
transport = "udp"
port = 2
"""


def test_raw_log_times_never_go_back_when_gnss_time_is_behind_the_host():
    utc0 = _utc(2016, 12, 31, 12, 0, 0)
    host = utc0 + 3 * S  # the host clock 3 s ahead of GNSS time
    out = []
    p = Processor(parse_config(HOLD_CFG), Clock(host), lambda topic, m, t: out.append((topic, m, t)))
    zda = [b"$GPZDA,120000.00,31,12,2016,00,00*61", b"$GPZDA,120001.00,31,12,2016,00,00*60",
           b"$GPZDA,120002.00,31,12,2016,00,00*63", b"$GPZDA,120003.00,31,12,2016,00,00*62",
           b"$GPZDA,120004.00,31,12,2016,00,00*65"]
    assert all(checksum_ok(z) for z in zda)
    p.data("gyro", S // 2, HDT_GOOD + b"\r\n")
    gga = b"$GPGGA,115959.90,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*6D"
    assert checksum_ok(gga)
    p.data("gnss", S // 2 + 1, gga + b"\r\n")
    for k in range(5):
        p.data("gnss", (k + 1) * S, zda[k] + b"\r\n")
        p.data("gyro", (k + 1) * S + S // 2, HDT_GOOD + b"\r\n")
    p.close(7 * S)
    for dev in ("gnss", "gyro"):
        raw = [(m, t) for topic, m, t in out if topic == f"/raw/{dev}"]
        logs = [t for _, t in raw]
        assert len(raw) == 6
        assert np.all(np.diff(logs) >= 0), f"/raw/{dev} log times go back: {np.diff(logs)}"
        assert raw[0][0].time_ns == host + raw[0][0].monotonic_ns  # the record keeps the host's guess
        assert raw[-1][0].time_ns == raw[-1][1]                      # and later the GNSS time
        assert abs(raw[-1][1] - (utc0 + raw[-1][0].monotonic_ns - S)) < S // 100
    assert [m.sequence for m, _ in ((m, t) for topic, m, t in out if topic == "/raw/gnss")] == list(range(6))


def test_a_capture_file_that_does_not_exist_is_one_line_and_an_exit(tmp_path):
    cfg = tmp_path / "trial.toml"
    missing = tmp_path / "nowhere" / "gnss.nmea"
    cfg.write_text(f'[devices.gnss]\ntransport = "file"\npath = "{missing}"\n')
    r = subprocess.run([sys.executable, "-m", "seatrial", "record", str(cfg), "-o", str(tmp_path / "out.mcap"),
                        "--no-status"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert lines == [f"seatrial: {missing}: cannot open capture of device 'gnss': No such file or directory"]
    assert not (tmp_path / "out.mcap").exists()
