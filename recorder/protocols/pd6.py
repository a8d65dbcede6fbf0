"""Teledyne RDI PD6: the ASCII output of Workhorse and Navigator DVLs.

One ping is a group of lines (Teledyne's PD6, e.g. Table 50 of the
Pathfinder DVL Guide, April 2018; the Workhorse manual has the same), each
``:XX,`` fields, CR LF, no checksum, in the order SA, TS, WI, WS, WE, WD,
BI, BS, BE, BD (a Pathfinder adds HM, its health monitor, recognised and not
decoded)::

    :SA,±PP.PP,±RR.RR,HHH.HH                      pitch, roll, heading (deg)
    :TS,YYMMDDHHmmsshh,SS.S,±TT.T,DDDD.D,CCCC.C,BBB  time, salinity ppt, temperature C,
                                                  transducer depth m, sound speed m/s, BIT
    :WI / :BI,±X,±Y,±Z,±E,S                       water / bottom, instrument frame, mm/s, A/V
    :WS / :BS,±T,±L,±N,S                          ship frame: transverse, longitudinal, normal
    :WE / :BE,±E,±N,±U,S                          earth frame: east, north, up
    :WD / :BD,±E,±N,±U,RANGE,TIME                 earth distance made good (m), range to the
                                                  bottom (water-mass centre) m, s since last good

PD6 velocities are the DVL's movement (unlike PD0's bottom velocity; the
Pathfinder DVL Guide: beam 3 going forward gives a positive Y, beam 2 a
positive X, the bottom coming toward a down-facing face a negative Z):
``+X``/``+T`` starboard, ``+Y``/``+L`` forward, ``+Z``/``+N`` away from the
bottom, so the message frame gets (Y, X, -Z) (d or ship) or (N, E, -U)
(NED). -32768 is invalid. Which one reaches ``bottom_velocity_d``: the
instrument line if sent, else ship, else earth (``velocity_frame`` says
which). A ping's ``Dvl`` goes out at its ``BD`` line (the last of the group),
at the next ``SA`` or ``TS``, or on ``flush``.

Time: ``options["time"]`` ``"receive"`` (default) or ``"rtc"`` (the TS time,
plus ``rtc_offset_s``), as for PD0.

No maintained Python parser of PD6 exists (searched PyPI and code): this
one is short.
"""

from __future__ import annotations

import math

from recorder.protocols import COUNT_KEYS, Context, Decoder, Protocol, register
from schemas.messages import Dvl
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_D, DVL_VELOCITY_FRAME_NED, DVL_VELOCITY_FRAME_SHIP

MAX_LINE = 200
INVALID = -32768
_FRAME_OF = {"I": DVL_VELOCITY_FRAME_D, "S": DVL_VELOCITY_FRAME_SHIP, "E": DVL_VELOCITY_FRAME_NED}
_PREFERENCE = "ISE"
KNOWN = {b"SA", b"TS", b"WI", b"BI", b"WS", b"BS", b"WE", b"BE", b"WD", b"BD"}
IGNORED = {b"HM"}  # recognised, not decoded


class Pd6Error(ValueError):
    """A PD6 line whose fields cannot be read."""


def _num(s: bytes) -> float:
    try:
        return float(s)
    except ValueError:
        raise Pd6Error(f"not a number: {s!r}") from None


def _velocity(fields: list[bytes], kind: str) -> tuple[tuple[float, float, float], bool, float]:
    """(message-frame velocity m/s, valid, error velocity m/s or NaN) of a WI/BI/WS/BS/WE/BE line."""
    n = 4 if kind == "I" else 3
    if len(fields) < n + 1:
        raise Pd6Error(f"{len(fields)} fields, expected {n + 1}")
    raw = [int(_num(f)) for f in fields[:n]]
    status = fields[n].strip()
    ok = status == b"A" and all(v != INVALID for v in raw[:3])
    a, b, c = (v * 0.001 for v in raw[:3])
    v = (b, a, -c)  # (starboard|east, forward|north, up) -> forward|north, starboard|east, down
    err = raw[3] * 0.001 if kind == "I" and raw[3] != INVALID else math.nan
    return v, ok, err


def _clock_ns(text: bytes) -> int:
    import datetime as _dt

    s = text.strip().decode("ascii", "replace")
    if len(s) != 14 or not s.isdigit():
        raise Pd6Error(f"TS time {s!r}")
    y, mo, d, h, mi, se, cs = (int(s[i : i + 2]) for i in range(0, 14, 2))
    try:
        t = _dt.datetime(2000 + y, mo, d, h, mi, se)
    except ValueError as exc:
        raise Pd6Error(f"TS time {s!r}: {exc}") from None
    return (t - _dt.datetime(1970, 1, 1)) // _dt.timedelta(seconds=1) * 10**9 + cs * 10**7


class Pd6Decoder(Decoder):
    """One PD6 device: lines in, one ``/dvl`` message per ping out."""

    import_options = {"time": "rtc"}

    def __init__(self, context: Context):
        self.context = context
        opts = context.options
        self.time_mode = str(opts.get("time", "receive"))
        if self.time_mode not in ("receive", "rtc"):
            raise ValueError(f"pd6: option time must be 'receive' or 'rtc', not {self.time_mode!r}")
        self.rtc_offset_ns = int(round(float(opts.get("rtc_offset_s", 0.0)) * 1e9))
        self.topic = context.topic_prefix + "/dvl"
        self._buf = bytearray()
        self._ping: dict | None = None
        self._counts = dict.fromkeys(COUNT_KEYS, 0)
        self.last_error = ""

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list:
        buf = self._buf
        buf += data
        out: list = []
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > MAX_LINE:  # no line end in sight: garbage, keep looking from the next ':'
                    cut = buf.find(b":", 1)
                    cut = len(buf) if cut < 0 else cut
                    self._counts["garbage_bytes"] += cut
                    del buf[:cut]
                    continue
                break
            line = bytes(buf[: nl + 1])
            del buf[: nl + 1]
            self._line(line, t_rx_ns, out)
        self._counts["messages"] += len(out)
        return out

    def has_pending(self) -> bool:
        return self._ping is not None

    def flush(self) -> list:
        out: list = []
        self._finish(out)
        self._counts["messages"] += len(out)
        return out

    # ---- internals

    def _line(self, line: bytes, t_rx_ns: int, out: list) -> None:
        start = line.find(b":")
        if start < 0:
            self._counts["garbage_bytes"] += len(line)
            return
        self._counts["garbage_bytes"] += start
        text = line[start + 1 :].rstrip(b"\r\n")
        fields = text.split(b",")
        tag = fields[0]
        if tag not in KNOWN:
            if tag not in IGNORED:
                self._counts["unknown"] += 1
            return
        try:
            self._field(tag, fields[1:], t_rx_ns, out)
        except Pd6Error as exc:
            self._counts["parse_errors"] += 1
            self.last_error = f"{tag.decode()}: {exc}"

    def _start(self, t_rx_ns: int) -> dict:
        if self._ping is None:
            self._ping = {"t_rx": t_rx_ns}
        return self._ping

    def _field(self, tag: bytes, f: list[bytes], t_rx_ns: int, out: list) -> None:
        if tag in (b"SA", b"TS"):
            if tag == b"SA":
                if len(f) < 3:
                    raise Pd6Error(f"{len(f)} fields, expected 3")
                value = (_num(f[0]), _num(f[1]), _num(f[2]))
            else:
                if len(f) < 5:
                    raise Pd6Error(f"{len(f)} fields, expected 6")
                value = (_clock_ns(f[0]), _num(f[1]), _num(f[2]), _num(f[3]), _num(f[4]))
            if self._ping is not None and tag.decode() in self._ping:
                self._finish(out)  # a new ping's first line
            self._start(t_rx_ns)[tag.decode()] = value
            return
        if tag[1:] == b"D":
            if len(f) < 5:
                raise Pd6Error(f"{len(f)} fields, expected 5")
            value = _num(f[3])
        else:
            value = _velocity(f, tag.decode()[1])
        self._start(t_rx_ns)[tag.decode()] = value
        if tag == b"BD":
            self._finish(out)

    def _finish(self, out: list) -> None:
        p, self._ping = self._ping, None
        if p is None:
            return
        m = Dvl(frame_id=self.context.device, depth_m=math.nan)
        if self.time_mode == "rtc" and "TS" in p:
            m.time_ns = p["TS"][0] + self.rtc_offset_ns
        else:
            m.time_ns = p["t_rx"] - self.context.latency_ns
        if "SA" in p or "TS" in p:
            pitch, roll, heading = p.get("SA", (math.nan,) * 3)
            _, sal, temp, depth, sound = p.get("TS", (0, math.nan, math.nan, math.nan, math.nan))
            m.has_device_sensors = True
            m.heading_rad, m.pitch_rad, m.roll_rad = math.radians(heading), math.radians(pitch), math.radians(roll)
            m.temperature_c, m.salinity_ppt, m.transducer_depth_m, m.speed_of_sound_mps = temp, sal, depth, sound
        chosen = next((k for k in _PREFERENCE if "B" + k in p), "")
        for track, target, lock in (("B", m.bottom_velocity_d, "bottom_lock"), ("W", m.water_velocity_d, "water_lock")):
            for kind in chosen + _PREFERENCE:  # the water line in the bottom line's frame when both are sent
                got = p.get(track + kind)
                if got is None:
                    continue
                v, ok, err = got
                if track == "B":
                    m.velocity_frame = _FRAME_OF[kind]
                if ok:
                    target.x, target.y, target.z = v
                    setattr(m, lock, True)
                    if track == "B" and not math.isnan(err):
                        m.error_velocity_mps, m.has_error_velocity = err, True
                break
        rng = p.get("BD", math.nan)
        m.depth_m = rng if rng > 0 else math.nan
        out.append((self.topic, m))


# --------------------------------------------------------------------------- encoder


def _v(value_mps: float) -> str:
    if value_mps is None or not math.isfinite(value_mps):
        return f"{INVALID:+06d}"
    return f"{int(round(value_mps * 1000)):+06d}"


def encode_ping(t_ns: int, v_d=None, *, water_v_d=None, frame: str = "I", heading_deg: float = 0.0,
                pitch_deg: float = 0.0, roll_deg: float = 0.0, salinity_ppt: float = 35.0,
                temperature_c: float = 10.0, transducer_depth_m: float = 0.0, speed_of_sound_mps: float = 1500.0,
                range_m: float = 0.0, error_mps: float = 0.0) -> bytes:
    """One PD6 ping: SA, TS, the bottom (and water) velocity line of ``frame`` ("I", "S", "E"), BD.

    ``v_d``: the DVL's velocity in the message frame (x forward|north, y starboard|east, z down), m/s, or
    None (status V). Precision: 1 mm/s, angles 0.01 deg, time 0.01 s, range 0.01 m.
    """
    import datetime as _dt

    t_cs = (t_ns + 5_000_000) // 10_000_000
    d = _dt.datetime(1970, 1, 1) + _dt.timedelta(seconds=t_cs // 100)
    stamp = f"{d:%y%m%d%H%M%S}{t_cs % 100:02d}"
    lines = [f":SA,{pitch_deg:+06.2f},{roll_deg:+06.2f},{heading_deg % 360:06.2f}",
             f":TS,{stamp},{salinity_ppt:04.1f},{temperature_c:+05.1f},{transducer_depth_m:06.1f},"
             f"{speed_of_sound_mps:06.1f},000"]
    for track, vel in (("W", water_v_d), ("B", v_d)):
        if vel is None and track == "W":
            continue
        ok = vel is not None
        x, y, z = vel if ok else (math.nan,) * 3
        a, b, c = _v(y), _v(x), _v(-z if ok else math.nan)  # forward, starboard, down -> (X|T|E, Y|L|N, Z|N|U)
        status = "A" if ok else "V"
        if frame == "I":
            lines.append(f":{track}I,{a},{b},{c},{_v(error_mps)},{status}")
        else:
            lines.append(f":{track}{frame},{a},{b},{c},{status}")
    lines.append(f":BD,+00000000.00,+00000000.00,+00000000.00,{range_m:07.2f},000.00")
    return ("\r\n".join(lines) + "\r\n").encode("ascii")


register(Protocol("pd6", Pd6Decoder, "Teledyne RDI PD6 ASCII (SA, TS, BI/BS/BE, BD lines)", import_name="pd6"))

__all__ = ["Pd6Decoder", "Pd6Error", "encode_ping"]
