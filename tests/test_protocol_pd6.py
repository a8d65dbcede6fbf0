"""recorder.protocols.pd6: a ping laid out as the Pathfinder DVL Guide's PD6 table, errors, and the encoder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recorder.protocols import pd6
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_D, DVL_VELOCITY_FRAME_NED, DVL_VELOCITY_FRAME_SHIP
from tests._protocol_harness import blocks, decode_reads

# a ping with the lines of Table 50 of the Pathfinder DVL Guide (PD6) in its order, padded fields, water
# track invalid, and a Pathfinder health-monitor line (values made up in the format's widths)
PING = (b":SA, -2.31, +1.28, 279.58\r\n"
        b":TS,04081111563644,35.0,+21.0,   0.0,1524.0,  0\r\n"
        b":WI,-32768,-32768,-32768,-32768,V\r\n"
        b":WS,-32768,-32768,-32768,V\r\n"
        b":WE,-32768,-32768,-32768,V\r\n"
        b":WD,+00000000.00,+00000000.00,+00000000.00,   0.00,000.00\r\n"
        b":BI,   +24,   -47,   -22,    -7,A\r\n"
        b":BS,   +42,   +30,   -22,A\r\n"
        b":BE,   +25,   -47,   -22,A\r\n"
        b":BD,+00000000.00,+00000000.00,+00000000.00,  48.29,  0.00\r\n"
        b":HM,G,G,0000,0000,24.000,0.512,00.000\r\n")


@pytest.mark.parametrize("size", [1, 5, 1000])
def test_a_ping_in_the_manuals_layout(size):
    dec, out, per = decode_reads("pd6", blocks(PING, size), options={"time": "rtc"})
    assert len(out) == 1 and per[-1] >= 0
    topic, m = out[0]
    assert topic == "/dvl"
    import datetime as dt
    assert m.time_ns == int((dt.datetime(2004, 8, 11, 11, 56, 36, 440000) - dt.datetime(1970, 1, 1)).total_seconds() * 1e6) * 1000
    # the instrument line wins: X +24 (starboard), Y -47 (forward), Z -22 (toward the bottom) mm/s
    assert m.velocity_frame == DVL_VELOCITY_FRAME_D and m.bottom_lock and not m.water_lock
    assert (m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z) == pytest.approx((-0.047, 0.024, 0.022))
    assert m.has_error_velocity and m.error_velocity_mps == pytest.approx(-0.007)
    assert math.degrees(m.heading_rad) == pytest.approx(279.58) and math.degrees(m.pitch_rad) == pytest.approx(-2.31)
    assert math.degrees(m.roll_rad) == pytest.approx(1.28)
    assert m.salinity_ppt == 35.0 and m.temperature_c == 21.0 and m.speed_of_sound_mps == 1524.0
    assert m.depth_m == pytest.approx(48.29)
    assert dec.counts()["parse_errors"] == 0 and dec.counts()["messages"] == 1 and dec.counts()["unknown"] == 0


def test_ship_and_earth_lines_alone():
    ship = b"".join(l + b"\r\n" for l in PING.split(b"\r\n") if l[:3] in (b":SA", b":TS", b":BS", b":BD"))
    _, out, _ = decode_reads("pd6", [ship])
    m = out[0][1]
    assert m.velocity_frame == DVL_VELOCITY_FRAME_SHIP
    assert (m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z) == pytest.approx((0.030, 0.042, 0.022))
    earth = b"".join(l + b"\r\n" for l in PING.split(b"\r\n") if l[:3] in (b":BE", b":BD"))
    _, out, _ = decode_reads("pd6", [earth], t0_ns=5_000, latency_ns=1_000)
    m = out[0][1]
    assert m.velocity_frame == DVL_VELOCITY_FRAME_NED and m.time_ns == 4_000 and not m.has_device_sensors
    assert (m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z) == pytest.approx((-0.047, 0.025, 0.022))


def test_bad_lines_are_counted_never_raised():
    bad = (b"noise without a colon\r\n" + b":SA,abc,+1.28,279.58\r\n" + b":XX,1,2\r\n" + b":BI,+1,+2\r\n"
           + b"x" * 500 + PING + b":TS,0408111156,35.0\r\n")
    dec, out, _ = decode_reads("pd6", blocks(bad, 64))
    c = dec.counts()
    assert c["unknown"] == 1 and c["parse_errors"] == 3 and c["garbage_bytes"] >= 500 + 23
    assert [round(m.bottom_velocity_d.x, 3) for _, m in out] == [-0.047]
    assert c["messages"] == len(out)


def test_a_ping_without_bd_goes_out_at_the_next_ping_or_flush():
    no_bd = b"".join(l + b"\r\n" for l in PING.split(b"\r\n") if l and not l.startswith(b":BD"))
    dec, out, per = decode_reads("pd6", [no_bd, no_bd])
    assert per == [0, 1] and len(out) == 2  # the second went out on flush
    assert not dec.has_pending()


@pytest.mark.parametrize("frame,code", [("I", DVL_VELOCITY_FRAME_D), ("S", DVL_VELOCITY_FRAME_SHIP),
                                        ("E", DVL_VELOCITY_FRAME_NED)])
def test_encoder_round_trip(frame, code):
    rng = np.random.default_rng(11)
    t0 = 1_700_000_000_000_000_000
    pings, truth = [], []
    for k in range(20):
        v = rng.normal(0, 1.5, 3) if k % 4 else None
        w = rng.normal(0, 1.0, 3)
        t = t0 + k * 250_000_000
        pings.append(pd6.encode_ping(t, v, water_v_d=w, frame=frame, heading_deg=18 * k, pitch_deg=-1.25,
                                     roll_deg=0.5, range_m=12.34 + k, error_mps=0.01))
        truth.append((t, v, w))
    dec, out, _ = decode_reads("pd6", blocks(b"".join(pings), 37), options={"time": "rtc"})
    assert len(out) == 20 and dec.counts()["parse_errors"] == 0
    for (_, m), (t, v, w) in zip(out, truth):
        assert m.time_ns == t and m.velocity_frame == code and m.bottom_lock == (v is not None)
        if v is not None:
            got = np.array([m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z])
            assert np.max(np.abs(got - v)) <= 0.0005 + 1e-12
        gw = np.array([m.water_velocity_d.x, m.water_velocity_d.y, m.water_velocity_d.z])
        assert m.water_lock and np.max(np.abs(gw - w)) <= 0.0005 + 1e-12
        assert m.depth_m == pytest.approx(12.34 + (t - t0) // 250_000_000, abs=1e-9)
