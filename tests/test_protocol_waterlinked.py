"""recorder.protocols.waterlinked: reports as Water Linked's protocol document prints them, errors, encoder."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from recorder.protocols import waterlinked as wl
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_D
from tests._protocol_harness import blocks, decode_reads

VELOCITY = (b'{"time": 106.3935775756836, "vx": -3.713480691658333e-05, "vy": 5.703703573090024e-05, '
            b'"vz": 2.4990416932269e-05, "fom": 0.00016016385052353144, "covariance": [[2.4e-08, -3.3e-09, -1.6e-09], '
            b'[-3.3e-09, 1.4e-08, 4.0e-10], [-1.6e-09, 4.0e-10, 1.0e-09]], "altitude": 0.4949815273284912, '
            b'"transducers": [{"id": 0, "velocity": 0.00010825289791682735, "distance": 0.5568000078201294, '
            b'"rssi": -30.494251251220703, "nsd": -88.73271179199219, "beam_valid": true}], '
            b'"velocity_valid": true, "status": 0, "format": "json_v3.1", "type": "velocity", '
            b'"time_of_validity": 1638191471563017, "time_of_transmission": 1638191471752336}\r\n')
POSITION = (b'{"ts": 1638191472.809, "x": 12.43563, "y": 64.37452, "z": 1.36135, "std": 0.0246, "roll": 0.2468, '
            b'"pitch": 0.1234, "yaw": 123.5678, "type": "position_local", "status": 0, "format": "json_v3.1"}\n')
RESPONSE = b'{"response_to": "get_config", "success": true, "error_message": "", "result": {}, "format": "json_v3.1", "type": "response"}\n'


@pytest.mark.parametrize("size", [1, 13, 4096])
def test_velocity_and_dead_reckoning_reports(size):
    dec, out, _ = decode_reads("waterlinked", blocks(VELOCITY + RESPONSE + POSITION, size), device="a50")
    assert [t for t, _ in out] == ["/dvl", "/dvl/position"]
    v, p = out[0][1], out[1][1]
    assert v.time_ns == 1638191471563017000 and v.frame_id == "a50" and v.velocity_frame == DVL_VELOCITY_FRAME_D
    assert v.bottom_lock and (v.bottom_velocity_d.x, v.bottom_velocity_d.y, v.bottom_velocity_d.z) == (
        -3.713480691658333e-05, 5.703703573090024e-05, 2.4990416932269e-05)
    assert v.depth_m == 0.4949815273284912
    assert p.time_ns == 1638191472809000000 and (p.x_m, p.y_m, p.z_m, p.sd_m) == (12.43563, 64.37452, 1.36135, 0.0246)
    assert math.degrees(p.yaw_rad) == pytest.approx(123.5678) and math.degrees(p.roll_rad) == pytest.approx(0.2468)
    c = dec.counts()
    assert c["unknown"] == 1 and c["parse_errors"] == 0 and c["messages"] == 2


def test_invalid_velocity_and_times_from_receive():
    bad = json.loads(VELOCITY)
    bad.update(velocity_valid=False, vx=-1.0, altitude=-1.0)
    del bad["time_of_validity"]
    uptime = json.loads(POSITION)
    uptime["ts"] = 49056.809  # a device's uptime, not a UTC time
    lines = (json.dumps(bad) + "\n" + json.dumps(uptime) + "\n").encode()
    _, out, _ = decode_reads("waterlinked", [lines], t0_ns=10_000_000, latency_ns=2_000_000)
    v, p = out[0][1], out[1][1]
    assert not v.bottom_lock and math.isnan(v.depth_m) and v.time_ns == 8_000_000
    assert p.time_ns == 8_000_000


def test_bad_lines_are_counted_never_raised():
    junk = (b"wrz,0.1,0.2\n" + b'xx{"type": "velocity", "vx": "fast"}\n' + b"{not json\n" + b"[1, 2]\n"
            + b'{"type": "position_local", "x": 1}\n' + b"z" * 70_000 + VELOCITY)
    dec, out, _ = decode_reads("waterlinked", blocks(junk, 1000))
    c = dec.counts()
    assert c["parse_errors"] == 3 and c["garbage_bytes"] == 11 + 2 + 6 + 70_000
    assert [t for t, _ in out] == ["/dvl"] and c["messages"] == 1


def test_encoder_round_trip():
    rng = np.random.default_rng(5)
    t0 = 1_700_000_000_123_456_000
    lines, truth = [], []
    for k in range(25):
        v = rng.normal(0, 1, 3)
        valid = k % 6 != 5
        t = t0 + k * 66_000_000
        lines.append(wl.encode_velocity(t, v, valid=valid, altitude_m=3.0 + k))
        lines.append(wl.encode_position(t, *rng.normal(0, 50, 3), yaw_deg=10.0 * k))
        truth.append((t, v, valid))
    dec, out, _ = decode_reads("waterlinked", blocks(b"".join(lines), 100))
    vel = [m for t, m in out if t == "/dvl"]
    pos = [m for t, m in out if t == "/dvl/position"]
    assert len(vel) == len(pos) == 25 and dec.counts()["parse_errors"] == 0
    for m, (t, v, valid) in zip(vel, truth):
        assert m.time_ns == t and m.bottom_lock == valid  # us on the wire; t is whole us
        if valid:
            assert [m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z] == v.tolist()
    assert all(abs(p.time_ns - t) <= 1000 for p, (t, _, _) in zip(pos, truth))
