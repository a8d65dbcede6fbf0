"""Water Linked DVL-A50 / A125: the JSON protocol over TCP (port 16171), one report a line.

Reports (Water Linked's public "DVL protocol", JSON ``format`` json_v3):

``"type": "velocity"``
    ``vx, vy, vz`` m/s, the DVL's velocity over the bottom in its own frame
    (x forward, y right, z down: the d frame as it is); ``velocity_valid``;
    ``altitude`` m (distance to the bottom, negative when unknown); ``fom``
    m/s; ``covariance`` 3x3; ``transducers`` per beam (``velocity``,
    ``distance`` along the beam, ``rssi``, ``nsd``, ``beam_valid``);
    ``status``; ``time_of_validity`` and ``time_of_transmission`` (us since
    the Unix epoch) -> ``/dvl``.
``"type": "position_local"``
    dead reckoning: ``x, y, z`` m, ``std`` m, ``roll, pitch, yaw`` degrees,
    ``ts`` s since the epoch (a value below 1e9 is the device's uptime:
    receive time used), ``status`` -> ``/dvl/position``.

Anything else well-formed (command ``"response"`` lines, other report
types) is counted as ``unknown``; a line that is not JSON, or a report with
a field of the wrong type, is a ``parse_error``; bytes before a ``{`` are
garbage. Time: ``time_of_validity`` (``ts``) when present, else receive time
minus the device latency. The beams' along-beam distances are not vertical
ranges, so they do not go into ``beam_range_m``; the covariance and figure
of merit have no field in the contract yet.

The JSON is read with the standard library: Water Linked's own Python
example client only prints the reports.
"""

from __future__ import annotations

import json
import math

from recorder.protocols import COUNT_KEYS, Context, Decoder, Protocol, register
from schemas.messages import Dvl, DvlPosition
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_D

MAX_LINE = 1 << 16


class WaterLinkedDecoder(Decoder):
    """One Water Linked DVL's TCP stream: ``/dvl`` and ``/dvl/position`` out."""

    def __init__(self, context: Context):
        self.context = context
        self.dvl_topic = context.topic_prefix + "/dvl"
        self.position_topic = context.topic_prefix + "/dvl/position"
        self._buf = bytearray()
        self._counts = dict.fromkeys(COUNT_KEYS, 0)
        self.last_error = ""

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list:
        buf = self._buf
        buf += data
        out: list = []
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > MAX_LINE:  # no line end in sight: keep only from the last "{"
                    cut = buf.rfind(b"{")
                    cut = len(buf) if cut <= 0 else cut
                    self._counts["garbage_bytes"] += cut
                    del buf[:cut]
                break
            line = bytes(buf[:nl])
            del buf[: nl + 1]
            self._line(line, t_rx_ns, out)
        self._counts["messages"] += len(out)
        return out


    # ---- internals

    def _line(self, line: bytes, t_rx_ns: int, out: list) -> None:
        start = line.find(b"{")
        if start < 0:
            self._counts["garbage_bytes"] += len(line)
            return
        self._counts["garbage_bytes"] += start
        try:
            report = json.loads(line[start:])
            if not isinstance(report, dict):
                raise ValueError("not a JSON object")
            kind = report.get("type")
            if kind == "velocity":
                out.append((self.dvl_topic, self._velocity(report, t_rx_ns)))
            elif kind == "position_local":
                out.append((self.position_topic, self._position(report, t_rx_ns)))
            else:
                self._counts["unknown"] += 1
        except (ValueError, TypeError, KeyError) as exc:
            self._counts["parse_errors"] += 1
            self.last_error = f"{type(exc).__name__}: {exc}"[:200]

    def _time(self, value, scale_ns: float, t_rx_ns: int) -> int:
        if value is None:
            return t_rx_ns - self.context.latency_ns
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"bad time {value!r}")
        if isinstance(value, int) and scale_ns == 1000:
            return value * 1000
        return int(round(value * scale_ns / 1000)) * 1000  # whole us: a float of seconds holds no more

    def _velocity(self, r: dict, t_rx_ns: int) -> Dvl:
        v = [_float(r, k) for k in ("vx", "vy", "vz")]
        valid = r.get("velocity_valid", True)
        if not isinstance(valid, bool):
            raise ValueError(f"velocity_valid {valid!r}")
        altitude = _float(r, "altitude") if "altitude" in r else math.nan
        m = Dvl(time_ns=self._time(r.get("time_of_validity"), 1000, t_rx_ns), frame_id=self.context.device,
                velocity_frame=DVL_VELOCITY_FRAME_D, status=int(r.get("status", 0)) & 0xFFFFFFFF,
                depth_m=altitude if altitude >= 0 else math.nan)
        if valid and all(math.isfinite(x) for x in v):
            m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z = v
            m.bottom_lock = True
        return m

    def _position(self, r: dict, t_rx_ns: int) -> DvlPosition:
        ts = r.get("ts")
        if isinstance(ts, (int, float)) and not isinstance(ts, bool) and ts < 1e9:
            ts = None  # seconds since the device started (firmware before Unix time), not a UTC time
        return DvlPosition(time_ns=self._time(ts, 1e9, t_rx_ns), frame_id=self.context.device,
                           x_m=_float(r, "x"), y_m=_float(r, "y"), z_m=_float(r, "z"),
                           sd_m=_float(r, "std") if "std" in r else math.nan,
                           roll_rad=math.radians(_float(r, "roll")), pitch_rad=math.radians(_float(r, "pitch")),
                           yaw_rad=math.radians(_float(r, "yaw")), status=int(r.get("status", 0)) & 0xFFFFFFFF)


def _float(r: dict, key: str) -> float:
    value = r[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key} {value!r} is not a number")
    return float(value)


# --------------------------------------------------------------------------- encoder


def encode_velocity(t_valid_ns: int, v_d, *, valid: bool = True, altitude_m: float = -1.0, fom_mps: float = 0.002,
                    status: int = 0, period_ms: float = 66.7, transmission_delay_ns: int = 60_000_000) -> bytes:
    """One ``velocity`` report line (times in whole us, values exact as JSON floats)."""
    tov = int(t_valid_ns // 1000)
    vx, vy, vz = (float(x) for x in v_d)
    beam = [{"id": i, "velocity": 0.0, "distance": altitude_m / 0.92 if altitude_m > 0 else -1.0, "rssi": -40.0,
             "nsd": -90.0, "beam_valid": bool(valid)} for i in range(4)]
    report = {"time": period_ms, "vx": vx, "vy": vy, "vz": vz, "fom": fom_mps,
              "covariance": [[fom_mps**2, 0.0, 0.0], [0.0, fom_mps**2, 0.0], [0.0, 0.0, fom_mps**2]],
              "altitude": float(altitude_m), "transducers": beam, "velocity_valid": bool(valid), "status": int(status),
              "format": "json_v3.1", "type": "velocity", "time_of_validity": tov,
              "time_of_transmission": tov + transmission_delay_ns // 1000}
    return (json.dumps(report) + "\n").encode("ascii")


def encode_position(t_ns: int, x_m: float, y_m: float, z_m: float, *, sd_m: float = 0.1, roll_deg: float = 0.0,
                    pitch_deg: float = 0.0, yaw_deg: float = 0.0, status: int = 0) -> bytes:
    """One ``position_local`` (dead reckoning) report line; ``ts`` in s."""
    report = {"ts": t_ns / 1e9, "x": float(x_m), "y": float(y_m), "z": float(z_m), "std": float(sd_m),
              "roll": float(roll_deg), "pitch": float(pitch_deg), "yaw": float(yaw_deg), "type": "position_local",
              "status": int(status), "format": "json_v3.1"}
    return (json.dumps(report) + "\n").encode("ascii")


register(Protocol("waterlinked", WaterLinkedDecoder, "Water Linked DVL-A50/A125 JSON over TCP (velocity, "
                  "position_local)", import_name="waterlinked", topics=("/dvl/position",)))

__all__ = ["WaterLinkedDecoder", "encode_position", "encode_velocity"]
