"""Septentrio SBF: decoder and encoder, through pysbf2 (the maintained parser).

Registered as ``sbf`` (``seatrial import sbf``, a GNSS time source). Blocks are
cut by :mod:`recorder.protocols.framed` (sync ``$@``, CRC, ID, length: a
multiple of 4 with the header), parsed and CRC-checked by
``pysbf2.SBFReader.parse``; pysbf2 also builds them (``SBFMessage``), which
the simulator's encoder below uses.

| block | topic | message |
|---|---|---|
| PVTGeodetic | ``/gnss/fix`` + ``/gnss/velocity`` | GnssFix, GnssVelocity; a clock observation |
| AttEuler | ``/heading`` + ``/attitude/reference`` | Heading, Attitude (multi-antenna attitude) |

Times: GPS week ``WNc`` and ``TOW`` (ms) to UTC with the GPS-UTC leap
seconds of ``schemas.imu_frame`` (18 s; protocol option ``leap_s``).
PVTGeodetic: ``Type`` 0 or ``Error`` != 0 is no fix (quality NONE, ``invalid``);
1 stand-alone, 2 and 6 (SBAS) and 10 (PPP) differential, 4 and 7 RTK fixed,
5 and 8 RTK float. Latitude and longitude (rad), ellipsoidal ``Height``,
``Undulation`` as the geoid separation, ``NrSV``, ``MeanCorrAge``.
``HAccuracy`` is 2DRMS and ``VAccuracy`` 2 sigma: ``sd_north_m = sd_east_m =
HAccuracy / (2 sqrt 2)``, ``sd_down_m = VAccuracy / 2``. No HDOP in this block
(NaN). Velocity ``Vn, Ve, -Vu`` (NED), speed their horizontal norm, ``COG``.
SBF's do-not-use values (-2e10, 65535) become NaN. AttEuler: heading, pitch,
roll (deg) and heading rate; ``Error`` != 0 marks the heading invalid and
sends no attitude. Other blocks are counted ``unknown`` (kept raw).
"""

from __future__ import annotations

import math

from pysbf2 import SBFMessage, SBFReader
from pysbf2.exceptions import SBFMessageError, SBFParseError, SBFTypeError

from recorder.protocols import Context, Protocol, register
from recorder.protocols.framed import FramedDecoder, scaled
from schemas.imu_frame import GPS_UTC_LEAP_S, gps_to_utc_ns, utc_ns_to_gps
from schemas.messages import Attitude, GnssFix, GnssVelocity, Heading

SYNC = b"$@"
MAX_LENGTH = 8192
NAN = float("nan")
DNU_F = -2e10           # SBF do-not-use value of float fields
DNU_U2 = 65535
_QUALITY = {0: 0, 1: 1, 2: 2, 3: 1, 4: 4, 5: 5, 6: 2, 7: 4, 8: 5, 10: 2}


def _f(v) -> float:
    return NAN if v is None or v <= DNU_F / 2 else float(v)


def _acc(v, scale: float) -> float:
    """A U2 accuracy pysbf2 already scaled by 0.01; 65535 (do not use) is NaN."""
    return NAN if v is None or v >= DNU_U2 * 0.01 - 1e-9 else float(v) * scale


class SbfDecoder(FramedDecoder):
    """One Septentrio receiver's decoder (see :mod:`recorder.protocols`)."""

    SYNC = SYNC
    HEADER = 8

    def __init__(self, context: Context):
        super().__init__(context)
        p = context.topic_prefix
        self.topic_fix, self.topic_vel = p + "/gnss/fix", p + "/gnss/velocity"
        self.topic_heading, self.topic_attitude = p + "/heading", p + "/attitude/reference"
        self.leap_s = int(context.options.get("leap_s", GPS_UTC_LEAP_S))

    def frame_length(self, header: bytes) -> int:
        length = header[6] | (header[7] << 8)
        return length if 8 < length <= MAX_LENGTH and length % 4 == 0 else 0

    def frame(self, frame: bytes, mono_ns: int, t_rx_ns: int, out: list) -> bool:
        try:
            m = SBFReader.parse(frame)
        except SBFMessageError as exc:
            if "crc" in str(exc).lower():
                self.n["checksum_errors"] += 1
                return False
            self.n["parse_errors"] += 1
            return True
        except (SBFParseError, SBFTypeError, ValueError, TypeError, IndexError):
            self.n["parse_errors"] += 1
            return True
        try:
            if m.identity == "PVTGeodetic":
                self._pvt(m, mono_ns, out)
            elif m.identity == "AttEuler":
                self._att(m, out)
            else:
                self.n["unknown"] += 1
        except (ValueError, TypeError, AttributeError, OverflowError, ArithmeticError):
            self.n["parse_errors"] += 1
        return True

    def _time(self, m) -> int:
        if m.WNc == DNU_U2 or m.TOW >= 4294967295:
            raise ValueError("no GPS time in the block")
        return int(gps_to_utc_ns(m.WNc, int(m.TOW) * 1_000_000, self.leap_s))

    def _pvt(self, m, mono_ns: int, out: list) -> None:
        t = self._time(m)
        q = 0 if m.Error else _QUALITY.get(m.Type, 1)
        lat, lon = _f(m.Latitude), _f(m.Longitude)
        fix = GnssFix(time_ns=t, frame_id=self.device, latitude_deg=math.degrees(lat), longitude_deg=math.degrees(lon),
                      height_m=_f(m.Height), geoid_separation_m=_f(m.Undulation), quality=q, satellites=m.NrSV,
                      hdop=NAN, correction_age_s=_acc(m.MeanCorrAge, 1.0))
        h = _acc(m.HAccuracy, 1.0 / (2.0 * math.sqrt(2.0)))
        fix.sd_north_m = fix.sd_east_m = h
        fix.sd_down_m = _acc(m.VAccuracy, 0.5)
        fix.invalid = bool(q == 0 or math.isnan(lat) or math.isnan(lon) or math.isnan(fix.height_m))
        out.append((self.topic_fix, fix))
        vn, ve, vu = _f(m.Vn), _f(m.Ve), _f(m.Vu)
        if q and not math.isnan(vn):
            vel = GnssVelocity(time_ns=t, frame_id=self.device, speed_mps=math.hypot(vn, ve), speed_sd_mps=NAN)
            cog = _f(m.COG)
            vel.course_rad = math.radians(cog) % (2.0 * math.pi) if not math.isnan(cog) else NAN
            vel.v_n.x, vel.v_n.y, vel.v_n.z = vn, ve, -vu
            out.append((self.topic_vel, vel))
        if q and self.observe_time is not None:
            self.observe_time(mono_ns, t + self.latency_ns, "gnss-sbf")

    def _att(self, m, out: list) -> None:
        t = self._time(m)
        hdg, pitch, roll, rate = _f(m.Heading), _f(m.Pitch), _f(m.Roll), _f(m.HeadingDot)
        ok = not m.Error and not math.isnan(hdg)
        h = Heading(time_ns=t, frame_id=self.device, valid=ok,
                    heading_rad=math.radians(hdg) % (2.0 * math.pi) if not math.isnan(hdg) else NAN)
        if not math.isnan(rate):
            h.rate_of_turn_rad_s, h.has_rate_of_turn = math.radians(rate), True
        out.append((self.topic_heading, h))
        if not m.Error and not (math.isnan(pitch) or math.isnan(roll)):
            a = Attitude(time_ns=t, frame_id=self.device, roll_rad=math.radians(roll), pitch_rad=math.radians(pitch))
            if ok:
                a.yaw_rad, a.has_yaw = h.heading_rad, True
            out.append((self.topic_attitude, a))


# --------------------------------------------------------------------------- encoders (the simulator's)


def _week_tow(t_ns: int, leap_s: int) -> tuple[int, int]:
    week, tow_ns = utc_ns_to_gps(int(t_ns), leap_s)
    return int(week), int(round(int(tow_ns) / 1e6))


def pvt_geodetic(t_ns: int, lat_deg: float, lon_deg: float, height_m: float, geoid_separation_m: float, *,
                 quality: int = 1, satellites: int = 12, sd_h_m: float = 1.0, sd_v_m: float = 2.0,
                 vel_ned_mps=(0.0, 0.0, 0.0), course_deg: float = 0.0, correction_age_s: float = 1.0,
                 leap_s: int = GPS_UTC_LEAP_S) -> bytes:
    """A PVTGeodetic block (pysbf2). Time to 1 ms (TOW), position as float64, velocity float32;
    ``sd_h_m`` the root sum square of the n and e sd (sent as 2DRMS), ``sd_v_m`` (sent as 2 sigma)."""
    week, tow = _week_tow(t_ns, leap_s)
    mode = {0: 0, 1: 1, 2: 2, 4: 4, 5: 5, 6: 1}.get(int(quality), 1)
    return SBFMessage(
        "PVTGeodetic", TOW=tow, WNc=week, Type=mode, Error=0 if mode else 1, Latitude=math.radians(lat_deg),
        Longitude=math.radians(lon_deg), Height=height_m, Undulation=geoid_separation_m, Vn=vel_ned_mps[0],
        Ve=vel_ned_mps[1], Vu=-vel_ned_mps[2], COG=course_deg % 360.0, TimeSystem=0, Datum=0, NrSV=int(satellites),
        MeanCorrAge=scaled(correction_age_s, 0.01), HAccuracy=scaled(sd_h_m * 2.0, 0.01),
        VAccuracy=scaled(sd_v_m * 2.0, 0.01),
    ).serialize()


def att_euler(t_ns: int, heading_deg: float, pitch_deg: float, roll_deg: float, heading_rate_deg_s: float = 0.0,
              *, leap_s: int = GPS_UTC_LEAP_S) -> bytes:
    """An AttEuler block (pysbf2): heading, pitch, roll (deg, float32) and heading rate (deg/s)."""
    week, tow = _week_tow(t_ns, leap_s)
    return SBFMessage("AttEuler", TOW=tow, WNc=week, NrSV=10, Error=0, Mode=1, Heading=heading_deg % 360.0,
                      Pitch=pitch_deg, Roll=roll_deg, PitchDot=0.0, RollDot=0.0,
                      HeadingDot=heading_rate_deg_s).serialize()


register(Protocol("sbf", SbfDecoder, "Septentrio SBF (PVTGeodetic, AttEuler) through pysbf2",
                  import_name="sbf", time_source=True))

__all__ = ["SbfDecoder", "att_euler", "pvt_geodetic"]
