"""u-blox UBX: decoder and encoder, through pyubx2 (the maintained parser).

Registered as ``ubx`` (``seatrial import ubx``, a GNSS time source). Frames
are cut by :mod:`recorder.protocols.framed` (sync ``B5 62``, class, id, length, payload,
Fletcher checksum; a frame that fails is resynchronized on the next sync
word), parsed and checksum-checked by ``pyubx2.UBXReader.parse``:

| message | topic | message |
|---|---|---|
| NAV-PVT | ``/gnss/fix`` + ``/gnss/velocity`` | GnssFix, GnssVelocity; a clock observation |
| ESF-RAW | ``/imu`` | Imu (one per sensor time tag with all six axes) |
| ESF-MEAS | ``/imu`` | Imu, from its IMU data types, when ``esf_meas = true`` |

NAV-PVT: the time of validity is its UTC date and time plus ``nano``
(``validDate`` and ``validTime``; ``fullyResolved`` too for the clock model),
else the receive time minus the latency, and the fix is marked ``invalid``.
Position: ``lat``, ``lon``, ``height`` (ellipsoid), geoid separation ``height
- hMSL``. Quality: no fix (``fixType`` 0 or 5, not ``gnssFixOk``, or
``invalidLlh``) -> NONE and ``invalid``; dead reckoning only (1) -> DEAD_RECKONING;
``carrSoln`` fixed/float -> RTK_FIXED/RTK_FLOAT; ``diffSoln`` -> DGPS; else
SPS. ``hAcc`` is shared evenly between north and east (``sd_north_m = sd_east_m
= hAcc / sqrt 2``, so that their root sum square is ``hAcc``), ``sd_down_m =
vAcc``. NAV-PVT carries no HDOP (NaN; pDOP is not HDOP). Velocity: ``velN,
velE, velD``, ``gSpeed``, ``headMot``, ``sAcc``.

ESF-RAW (pyubx2 leaves its 32-bit data words as bytes: bits 0-23 the signed
field, 24-29 the data type, decoded here): gyro x/y/z (types 14, 13, 5, deg/s
* 2^-12), accelerometer x/y/z (16, 17, 18, m/s^2 * 2^-10), gyro temperature
(12, 0.01 degC), in the receiver's IMU frame. ``sTtag`` is the receiver's
sensor time tag, ``esf_ttag_s`` seconds a tick (protocol option, default
0.001, u-blox's default CFG-SFCORE-SEN_TTAG_FACT); it becomes ``sequence``
and times the samples: the first sample of a run is placed at its receive time
minus the latency, the next ones by their tag, and the run starts again when
that prediction is more than ``esf_resync_s`` (0.5 s) from the receive time.

Other UBX messages are counted ``unknown`` (kept raw). Bytes between frames
(a u-blox port also sends NMEA) are counted as ``garbage_bytes``, or with
``nmea = true`` decoded as NMEA (``recorder.protocols.nmea``).
"""

from __future__ import annotations

import datetime as _dt
import math
import struct

from pyubx2 import GET, UBXMessage, UBXReader
from pyubx2.exceptions import UBXMessageError, UBXParseError, UBXTypeError

from recorder.protocols import Context, Protocol, register
from recorder.protocols.framed import FramedDecoder, scaled as _scaled
from schemas.messages import GnssFix, GnssVelocity, Imu

SYNC = b"\xb5\x62"
MAX_PAYLOAD = 8192
NAN = float("nan")
SQRT2 = math.sqrt(2.0)
_EPOCH = _dt.datetime(1970, 1, 1)

# ESF data types (u-blox interface description, "ESF measurement data")
GYRO_Z, GYRO_TEMP, GYRO_Y, GYRO_X = 5, 12, 13, 14
ACC_X, ACC_Y, ACC_Z = 16, 17, 18
GYRO_SCALE = math.radians(2.0 ** -12)   # rad/s per LSB
ACC_SCALE = 2.0 ** -10                  # m/s^2 per LSB
TEMP_SCALE = 0.01                       # degC per LSB
_IMU_TYPES = (GYRO_X, GYRO_Y, GYRO_Z, ACC_X, ACC_Y, ACC_Z)
_U32 = 1 << 32


def _signed24(v: int) -> int:
    v &= 0xFFFFFF
    return v - (1 << 24) if v & 0x800000 else v


def _utc_ns(m) -> int:
    """NAV-PVT's UTC date and time plus ``nano`` (which may be negative), ns since the epoch."""
    d = _dt.datetime(m.year, m.month, m.day, m.hour, m.min, min(m.second, 59))
    whole = (d - _EPOCH) // _dt.timedelta(seconds=1) + (1 if m.second == 60 else 0)
    return whole * 10**9 + int(m.nano)


def fix_quality(m) -> int:
    """GGA-style quality of a NAV-PVT (0 no fix .. 6 dead reckoning)."""
    if m.fixType in (0, 5) or not m.gnssFixOk or getattr(m, "invalidLlh", 0):
        return 0
    if m.fixType == 1:
        return 6
    if m.carrSoln == 2:
        return 4
    if m.carrSoln == 1:
        return 5
    return 2 if m.diffSoln else 1


class UbxDecoder(FramedDecoder):
    """One u-blox receiver's decoder (see :mod:`recorder.protocols`)."""

    SYNC = SYNC
    HEADER = 6

    def __init__(self, context: Context):
        super().__init__(context)
        o = context.options
        p = context.topic_prefix
        self.topic_fix, self.topic_vel, self.topic_imu = p + "/gnss/fix", p + "/gnss/velocity", p + "/imu"
        self.ttag_ns = float(o.get("esf_ttag_s", 0.001)) * 1e9
        self.resync_ns = int(float(o.get("esf_resync_s", 0.5)) * 1e9)
        self.esf_meas = bool(o.get("esf_meas", False))
        self._anchor: tuple[int, int] | None = None  # (sTtag, time_ns) of the run's first sample

    def frame_length(self, header: bytes) -> int:
        length = header[4] | (header[5] << 8)
        return 8 + length if length <= MAX_PAYLOAD else 0

    def frame(self, frame: bytes, mono_ns: int, t_rx_ns: int, out: list) -> bool:
        try:
            m = UBXReader.parse(frame, msgmode=GET)
        except UBXParseError as exc:
            if "checksum" in str(exc).lower():
                self.n["checksum_errors"] += 1
                return False
            self.n["parse_errors"] += 1
            return True
        except (UBXMessageError, UBXTypeError, ValueError, TypeError, IndexError, struct.error):
            self.n["parse_errors"] += 1
            return True
        kind = m.identity
        try:
            if kind == "NAV-PVT":
                self._nav_pvt(m, mono_ns, t_rx_ns, out)
            elif kind == "ESF-RAW":
                self._esf_raw(m, t_rx_ns, out)
            elif kind == "ESF-MEAS" and self.esf_meas:
                self._esf_meas(m, t_rx_ns, out)
            else:
                self.n["unknown"] += 1
        except (ValueError, TypeError, AttributeError, OverflowError, ArithmeticError):
            self.n["parse_errors"] += 1
        return True

    def _nav_pvt(self, m, mono_ns: int, t_rx_ns: int, out: list) -> None:
        timed = bool(m.validDate and m.validTime)
        t = _utc_ns(m) if timed else t_rx_ns - self.latency_ns
        q = fix_quality(m)
        fix = GnssFix(time_ns=t, frame_id=self.device, latitude_deg=m.lat, longitude_deg=m.lon,
                      height_m=m.height / 1000.0, geoid_separation_m=(m.height - m.hMSL) / 1000.0, quality=q,
                      satellites=m.numSV, hdop=NAN, sd_north_m=m.hAcc / 1000.0 / SQRT2,
                      sd_east_m=m.hAcc / 1000.0 / SQRT2, sd_down_m=m.vAcc / 1000.0, correction_age_s=NAN)
        bad = not (abs(m.lat) <= 90.0 and abs(m.lon) <= 180.0)
        if bad:
            self.n["parse_errors"] += 1
            fix.latitude_deg = fix.longitude_deg = NAN
        fix.invalid = bool(q == 0 or not timed or bad)
        vel = GnssVelocity(time_ns=t, frame_id=self.device, speed_mps=m.gSpeed / 1000.0,
                           course_rad=math.radians(m.headMot) % (2.0 * math.pi), speed_sd_mps=m.sAcc / 1000.0)
        vel.v_n.x, vel.v_n.y, vel.v_n.z = m.velN / 1000.0, m.velE / 1000.0, m.velD / 1000.0
        out.append((self.topic_fix, fix))
        if q:
            out.append((self.topic_vel, vel))
        if timed and m.fullyResolved and self.observe_time is not None:
            self.observe_time(mono_ns, t + self.latency_ns, "gnss-ubx")

    def _imu(self, ttag: int, values: dict[int, int], t_rx_ns: int) -> Imu | None:
        if any(k not in values for k in _IMU_TYPES):
            self.n["parse_errors"] += 1  # a sample without all six axes
            return None
        t_rx = t_rx_ns - self.latency_ns
        a = self._anchor
        if a is not None:
            dt = (ttag - a[0]) % _U32
            t = a[1] + int(round(dt * self.ttag_ns))
            if abs(t - t_rx) > self.resync_ns:
                a = None
        if a is None:
            self._anchor = a = (ttag, t_rx)
            t = t_rx
        m = Imu(time_ns=t, frame_id=self.device, sequence=ttag & 0xFFFFFFFF)
        m.angular_velocity_b.x = values[GYRO_X] * GYRO_SCALE
        m.angular_velocity_b.y = values[GYRO_Y] * GYRO_SCALE
        m.angular_velocity_b.z = values[GYRO_Z] * GYRO_SCALE
        m.specific_force_b.x = values[ACC_X] * ACC_SCALE
        m.specific_force_b.y = values[ACC_Y] * ACC_SCALE
        m.specific_force_b.z = values[ACC_Z] * ACC_SCALE
        m.temperature_c = values[GYRO_TEMP] * TEMP_SCALE if GYRO_TEMP in values else NAN
        return m

    def _esf_raw(self, m, t_rx_ns: int, out: list) -> None:
        samples: dict[int, dict[int, int]] = {}
        i = 1
        while True:
            word = getattr(m, f"data_{i:02d}", None)
            if word is None:
                break
            v = int.from_bytes(word, "little")
            ttag = int.from_bytes(getattr(m, f"sTag_{i:02d}"), "little")
            samples.setdefault(ttag, {})[(v >> 24) & 0x3F] = _signed24(v)
            i += 1
        for ttag, values in samples.items():
            imu = self._imu(ttag, values, t_rx_ns)
            if imu is not None:
                out.append((self.topic_imu, imu))

    def _esf_meas(self, m, t_rx_ns: int, out: list) -> None:
        values: dict[int, int] = {}
        i = 1
        while (kind := getattr(m, f"dataType_{i:02d}", None)) is not None:
            values[kind] = _signed24(getattr(m, f"dataField_{i:02d}"))
            i += 1
        if any(k in values for k in _IMU_TYPES):
            imu = self._imu(m.timeTag, values, t_rx_ns)
            if imu is not None:
                out.append((self.topic_imu, imu))
        else:
            self.n["unknown"] += 1  # odometer, speed ticks: not decoded


# --------------------------------------------------------------------------- encoders (the simulator's)


def nav_pvt(t_ns: int, lat_deg: float, lon_deg: float, height_m: float, geoid_separation_m: float, *,
            quality: int = 1, satellites: int = 12, sd_h_m: float = 1.0, sd_v_m: float = 2.0,
            vel_ned_mps=(0.0, 0.0, 0.0), speed_mps: float | None = None, course_deg: float = 0.0,
            speed_sd_mps: float = 0.1, fully_resolved: bool = True) -> bytes:
    """A NAV-PVT frame (pyubx2). ``quality`` 0 sends fixType 0; 6 dead reckoning; 4/5 RTK; 2 DGPS.

    Precision on the wire: lat/lon 1e-7 deg, heights, accuracies and velocities 1 mm(/s),
    course 1e-5 deg, time 1 ns.
    """
    sec, nano = divmod(int(t_ns), 10**9)
    if nano > 500_000_000:  # u-blox sends the nearest second and a signed nano
        sec, nano = sec + 1, nano - 10**9
    d = _EPOCH + _dt.timedelta(seconds=sec)
    fix_type = 0 if quality == 0 else 1 if quality == 6 else 3
    speed = math.hypot(vel_ned_mps[0], vel_ned_mps[1]) if speed_mps is None else speed_mps
    msg = UBXMessage(
        "NAV", "NAV-PVT", GET, iTOW=0, year=d.year, month=d.month, day=d.day, hour=d.hour, min=d.minute,
        second=d.second, validDate=1, validTime=1, fullyResolved=int(fully_resolved), tAcc=20, nano=nano,
        fixType=fix_type, gnssFixOk=int(quality != 0), diffSoln=int(quality in (2, 4, 5)),
        carrSoln=2 if quality == 4 else 1 if quality == 5 else 0, numSV=int(satellites),
        lon=_scaled(lon_deg, 1e-7), lat=_scaled(lat_deg, 1e-7), height=round(height_m * 1000.0),
        hMSL=round((height_m - geoid_separation_m) * 1000.0), hAcc=round(sd_h_m * 1000.0),
        vAcc=round(sd_v_m * 1000.0), velN=round(vel_ned_mps[0] * 1000.0), velE=round(vel_ned_mps[1] * 1000.0),
        velD=round(vel_ned_mps[2] * 1000.0), gSpeed=round(speed * 1000.0), headMot=_scaled(course_deg % 360.0, 1e-5),
        sAcc=round(speed_sd_mps * 1000.0), headAcc=_scaled(1.0, 1e-5), pDOP=_scaled(1.5, 0.01))
    return msg.serialize()


def esf_raw(samples) -> bytes:
    """An ESF-RAW frame of ``samples``: iterable of (sTtag, gyro_rad_s[3], accel_mps2[3], temperature_c)."""
    words = []
    for ttag, gyro, acc, temp in samples:
        fields = ((GYRO_X, gyro[0] / GYRO_SCALE), (GYRO_Y, gyro[1] / GYRO_SCALE), (GYRO_Z, gyro[2] / GYRO_SCALE),
                  (ACC_X, acc[0] / ACC_SCALE), (ACC_Y, acc[1] / ACC_SCALE), (ACC_Z, acc[2] / ACC_SCALE),
                  (GYRO_TEMP, temp / TEMP_SCALE))
        for kind, value in fields:
            v = max(-(1 << 23), min((1 << 23) - 1, round(value)))
            words.append(struct.pack("<II", (kind << 24) | (v & 0xFFFFFF), int(ttag) % _U32))
    return UBXMessage("ESF", "ESF-RAW", GET, payload=b"\x00" * 4 + b"".join(words)).serialize()


register(Protocol("ubx", UbxDecoder, "u-blox UBX (NAV-PVT, ESF-RAW, ESF-MEAS) through pyubx2",
                  import_name="ubx", time_source=True))

__all__ = ["UbxDecoder", "esf_raw", "fix_quality", "nav_pvt"]
