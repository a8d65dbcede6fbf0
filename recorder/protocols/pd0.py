"""Teledyne RDI PD0: binary ensembles of Workhorse, Pathfinder, Tasman and Navigator DVLs.

The layout is Teledyne's "Workhorse Commands and Output Data Format" (PD0):
an ensemble is a header (``7F 7F``, byte count, number of data types, their
offsets), data types found by their 16-bit ID at those offsets, and a
16-bit checksum (the sum of every byte before it). Decoded here:

=======  ===================================================================
0x0000   fixed leader: firmware, system configuration (beam angle,
         convex/concave, up/down), cells, coordinate transform (EX: beam,
         instrument, ship, earth; tilts used; 3-beam solutions)
0x0080   variable leader: ensemble number, RTC (the Y2K clock when sent),
         speed of sound, transducer depth, heading, pitch, roll, salinity,
         temperature
0x0600   bottom track: per beam range (with the range MSB byte), velocity,
         correlation, evaluation amplitude, percent good; the reference
         layer (water-mass) velocity
0x2000   VmDas navigation (ENX/ENS/ENR): UTC date and time of the last fix,
         its latitude and longitude; the average speed and true track since
         the previous ping (``/gnss/velocity``)
0x2022   WinRiver II NMEA block, GGA (spid 4/104): time, position, quality,
         satellites, HDOP, altitude, geoid separation, correction age
=======  ===================================================================

Velocity profile, correlation, echo intensity, percent good and status
profiles and WinRiver's other blocks (0x2101 ...) are recognised and not
decoded. A frame that is not an ensemble (``7F 79``, the Workhorse's waves
and other records) with a good checksum is counted as ``unknown``.

Velocities: PD0 sends the velocity of the bottom (and of the reference
layer's water) relative to the instrument (Teledyne's Pathfinder DVL Guide,
"Special Output Data Formats": PD0 "assumes that the instrument is
stationary and the bottom is moving": beam 3 going forward gives a negative
Y, beam 2 forward a negative X, the bottom coming toward a down-facing face
a positive Z; PD4/5/6/13 the opposite); the ``Dvl`` message carries the
DVL's velocity over ground (through the water), i.e. the negative, in the
frame :data:`DvlVelocityFrame` names. Instrument and ship coordinates (x
starboard, y forward, z up for a down-looking unit with beam 3 forward)
become d or SHIP as (y, x, -z); earth coordinates (east, north, up) become
NED; beam coordinates are solved into instrument coordinates first (the
four-beam solution; three beams when one is bad, as the device does). A
component sent as -32768 is invalid (no lock); a range of 0 is no
detection (NaN).

Time: ``options["time"]`` is ``"receive"`` (default: receive time minus the
device latency, as for NMEA) or ``"rtc"`` (the ensemble's own clock plus
``options["rtc_offset_s"]``, for files: the RTC is the instrument's clock,
often local time). A navigation fix is timed by its own UTC time (VmDas) or
its GGA time of day on the day nearest the ensemble's time (WinRiver).

Written from the format document rather than with a library: DOLfYN (the
reference in the tests) and adcpreader read whole files into arrays and
have no incremental decoder with checksum and resync, nor an encoder.
"""

from __future__ import annotations

import datetime as _dt
import math
import struct
from dataclasses import dataclass, field

from recorder.protocols import COUNT_KEYS, Context, Decoder, Protocol, register
from schemas.messages import Dvl, FixQuality, GnssFix, GnssVelocity
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_D, DVL_VELOCITY_FRAME_NED, DVL_VELOCITY_FRAME_SHIP

FIXED, VARIABLE, VELOCITY, CORRELATION, ECHO, PERCENT_GOOD, STATUS = 0x0000, 0x0080, 0x0100, 0x0200, 0x0300, 0x0400, 0x0500
BOTTOM, VMDAS, WINRIVER_NMEA = 0x0600, 0x2000, 0x2022
#: IDs recognised and skipped (profiles, second profile, WinRiver's older NMEA blocks, Ocean Surveyor leaders ...)
SKIPPED = {0x0001, 0x0081, 0x0101, 0x0201, 0x0301, 0x0401, 0x0501, 0x0010, 0x0110, 0x0210, 0x0310, 0x0410,
           0x0510, 0x2013, 0x2100, 0x2101, 0x2102, 0x2103, 0x2104, 0x3000, 0x3200, 0x4100, 0x5803, 0x5804,
           0x5901, 0x5902, 0x7001, 0x0701, 0x0702, 0x0703, 0x0A00, 0x0B00, 0x0C00, 0x0D00, 0x0F01}
INVALID = -32768
COORDINATES = ("beam", "instrument", "ship", "earth")
BAM32 = 180.0 / 2**31  # degrees per count of a 32-bit binary angle
BAM16 = 180.0 / 2**15
_EPOCH = _dt.datetime(1970, 1, 1)
_DAY_NS = 86_400 * 10**9
_MAX_DATA_TYPES = 64


class Pd0Error(ValueError):
    """An ensemble with a good checksum whose contents cannot be decoded."""


def checksum(data: bytes | bytearray | memoryview) -> int:
    """The PD0 checksum: the sum of the bytes, modulo 2**16."""
    return sum(data) & 0xFFFF


# --------------------------------------------------------------------------- decoded ensemble


@dataclass
class Fixed:
    """Fixed leader: what the decoder needs of the instrument's set-up."""

    firmware: float = 0.0
    beam_angle_deg: float = 20.0
    convex: bool = True
    down: bool = True
    beams: int = 4
    cells: int = 0
    coordinates: str = "earth"  # one of COORDINATES
    tilts: bool = False
    three_beam: bool = False


@dataclass
class Bottom:
    """Bottom track as sent: per beam (or x, y, z, error) velocity m/s, range m (NaN: none)."""

    velocity: tuple[float, float, float, float]
    range_m: tuple[float, float, float, float]
    correlation: tuple[int, int, int, int]
    amplitude: tuple[int, int, int, int]
    percent_good: tuple[int, int, int, int]
    reference_velocity: tuple[float, float, float, float]


@dataclass
class NavFix:
    """A GPS fix from the navigation block. time_ns None: time of day only (tod_ns)."""

    latitude_deg: float
    longitude_deg: float
    time_ns: int | None = None
    tod_ns: int | None = None
    quality: int = 1
    satellites: int = 0
    hdop: float = math.nan
    altitude_m: float = math.nan
    geoid_separation_m: float = math.nan
    correction_age_s: float = math.nan
    speed_mps: float = math.nan  # VmDas: average speed and true track since the previous ping
    course_deg: float = math.nan


@dataclass
class Ensemble:
    """One decoded ensemble (``parse_ensemble``)."""

    fixed: Fixed | None = None
    number: int = 0
    rtc_ns: int | None = None
    speed_of_sound_mps: float = math.nan
    transducer_depth_m: float = math.nan
    heading_deg: float = math.nan
    pitch_deg: float = math.nan
    roll_deg: float = math.nan
    salinity_ppt: float = math.nan
    temperature_c: float = math.nan
    bottom: Bottom | None = None
    nav: NavFix | None = None
    ids: list[int] = field(default_factory=list)


def _u16(b, o):
    return b[o] | (b[o + 1] << 8)


def _i16(b, o):
    v = b[o] | (b[o + 1] << 8)
    return v - 0x10000 if v & 0x8000 else v


def _clock_ns(year: int, month: int, day: int, hour: int, minute: int, second: int, hundredths: int) -> int:
    try:
        t = _dt.datetime(year, month, day, hour, minute, second)
    except ValueError as exc:
        raise Pd0Error(f"invalid RTC {year:04d}-{month:02d}-{day:02d} {hour:02d}:{minute:02d}:{second:02d}") from exc
    return (t - _EPOCH) // _dt.timedelta(seconds=1) * 10**9 + hundredths * 10**7


def _parse_fixed(b: memoryview, o: int, n: int) -> Fixed:
    if n < 26:
        raise Pd0Error(f"fixed leader of {n} bytes")
    cfg_lsb, cfg_msb = b[o + 4], b[o + 5]
    ex = b[o + 25]
    angle = (15.0, 20.0, 30.0, math.nan)[cfg_msb & 3]
    if n >= 59 and b[o + 2] >= 16:  # firmware 16.27+: the beam angle in whole degrees
        angle = float(b[o + 58]) or angle
    return Fixed(firmware=b[o + 2] + b[o + 3] / 100.0, beam_angle_deg=angle, convex=bool(cfg_lsb & 8),
                 down=not cfg_lsb & 128, beams=b[o + 8], cells=b[o + 9], coordinates=COORDINATES[(ex >> 3) & 3],
                 tilts=bool(ex & 4), three_beam=bool(ex & 2))


def _parse_variable(b: memoryview, o: int, n: int, ens: Ensemble) -> None:
    if n < 34:
        raise Pd0Error(f"variable leader of {n} bytes")
    ens.number = _u16(b, o + 2) + (b[o + 11] << 16)
    if n >= 65 and b[o + 57] in (19, 20, 21):  # the Y2K clock (Workhorse firmware 16.05+)
        ens.rtc_ns = _clock_ns(b[o + 57] * 100 + b[o + 58], *b[o + 59 : o + 65])
    else:
        year = b[o + 4]
        ens.rtc_ns = _clock_ns(year + (2000 if year < 100 else 0), *b[o + 5 : o + 11])
    ens.speed_of_sound_mps = float(_u16(b, o + 14))
    ens.transducer_depth_m = _u16(b, o + 16) * 0.1
    ens.heading_deg = _u16(b, o + 18) * 0.01
    ens.pitch_deg = _i16(b, o + 20) * 0.01
    ens.roll_deg = _i16(b, o + 22) * 0.01
    ens.salinity_ppt = float(_i16(b, o + 24))
    ens.temperature_c = _i16(b, o + 26) * 0.01


def _parse_bottom(b: memoryview, o: int, n: int) -> Bottom:
    if n < 70:
        raise Pd0Error(f"bottom track of {n} bytes")
    msb = tuple(b[o + 77 : o + 81]) if n >= 81 else (0, 0, 0, 0)
    ranges = tuple((_u16(b, o + 16 + 2 * i) + 65536 * msb[i]) * 0.01 or math.nan for i in range(4))
    vel = tuple(math.nan if (v := _i16(b, o + 24 + 2 * i)) == INVALID else v * 0.001 for i in range(4))
    ref = tuple(math.nan if (v := _i16(b, o + 50 + 2 * i)) == INVALID else v * 0.001 for i in range(4))
    return Bottom(vel, ranges, tuple(b[o + 32 : o + 36]), tuple(b[o + 36 : o + 40]), tuple(b[o + 40 : o + 44]), ref)


def _parse_vmdas(b: memoryview, o: int, n: int) -> NavFix | None:
    if n < 34:
        raise Pd0Error(f"VmDas navigation block of {n} bytes")
    day, month, year = b[o + 2], b[o + 3], _u16(b, o + 4)
    tod = struct.unpack_from("<I", b, o + 22)[0]  # 1e-4 s since midnight, of the last fix before the ping
    lat, lon = struct.unpack_from("<ii", b, o + 26)
    if year == 0 or (lat == 0 and lon == 0):
        return None
    date_ns = _clock_ns(year, month, day, 0, 0, 0, 0)
    fix = NavFix(lat * BAM32, lon * BAM32, time_ns=date_ns + tod * 100_000)
    if n >= 38:
        fix.speed_mps = _u16(b, o + 34) * 0.001
        fix.course_deg = _u16(b, o + 36) * BAM16
    return fix


def _parse_winriver(b: memoryview, o: int, n: int) -> NavFix | None:
    if n < 6:
        raise Pd0Error(f"WinRiver NMEA block of {n} bytes")
    spid, size = _u16(b, o + 2), _u16(b, o + 4)
    if spid not in (4, 104) or size <= 43:  # not GGA, or GGA without a sentence
        return None
    if n < 71:
        raise Pd0Error(f"WinRiver GGA block of {n} bytes")
    if bytes(b[o + 14 : o + 17]) != b"$GP" and bytes(b[o + 14 : o + 15]) != b"$":
        raise Pd0Error("WinRiver GGA block without its sentence name")
    text = bytes(b[o + 21 : o + 30]).split(b"\x00")[0].decode("ascii", "replace")
    try:
        hh, mm, ss = int(text[0:2]), int(text[2:4]), float(text[4:])
    except ValueError as exc:
        raise Pd0Error(f"WinRiver GGA time {text!r}") from exc
    lat, = struct.unpack_from("<d", b, o + 31)
    lon, = struct.unpack_from("<d", b, o + 40)
    if b[o + 39] == ord("S"):
        lat = -lat
    if b[o + 48] == ord("W"):
        lon = -lon
    hdop, alt = struct.unpack_from("<ff", b, o + 51)
    geoid, = struct.unpack_from("<f", b, o + 60)
    age, = struct.unpack_from("<f", b, o + 65)
    tod = (hh * 3600 + mm * 60) * 10**9 + int(round(ss * 1e9))
    return NavFix(lat, lon, tod_ns=tod, quality=b[o + 49], satellites=b[o + 50], hdop=hdop, altitude_m=alt,
                  geoid_separation_m=geoid, correction_age_s=age)


def parse_ensemble(frame: bytes | bytearray | memoryview, fixed: Fixed | None = None) -> Ensemble:
    """Decode one ensemble (checksum already verified). ``fixed``: the last fixed leader, for an ensemble without one.

    Raises :class:`Pd0Error` when a data type is cut short or its values are impossible.
    """
    b = memoryview(frame)
    nbytes, ndat = _u16(b, 2), b[5]
    offsets = list(struct.unpack_from(f"<{ndat}H", b, 6)) + [nbytes]
    ens = Ensemble(fixed=fixed)
    for i in range(ndat):
        o, n = offsets[i], offsets[i + 1] - offsets[i]
        if n < 2 or o + n > nbytes:
            raise Pd0Error(f"data type {i} at offset {o} runs past the ensemble")
        ident = _u16(b, o)
        ens.ids.append(ident)
        if ident == FIXED:
            ens.fixed = _parse_fixed(b, o, n)
        elif ident == VARIABLE:
            _parse_variable(b, o, n, ens)
        elif ident == BOTTOM:
            ens.bottom = _parse_bottom(b, o, n)
        elif ident == VMDAS:
            ens.nav = _parse_vmdas(b, o, n) or ens.nav
        elif ident == WINRIVER_NMEA:
            ens.nav = _parse_winriver(b, o, n) or ens.nav
    return ens


# --------------------------------------------------------------------------- frames and velocities


def beam_to_instrument(beam, beam_angle_deg: float, convex: bool = True) -> tuple[float, float, float, float]:
    """Beam velocities (4, m/s) to instrument x, y, z and error velocity (RDI's four-beam solution).

    One bad beam (NaN): the three-beam solution (the error velocity taken as
    zero, as the instrument does); two or more: all NaN.
    """
    b1, b2, b3, b4 = beam
    bad = [math.isnan(v) for v in beam]
    if sum(bad) > 1:
        return (math.nan,) * 4
    err_valid = not any(bad)
    if bad[0]:
        b1 = b3 + b4 - b2
    elif bad[1]:
        b2 = b3 + b4 - b1
    elif bad[2]:
        b3 = b1 + b2 - b4
    elif bad[3]:
        b4 = b1 + b2 - b3
    theta = math.radians(beam_angle_deg)
    a = 1.0 / (2.0 * math.sin(theta))
    c = 1.0 if convex else -1.0
    zf = 1.0 / (4.0 * math.cos(theta))
    d = a / math.sqrt(2.0)
    return (c * a * (b1 - b2), c * a * (b4 - b3), zf * (b1 + b2 + b3 + b4),
            d * (b1 + b2 - b3 - b4) if err_valid else math.nan)


#: the Dvl message frame of each PD0 coordinate setting (beam velocities are solved into instrument ones)
MESSAGE_FRAME = {"beam": DVL_VELOCITY_FRAME_D, "instrument": DVL_VELOCITY_FRAME_D, "ship": DVL_VELOCITY_FRAME_SHIP,
                 "earth": DVL_VELOCITY_FRAME_NED}


def to_message_frame(xyz) -> tuple[float, float, float]:
    """The DVL's velocity in the message frame from PD0's x, y, z of the bottom (negated).

    Instrument and ship (starboard, forward, up) -> forward, starboard, down;
    earth (east, north, up) -> north, east, down: (-y, -x, z) for all of them.
    """
    return (-xyz[1], -xyz[0], xyz[2])


def from_message_frame(v) -> tuple[float, float, float]:
    """Inverse of :func:`to_message_frame`: the DVL's velocity to PD0's x, y, z of the bottom."""
    return (-v[1], -v[0], v[2])


def _solve(vel, fixed: Fixed) -> tuple[float, float, float, float]:
    if fixed.coordinates == "beam":
        return beam_to_instrument(vel, fixed.beam_angle_deg, fixed.convex)
    return vel


# --------------------------------------------------------------------------- decoder


class Pd0Decoder(Decoder):
    """One PD0 device: bytes in, ``/dvl`` (and ``/gnss/fix`` from a navigation block) out."""

    #: a vendor's file has no receive time: ensembles are timed by their own clock
    import_options = {"time": "rtc"}

    def __init__(self, context: Context):
        self.context = context
        opts = context.options
        self.time_mode = str(opts.get("time", "receive"))
        if self.time_mode not in ("receive", "rtc"):
            raise ValueError(f"pd0: option time must be 'receive' or 'rtc', not {self.time_mode!r}")
        self.rtc_offset_ns = int(round(float(opts.get("rtc_offset_s", 0.0)) * 1e9))
        self.navigation = bool(opts.get("navigation", True))
        self.dvl_topic = context.topic_prefix + "/dvl"
        self.fix_topic = context.topic_prefix + "/gnss/fix"
        self.velocity_topic = context.topic_prefix + "/gnss/velocity"
        self._buf = bytearray()
        self._fixed: Fixed | None = None
        self._last_fix_ns: int | None = None
        self._fix_minus_t_ns: list[int] = []  # each fix's UTC minus its ensemble's time (the device clock's error)
        self._counts = dict.fromkeys(COUNT_KEYS, 0)
        self._counts.update(ensembles=0, fixes=0)
        self.last_error = ""

    # ---- interface

    def feed(self, data: bytes, mono_ns: int, t_rx_ns: int, source: str = "") -> list:
        buf = self._buf
        buf += data
        out: list = []
        counts = self._counts
        pos = 0
        n = len(buf)
        while True:
            i = buf.find(b"\x7f", pos)
            if i < 0:
                counts["garbage_bytes"] += n - pos
                pos = n
                break
            counts["garbage_bytes"] += i - pos
            pos = i
            if n - i < 6:
                break  # header not complete yet
            second = buf[i + 1]
            nbytes = buf[i + 2] | (buf[i + 3] << 8)
            ndat = buf[i + 5]
            if second not in (0x7F, 0x79) or not self._header_plausible(buf, i, nbytes, ndat, n):
                counts["garbage_bytes"] += 1
                pos = i + 1
                continue
            if n - i < nbytes + 2:
                break  # wait for the rest of the ensemble
            frame = bytes(buf[i : i + nbytes + 2])
            if checksum(frame[:nbytes]) != _u16(frame, nbytes):
                counts["checksum_errors"] += 1
                counts["garbage_bytes"] += 1
                pos = i + 1
                continue
            pos = i + nbytes + 2
            if second != 0x7F:
                counts["unknown"] += 1
                continue
            self._ensemble(frame, t_rx_ns, out)
        del buf[:pos]
        counts["messages"] += len(out)
        return out


    def import_notes(self) -> dict:
        """What an import should tell: how far the ensembles' times are from their GPS fixes' UTC (median, s).

        A navigation fix is the last one before the ping, so with ``time =
        "rtc"`` this is the instrument clock's offset to within the fix
        interval; ``rtc_offset_s`` set to it times the ensembles in UTC.
        """
        d = sorted(self._fix_minus_t_ns)
        if not d:
            return {}
        return {"gps_minus_ensemble_time_s": d[len(d) // 2] / 1e9, "fixes": len(d)}

    @property
    def pending_bytes(self) -> int:
        """Bytes held for an ensemble not complete yet (a file's cut-off tail at the end)."""
        return len(self._buf)

    # ---- internals

    @staticmethod
    def _header_plausible(buf, i: int, nbytes: int, ndat: int, n: int) -> bool:
        head = 6 + 2 * ndat
        if ndat < 1 or ndat > _MAX_DATA_TYPES or nbytes < head + 2:
            return False
        if n - i < head:
            return True  # offsets not here yet: decided when they are
        if (buf[i + 6] | (buf[i + 7] << 8)) != head:
            return False  # the first data type follows the offsets table
        prev = head - 1
        for k in range(ndat):
            off = buf[i + 6 + 2 * k] | (buf[i + 7 + 2 * k] << 8)
            if off <= prev or off + 2 > nbytes:
                return False
            prev = off
        return True

    def _ensemble(self, frame: bytes, t_rx_ns: int, out: list) -> None:
        counts = self._counts
        try:
            ens = parse_ensemble(frame, self._fixed)
            if ens.fixed is None:
                raise Pd0Error("ensemble without a fixed leader, and none seen before")
            if ens.rtc_ns is None:
                raise Pd0Error("ensemble without a variable leader")
        except Pd0Error as exc:
            counts["parse_errors"] += 1
            self.last_error = str(exc)
            return
        self._fixed = ens.fixed
        counts["ensembles"] += 1
        if self.time_mode == "rtc":
            t_ns = ens.rtc_ns + self.rtc_offset_ns
        else:
            t_ns = t_rx_ns - self.context.latency_ns
        out.append((self.dvl_topic, self.dvl_message(ens, t_ns)))
        if self.navigation and ens.nav is not None:
            fix = self.fix_message(ens.nav, t_ns)
            if fix is not None and fix.time_ns != self._last_fix_ns:
                self._last_fix_ns = fix.time_ns
                counts["fixes"] += 1
                if len(self._fix_minus_t_ns) < 100_000:
                    self._fix_minus_t_ns.append(fix.time_ns - t_ns)
                out.append((self.fix_topic, fix))
                if math.isfinite(ens.nav.speed_mps):
                    out.append((self.velocity_topic, self.velocity_message(ens.nav, fix.time_ns)))

    def dvl_message(self, ens: Ensemble, t_ns: int) -> Dvl:
        """The ``Dvl`` message of a decoded ensemble."""
        fixed = ens.fixed
        m = Dvl(time_ns=t_ns, frame_id=self.context.device, ensemble=ens.number & 0xFFFFFFFF,
                tilts_applied=fixed.tilts and fixed.coordinates in ("ship", "earth"), has_device_sensors=True,
                heading_rad=math.radians(ens.heading_deg), pitch_rad=math.radians(ens.pitch_deg),
                roll_rad=math.radians(ens.roll_deg), temperature_c=ens.temperature_c,
                speed_of_sound_mps=ens.speed_of_sound_mps, salinity_ppt=ens.salinity_ppt,
                transducer_depth_m=ens.transducer_depth_m, depth_m=math.nan)
        m.velocity_frame = MESSAGE_FRAME[fixed.coordinates]
        bt = ens.bottom
        if bt is None:
            return m
        m.beam_range_m.extend(bt.range_m)
        m.beam_correlation.extend(bt.correlation)
        m.beam_amplitude.extend(bt.amplitude)
        m.beam_percent_good.extend(bt.percent_good)
        valid = [r for r in bt.range_m if not math.isnan(r)]
        m.depth_m = sum(valid) / len(valid) if valid else math.nan
        vel = _solve(bt.velocity, fixed)
        if not any(math.isnan(v) for v in vel[:3]):
            m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z = to_message_frame(vel)
            m.bottom_lock = True
            if not math.isnan(vel[3]):
                m.error_velocity_mps = vel[3]
                m.has_error_velocity = True
        ref = _solve(bt.reference_velocity, fixed)
        if not any(math.isnan(v) for v in ref[:3]):
            m.water_velocity_d.x, m.water_velocity_d.y, m.water_velocity_d.z = to_message_frame(ref)
            m.water_lock = True
        return m

    def fix_message(self, nav: NavFix, t_ns: int) -> GnssFix | None:
        """The ``GnssFix`` of a navigation block (None when it holds no time)."""
        if nav.time_ns is not None:
            t = nav.time_ns
        elif nav.tod_ns is not None:
            t = _nearest_day(nav.tod_ns, t_ns)
        else:
            return None
        quality = nav.quality if 0 <= nav.quality <= 6 else 0
        return GnssFix(time_ns=t, frame_id=self.context.device, latitude_deg=nav.latitude_deg,
                       longitude_deg=nav.longitude_deg, height_m=nav.altitude_m + nav.geoid_separation_m,
                       quality=FixQuality.Value(FixQuality.Name(quality)), satellites=nav.satellites, hdop=nav.hdop,
                       sd_north_m=math.nan, sd_east_m=math.nan, sd_down_m=math.nan,
                       geoid_separation_m=nav.geoid_separation_m, correction_age_s=nav.correction_age_s)


    def velocity_message(self, nav: NavFix, t_ns: int) -> GnssVelocity:
        """The ``GnssVelocity`` of a VmDas block (its average speed and true track since the previous ping)."""
        course = math.radians(nav.course_deg) % (2 * math.pi)
        m = GnssVelocity(time_ns=t_ns, frame_id=self.context.device, speed_mps=nav.speed_mps, course_rad=course,
                         speed_sd_mps=math.nan)
        m.v_n.x, m.v_n.y, m.v_n.z = nav.speed_mps * math.cos(course), nav.speed_mps * math.sin(course), 0.0
        return m


def _nearest_day(tod_ns: int, around_ns: int) -> int:
    """The time with this time of day nearest to around_ns (a GGA's time on the right date)."""
    day0 = around_ns - around_ns % _DAY_NS
    t = day0 + tod_ns
    if t - around_ns > _DAY_NS // 2:
        t -= _DAY_NS
    elif around_ns - t > _DAY_NS // 2:
        t += _DAY_NS
    return t


# --------------------------------------------------------------------------- encoder


def _clock_fields(t_ns: int) -> tuple[int, int, int, int, int, int, int]:
    """(year, month, day, hour, minute, second, hundredths) of a time, rounded to 0.01 s."""
    t_cs = (t_ns + 5_000_000) // 10_000_000
    sec, cs = divmod(t_cs, 100)
    d = _EPOCH + _dt.timedelta(seconds=sec)
    return d.year, d.month, d.day, d.hour, d.minute, d.second, cs


def _i16v(value_mps: float) -> int:
    """m/s to mm/s as PD0 sends it; NaN (or out of range) is -32768."""
    if value_mps is None or not math.isfinite(value_mps):
        return INVALID
    v = int(round(value_mps * 1000.0))
    return v if -32767 <= v <= 32767 else INVALID


def encode_ensemble(number: int, t_ns: int, *, bottom_velocity=None, ranges_m=(math.nan,) * 4,
                    reference_velocity=None, coordinates: str = "instrument", tilts: bool = False,
                    heading_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0,
                    temperature_c: float = 10.0, salinity_ppt: float = 35.0, speed_of_sound_mps: float = 1500.0,
                    transducer_depth_m: float = 0.0, beam_angle_deg: int = 30, correlation=(0, 0, 0, 0),
                    amplitude=(0, 0, 0, 0), percent_good=(0, 0, 0, 0), vmdas_fix=None) -> bytes:
    """One PD0 ensemble: fixed and variable leader, bottom track, optionally a VmDas navigation block.

    Parameters
    ----------
    number : ensemble number (24 bits)
    t_ns : int, ns since the epoch, the RTC (Y2K clock, 0.01 s)
    bottom_velocity : 4 values as PD0 sends them (the bottom relative to the DVL, m/s, in ``coordinates``:
        x, y, z, error; or beams 1-4), NaN invalid; None: no bottom track block
    ranges_m : 4 vertical ranges, m (NaN: no detection)
    reference_velocity : 4 reference-layer (water) velocities as bottom_velocity, or None (invalid)
    coordinates : "beam", "instrument", "ship" or "earth" (the EX setting)
    vmdas_fix : (time_ns, latitude_deg, longitude_deg) of the last GPS fix, or None
    """
    fixed = bytearray(59)
    struct.pack_into("<HBB", fixed, 0, FIXED, 51, 41)  # Workhorse firmware 51.41
    angle_bits = {15: 0, 20: 1, 30: 2}.get(int(beam_angle_deg), 3)
    fixed[4] = 0b1000 | 2  # convex, 300 kHz, down-looking
    fixed[5] = 0x40 | angle_bits  # four-beam janus
    fixed[8], fixed[9] = 4, 1  # beams, cells
    struct.pack_into("<HHH", fixed, 10, 1, 100, 88)  # pings, cell 1 m, blank 0.88 m
    fixed[25] = (COORDINATES.index(coordinates) << 3) | (4 if tilts else 0) | 2
    fixed[58] = int(beam_angle_deg)
    var = bytearray(65)
    y, mo, d, h, mi, s, cs = _clock_fields(t_ns)
    struct.pack_into("<HHBBBBBBB", var, 0, VARIABLE, number & 0xFFFF, y % 100, mo, d, h, mi, s, cs)
    var[11] = (number >> 16) & 0xFF
    struct.pack_into("<HHHhhhh", var, 14, int(round(speed_of_sound_mps)), int(round(transducer_depth_m * 10)),
                     int(round((heading_deg % 360.0) * 100)) % 36000, int(round(pitch_deg * 100)),
                     int(round(roll_deg * 100)), int(round(salinity_ppt)), int(round(temperature_c * 100)))
    struct.pack_into("<BBBBBBBB", var, 57, y // 100, y % 100, mo, d, h, mi, s, cs)
    blocks = [bytes(fixed), bytes(var)]
    if bottom_velocity is not None:
        bt = bytearray(85)
        struct.pack_into("<HHHBBBBH", bt, 0, BOTTOM, 1, 0, 220, 30, 0, 5, 1000)
        cm = [0 if not math.isfinite(r) else int(round(r * 100)) for r in ranges_m]
        struct.pack_into("<4H", bt, 16, *(c & 0xFFFF for c in cm))
        struct.pack_into("<4h", bt, 24, *(_i16v(v) for v in bottom_velocity))
        bt[32:36], bt[36:40], bt[40:44] = bytes(correlation), bytes(amplitude), bytes(percent_good)
        struct.pack_into("<HHH", bt, 44, 20, 10, 50)  # reference layer min, near, far (dm)
        ref = reference_velocity if reference_velocity is not None else (math.nan,) * 4
        struct.pack_into("<4h", bt, 50, *(_i16v(v) for v in ref))
        struct.pack_into("<H", bt, 70, 2000)  # max tracking depth, dm
        bt[77:81] = bytes((c >> 16) & 0xFF for c in cm)
        blocks.append(bytes(bt))
    if vmdas_fix is not None:
        t_fix, lat, lon = vmdas_fix
        nav = bytearray(78)
        fy, fmo, fd, fh, fmi, fs, _ = _clock_fields(t_fix)
        tod = (t_fix % _DAY_NS + 50_000) // 100_000
        struct.pack_into("<HBBH", nav, 0, VMDAS, fd, fmo, fy)
        struct.pack_into("<I", nav, 6, tod)
        struct.pack_into("<ii", nav, 14, int(round(lat / BAM32)), int(round(lon / BAM32)))
        struct.pack_into("<I", nav, 22, tod)
        struct.pack_into("<ii", nav, 26, int(round(lat / BAM32)), int(round(lon / BAM32)))
        blocks.append(bytes(nav))
    head = 6 + 2 * len(blocks)
    offsets, o = [], head
    for blk in blocks:
        offsets.append(o)
        o += len(blk)
    nbytes = o
    frame = bytearray(struct.pack(f"<BBHBB{len(blocks)}H", 0x7F, 0x7F, nbytes, 0, len(blocks), *offsets))
    for blk in blocks:
        frame += blk
    frame += struct.pack("<H", checksum(frame))
    return bytes(frame)


register(Protocol("pd0", Pd0Decoder, "Teledyne RDI PD0 binary ensembles (Workhorse, Navigator; WinRiver, VmDas)",
                  import_name="pd0", time_source=False))

__all__ = ["MESSAGE_FRAME", "Ensemble", "Fixed", "Pd0Decoder", "Pd0Error", "beam_to_instrument", "checksum", "encode_ensemble",
           "from_message_frame", "parse_ensemble", "to_message_frame"]
