"""The live navigation solution out as NMEA 0183 (GGA, RMC, VTG, HDT), over UDP or a serial port.

Configured by the trial config's ``[output.nmea]`` table
(:class:`recorder.config.NmeaOutputConfig`); sentences are built by pynmea2
(checksums included). While GNSS is no longer used the position is a dead
reckoning, and the sentences say so: GGA fix quality 6 (estimated), RMC and
VTG mode indicator ``E`` (estimated / dead reckoning) with RMC status ``V``
(NMEA 0183 2.3 and later: the status is V for every mode but A and D). While
Method 2 still takes GNSS the mode is ``A`` and the GGA quality 1.

UDP goes to 127.0.0.1:10110 unless configured otherwise. A port that cannot
be opened, or a write that fails (the adapter unplugged), is said once
(``on_alert``) and the output retries every ``RETRY_S``; the recording is
never stopped by it.
"""

from __future__ import annotations

import datetime as _dt
import math
import socket

import pynmea2

KNOT_MPS = 1852.0 / 3600.0
RETRY_S = 5.0


def _lat(deg: float) -> tuple[str, str]:
    a = abs(deg)
    d = int(a)
    return f"{d:02d}{(a - d) * 60.0:07.4f}", "N" if deg >= 0 else "S"


def _lon(deg: float) -> tuple[str, str]:
    a = abs(deg)
    d = int(a)
    return f"{d:03d}{(a - d) * 60.0:07.4f}", "E" if deg >= 0 else "W"


def sentences(sol, which=("GGA", "RMC", "VTG", "HDT"), talker: str = "IN") -> list[str]:
    """NMEA sentences (with checksum, no line end) of one ``NavSolution``."""
    when = _dt.datetime.fromtimestamp(sol.time_ns // 1_000_000_000, _dt.UTC)
    hms = when.strftime("%H%M%S") + f".{(sol.time_ns % 1_000_000_000) // 10_000_000:02d}"
    lat, ns = _lat(sol.latitude_deg)
    lon, ew = _lon(sol.longitude_deg)
    dr = bool(sol.gnss_denied)
    mode = "E" if dr else "A"
    vn, ve = sol.v_n.x, sol.v_n.y
    sog = math.hypot(vn, ve)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    heading = math.degrees(sol.yaw_rad) % 360.0
    height = "" if not math.isfinite(sol.height_m) else f"{sol.height_m:.1f}"
    out = []
    for s in which:
        if s == "GGA":
            m = pynmea2.GGA(talker, "GGA", (hms, lat, ns, lon, ew, "6" if dr else "1", "", "", height,
                                            "M" if height else "", "", "", "", ""))
        elif s == "RMC":
            m = pynmea2.RMC(talker, "RMC", (hms, "V" if dr else "A", lat, ns, lon, ew, f"{sog / KNOT_MPS:.2f}",
                                            f"{cog:.1f}", when.strftime("%d%m%y"), "", "", mode))
        elif s == "VTG":
            m = pynmea2.VTG(talker, "VTG", (f"{cog:.1f}", "T", "", "M", f"{sog / KNOT_MPS:.2f}", "N",
                                            f"{sog * 3.6:.2f}", "K", mode))
        elif s == "HDT":
            if not math.isfinite(sol.yaw_rad):
                continue
            m = pynmea2.HDT(talker, "HDT", (f"{heading:.1f}", "T"))
        else:
            raise ValueError(f"NMEA sentence {s!r}: one of GGA, RMC, VTG, HDT")
        out.append(str(m))
    return out


class NmeaOutput:
    """Send the solutions of one method as NMEA, at most ``rate_hz`` (of data time).

    Parameters
    ----------
    config : recorder.config.NmeaOutputConfig
    config_path : the trial config (named in the alerts)
    on_alert : callable(text): one line for the person, once per change (cannot open, lost, back)
    monotonic : callable() -> ns, for the retries
    """

    def __init__(self, config, config_path: str | None, on_alert, monotonic):
        self.config = config
        self.where = f"{config_path or 'trial config'}: [output.nmea] {config.transport}"
        self.on_alert = on_alert
        self._mono = monotonic
        self.sock = None
        self.serial = None
        self.addr = None
        self.failed_at = None       # monotonic ns of the last failure; None: up
        self.said = False
        self.last_t_ns = None
        self.sent = 0
        self.errors = 0
        self._open()

    def _open(self) -> bool:
        t = self.config.transport
        try:
            if t.startswith("udp://"):
                host, _, port = t[len("udp://"):].rpartition(":")
                self.addr = (host.strip("[]"), int(port))
                family = socket.AF_INET6 if ":" in self.addr[0] else socket.AF_INET
                self.sock = socket.socket(family, socket.SOCK_DGRAM)
                self.sock.setblocking(False)
            else:
                import serial

                self.serial = serial.serial_for_url(t[len("serial://"):], baudrate=self.config.baudrate,
                                                    timeout=0, write_timeout=0)
        except (OSError, ValueError, ImportError) as exc:
            self._fail(f"cannot open ({exc})")
            return False
        if self.said:
            self.on_alert(f"{self.where}: open again, NMEA output resumed")
            self.said = False
        self.failed_at = None
        return True

    def _fail(self, why: str) -> None:
        self.errors += 1
        self.failed_at = self._mono()
        self.close()
        if not self.said:
            self.said = True
            self.on_alert(f"{self.where}: {why}; the recording goes on, retrying every {RETRY_S:g} s")

    def send(self, sol) -> None:
        """One solution of the configured method; sent when the rate allows."""
        step = int(1e9 / self.config.rate_hz)
        if self.last_t_ns is not None and sol.time_ns < self.last_t_ns + step:
            return
        if self.failed_at is not None:
            if self._mono() - self.failed_at < RETRY_S * 1e9 or not self._open():
                return
        self.last_t_ns = sol.time_ns
        data = "".join(s + "\r\n" for s in sentences(sol, self.config.sentences, self.config.talker)).encode("ascii")
        try:
            if self.sock is not None:
                self.sock.sendto(data, self.addr)
            elif self.serial is not None:
                self.serial.write(data)
            self.sent += 1
        except (OSError, ValueError) as exc:   # pyserial's SerialException is an OSError
            self._fail(f"write failed ({exc})")

    def close(self) -> None:
        for h in (self.sock, self.serial):
            if h is not None:
                try:
                    h.close()
                except OSError:
                    pass
        self.sock = self.serial = None


__all__ = ["NmeaOutput", "sentences"]
