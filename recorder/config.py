"""The trial config: which devices to record, how they are reached and mounted.

A trial config is a TOML file (``docs/recorder.md`` explains every key and
``recorder/example_trial.toml`` is a complete example)::

    [trial]
    name = "tokyo-bay"
    vessel = "Shioji Maru"

    [output]
    fsync = true
    flush_interval_s = 0.5
    rotate_size_mb = 0          # 0: no rotation by size
    rotate_duration_s = 0       # 0: no rotation by time

    [clock]
    source = "gnss"             # device whose ZDA/RMC time disciplines the clock
    max_drift_ppm = 500

    [devices.gnss]
    transport = "serial"        # serial | udp | tcp | file
    port = "/dev/ttyUSB0"       # a path or a pyserial URL (socket://, rfc2217://, loop://)
    baudrate = 115200
    protocol = "nmea"           # a recorder.protocols name: nmea | imu-frame | ubx | sbf | raw ...
    latency_s = 0.05            # receive time minus time of validity, s
    [devices.gnss.mounting]
    lever_arm_m = [1.2, 0.0, -8.5]      # from the reference point (IMU), body FRD, m
    misalignment_deg = [0.0, 0.0, 0.0]  # roll, pitch, yaw of the sensor frame in b, deg

Values are checked here, once, so that a typo is one clear line before the
recording starts (:class:`recorder.errors.ConfigError`), never a failure at sea.
"""

from __future__ import annotations

import math
import pathlib
import tomllib
from dataclasses import dataclass, field
from typing import Any

from recorder import protocols
from recorder.errors import ConfigError

TRANSPORTS = ("serial", "udp", "tcp", "file")


def __getattr__(name: str):
    if name == "PROTOCOLS":  # the registry's names, looked up when asked (protocol modules load lazily)
        return tuple(protocols.names())
    raise AttributeError(name)


@dataclass(frozen=True)
class Mounting:
    """Where a sensor sits on the vessel.

    lever_arm_m : (3,) m, from the reference point (the IMU) to the sensor, in b (FRD)
    misalignment_rad : (3,) rad, roll, pitch, yaw of the sensor frame relative to b
    """

    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    misalignment_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "lever_arm_m": list(self.lever_arm_m),
            "misalignment_deg": [math.degrees(a) for a in self.misalignment_rad],
        }


@dataclass(frozen=True)
class DeviceConfig:
    """One device of the trial.

    Attributes
    ----------
    name : str, the device name; raw bytes go to ``/raw/<name>``
    transport : one of TRANSPORTS
    protocol : one of PROTOCOLS
    options : transport options (port, baudrate, host, group, path, ...)
    latency_s : float, s, receive time minus the time of validity of data
        that carries no time of its own (and of GNSS time for the clock fit)
    mounting : Mounting, or None when the config gives none (then the dataset gives none either)
    model : free text (the sensor's make and model), for the dataset metadata
    rate_hz : nominal output rate, Hz (IMU: for counter-based timing)
    topic_prefix : prepended to the standard topics ("" -> "/gnss/fix")
    pps : modem line carrying the GNSS PPS on a serial port ("dcd", "cts", "dsr", "ri") or ""
    max_line : longest NMEA sentence accepted, characters
    protocol_options : the ``[devices.<name>.protocol_options]`` table, handed to the decoder
        (``recorder.protocols.Context.options``)
    reconnect_min_s, reconnect_max_s : reconnect backoff bounds, s
    silence_s : no bytes for this long is recorded as a gap, s
    """

    name: str
    transport: str
    protocol: str
    options: dict[str, Any] = field(default_factory=dict)
    latency_s: float = 0.0
    mounting: Mounting | None = None
    model: str = ""
    rate_hz: float = 0.0
    topic_prefix: str = ""
    pps: str = ""
    max_line: int = 256
    protocol_options: dict[str, Any] = field(default_factory=dict)
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 2.0
    silence_s: float = 5.0

    @property
    def latency_ns(self) -> int:
        return int(round(self.latency_s * 1e9))

    def describe(self) -> str:
        """The transport address, for a person ("serial /dev/ttyUSB0", "udp :10110")."""
        o = self.options
        if self.transport == "serial":
            return f"serial {o.get('port')}"
        if self.transport == "udp":
            group = o.get("group")
            return f"udp {group + ' ' if group else ''}{o.get('bind', '')}:{o.get('port')}"
        if self.transport == "tcp":
            return f"tcp {o.get('host')}:{o.get('port')}"
        return f"file {o.get('path')}"


#: the NMEA sentences live navigation can give out
NMEA_SENTENCES = ("GGA", "RMC", "VTG", "HDT")


@dataclass(frozen=True)
class NmeaOutputConfig:
    """``[output.nmea]``: the live navigation solution out as NMEA 0183 (recorder/nmea_out.py)."""

    transport: str = "udp://127.0.0.1:10110"   # udp://HOST:PORT, or serial:// + a port (pyserial name or URL)
    baudrate: int = 4800
    sentences: tuple[str, ...] = NMEA_SENTENCES
    rate_hz: float = 1.0
    method: str = ""                           # "method1" | "method2"; "" = Method 2 when it runs, else Method 1
    talker: str = "IN"                         # integrated navigation


@dataclass(frozen=True)
class OutputConfig:
    fsync: bool = True
    flush_interval_s: float = 0.5
    rotate_size_bytes: int = 0
    rotate_duration_s: float = 0.0
    diagnostics_interval_s: float = 1.0
    nmea: NmeaOutputConfig | None = None


@dataclass(frozen=True)
class NavConfig:
    """``[nav]``: live navigation (``seatrial record --nav``, nav/live.py)."""

    gnss_until: str | float | None = None     # the live outage start: s from the first data, or a UTC time
    holdback_s: float = 0.2
    checkpoint_s: float = 10.0
    keep_s: float = 300.0
    integrity: bool = True                    # the GNSS integrity monitor (nav/integrity): an alarm cuts GNSS
    method1: dict = field(default_factory=dict)
    method2: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ClockConfig:
    """How receive times are mapped to UTC (see recorder.clock)."""

    source: str = ""            # device name giving ZDA/RMC time; "" = the first nmea device sending it
    window: int = 64            # observations in the fit
    max_drift_ppm: float = 500.0
    max_step_s: float = 1.0     # a GNSS time this far off the model is an outlier until confirmed


@dataclass(frozen=True)
class TrialConfig:
    name: str
    devices: tuple[DeviceConfig, ...]
    output: OutputConfig = OutputConfig()
    clock: ClockConfig = ClockConfig()
    nav: NavConfig = NavConfig()
    vessel: str = ""
    notes: str = ""
    source_text: str = ""       # the TOML text, attached to every output file
    path: str | None = None

    def device(self, name: str) -> DeviceConfig:
        for d in self.devices:
            if d.name == name:
                return d
        raise KeyError(name)

    def dataset_info(self) -> dict[str, Any]:
        """The ``seatrial.dataset`` metadata of the recording."""
        return {
            "trial": self.name,
            "vessel": self.vessel,
            "sensors": {d.name: {"model": d.model, "rate_hz": d.rate_hz, "protocol": d.protocol,
                                 "transport": d.describe(), "latency_s": d.latency_s} for d in self.devices},
            "mounting": {d.name: d.mounting.as_dict() for d in self.devices if d.mounting is not None},
            "source": "recorder",
        }


# --------------------------------------------------------------------------- parsing

#: most devices one recorder takes (one reader thread each)
MAX_DEVICES = 256
#: largest read a capture file is cut into (bytes)
MAX_CHUNK_BYTES = 16 * 2**20

_DEVICE_KEYS = {
    "transport", "protocol", "latency_s", "mounting", "model", "rate_hz", "topic_prefix", "pps",
    "max_line", "reconnect_min_s", "reconnect_max_s", "silence_s", "protocol_options",
}
_TRANSPORT_KEYS = {
    "serial": {"port", "baudrate", "bytesize", "parity", "stopbits", "rtscts", "xonxoff"},
    "udp": {"port", "bind", "group", "interface"},
    "tcp": {"host", "port", "connect_timeout_s"},
    "file": {"path", "bytes_per_s", "chunk_bytes", "topic", "speed", "loop"},
}


def _num(where: str, value: Any, *, lo: float | None = None, hi: float | None = None, path=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(path, f"{where}: expected a number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(path, f"{where}: {value!r} is out of range [{lo}, {hi}]")
    return float(value)


def _int(where: str, value: Any, *, lo: int, hi: int, path=None) -> int:
    """A whole number in [lo, hi] (TOML integers only: not a string, a bool or 1.5)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(path, f"{where}: expected a whole number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(path, f"{where}: {value!r} is out of range [{lo}, {hi}]")
    return value


def _bool(where: str, value: Any, path=None) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(path, f"{where}: expected true or false, got {value!r}")
    return value


def _str(where: str, value: Any, path=None) -> str:
    if not isinstance(value, str):
        raise ConfigError(path, f"{where}: expected a string, got {value!r}")
    return value


def _vec3(where: str, value: Any, path) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(path, f"{where}: expected a list of 3 numbers, got {value!r}")
    return tuple(_num(f"{where}[{i}]", v, path=path) for i, v in enumerate(value))  # type: ignore[return-value]


def _device(name: str, t: dict[str, Any], path) -> DeviceConfig:
    where = f"devices.{name}"
    if not isinstance(t, dict):
        raise ConfigError(path, f"{where}: expected a table")
    if not name.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(path, f"{where}: device names are letters, digits, '-' and '_'")
    transport = t.get("transport")
    if transport not in TRANSPORTS:
        raise ConfigError(path, f"{where}.transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
    protocol = t.get("protocol", "nmea")
    known = protocols.names()
    if protocol not in known:
        raise ConfigError(path, f"{where}.protocol: expected one of {', '.join(known)}, got {protocol!r}")
    protocol_options = t.get("protocol_options", {})
    if not isinstance(protocol_options, dict):
        raise ConfigError(path, f"{where}.protocol_options: expected a table")
    allowed = _DEVICE_KEYS | _TRANSPORT_KEYS[transport]
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ConfigError(path, f"{where}: unknown key {unknown[0]!r} for a {transport} device")
    options = {k: t[k] for k in _TRANSPORT_KEYS[transport] if k in t}
    if transport == "serial":
        if not isinstance(options.get("port"), str) or not options["port"]:
            raise ConfigError(path, f"{where}.port: a serial device needs a port path or URL")
        options.setdefault("baudrate", 115200)
        _num(f"{where}.baudrate", options["baudrate"], lo=50, path=path)
    elif transport in ("udp", "tcp"):
        port = options.get("port")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(path, f"{where}.port: expected a port number 0-65535, got {port!r}")
        if transport == "tcp" and not isinstance(options.get("host"), str):
            raise ConfigError(path, f"{where}.host: a tcp device needs a host")
        if transport == "udp":
            options.setdefault("bind", "0.0.0.0")
            group = options.get("group")
            if group is not None:
                import ipaddress

                try:
                    if not ipaddress.ip_address(group).is_multicast:
                        raise ValueError
                except ValueError:
                    raise ConfigError(path, f"{where}.group: {group!r} is not a multicast address") from None
    else:
        if not isinstance(options.get("path"), str):
            raise ConfigError(path, f"{where}.path: a file device needs the capture file's path")
        if path is not None:
            p = pathlib.Path(options["path"])
            if not p.is_absolute():
                options["path"] = str(pathlib.Path(path).parent / p)
        _num(f"{where}.bytes_per_s", options.get("bytes_per_s", 0), lo=0, path=path)
        _num(f"{where}.speed", options.get("speed", 1.0), lo=1e-3, path=path)
        _int(f"{where}.chunk_bytes", options.get("chunk_bytes", 256), lo=1, hi=MAX_CHUNK_BYTES, path=path)
        _bool(f"{where}.loop", options.get("loop", False), path=path)
    m = t.get("mounting")
    if m is not None and not isinstance(m, dict):
        raise ConfigError(path, f"{where}.mounting: expected a table")
    bad = sorted(set(m or {}) - {"lever_arm_m", "misalignment_deg"})
    if bad:
        raise ConfigError(path, f"{where}.mounting: unknown key {bad[0]!r}")
    mounting = None if m is None else Mounting(  # absent: the dataset says so, and nav assumes its one default
        lever_arm_m=_vec3(f"{where}.mounting.lever_arm_m", m.get("lever_arm_m", [0, 0, 0]), path),
        misalignment_rad=tuple(math.radians(a) for a in _vec3(f"{where}.mounting.misalignment_deg", m.get("misalignment_deg", [0, 0, 0]), path)),  # type: ignore[arg-type]
    )
    pps = t.get("pps", "")
    if pps not in ("", "dcd", "cts", "dsr", "ri"):
        raise ConfigError(path, f"{where}.pps: expected one of dcd, cts, dsr, ri, got {pps!r}")
    if pps and transport != "serial":
        raise ConfigError(path, f"{where}.pps: a PPS line needs a serial transport")
    rmin = _num(f"{where}.reconnect_min_s", t.get("reconnect_min_s", 0.1), lo=0.001, hi=60, path=path)
    rmax = _num(f"{where}.reconnect_max_s", t.get("reconnect_max_s", 2.0), lo=rmin, hi=600, path=path)
    return DeviceConfig(
        name=name, transport=transport, protocol=protocol, options=options,
        latency_s=_num(f"{where}.latency_s", t.get("latency_s", 0.0), lo=-10, hi=10, path=path),
        mounting=mounting, model=str(t.get("model", "")),
        rate_hz=_num(f"{where}.rate_hz", t.get("rate_hz", 0.0), lo=0, hi=1e6, path=path),
        topic_prefix=str(t.get("topic_prefix", "")).rstrip("/"), pps=pps,
        max_line=int(_num(f"{where}.max_line", t.get("max_line", 256), lo=16, hi=65536, path=path)),
        protocol_options=dict(protocol_options), reconnect_min_s=rmin, reconnect_max_s=rmax,
        silence_s=_num(f"{where}.silence_s", t.get("silence_s", 5.0), lo=0.01, path=path),
    )


def parse_config(text: str, path: str | None = None) -> TrialConfig:
    """A TrialConfig from TOML text; raises ConfigError with the offending key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, f"not valid TOML ({exc})") from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise ConfigError(path, "not a trial config: arrays or tables nest deeper than TOML readers can follow") from None
    unknown = sorted(set(data) - {"trial", "output", "clock", "devices", "nav"})
    if unknown:
        raise ConfigError(path, f"unknown table {unknown[0]!r}")
    trial = data.get("trial", {})
    if not isinstance(trial, dict):
        raise ConfigError(path, "trial: expected a table")
    bad = sorted(set(trial) - {"name", "vessel", "notes"})
    if bad:
        raise ConfigError(path, f"trial: unknown key {bad[0]!r}")
    for key in ("name", "vessel", "notes"):
        _str(f"trial.{key}", trial.get(key, ""), path)
    devices_t = data.get("devices")
    if not isinstance(devices_t, dict) or not devices_t:
        raise ConfigError(path, "no [devices.<name>] tables: nothing to record")
    if len(devices_t) > MAX_DEVICES:
        raise ConfigError(path, f"devices: {len(devices_t)} devices, more than the {MAX_DEVICES} one recorder takes")
    devices = tuple(_device(name, t, path) for name, t in devices_t.items())
    o = data.get("output", {})
    if not isinstance(o, dict):
        raise ConfigError(path, "output: expected a table")
    bad = sorted(set(o) - {"fsync", "flush_interval_s", "rotate_size_mb", "rotate_duration_s", "diagnostics_interval_s",
                           "nmea"})
    if bad:
        raise ConfigError(path, f"output: unknown key {bad[0]!r}")
    output = OutputConfig(
        fsync=_bool("output.fsync", o.get("fsync", True), path),
        flush_interval_s=_num("output.flush_interval_s", o.get("flush_interval_s", 0.5), lo=0.01, hi=1.0, path=path),
        rotate_size_bytes=int(_num("output.rotate_size_mb", o.get("rotate_size_mb", 0), lo=0, path=path) * 1e6),
        rotate_duration_s=_num("output.rotate_duration_s", o.get("rotate_duration_s", 0), lo=0, path=path),
        diagnostics_interval_s=_num("output.diagnostics_interval_s", o.get("diagnostics_interval_s", 1.0), lo=0.05, hi=60, path=path),
        nmea=_nmea(o["nmea"], path) if "nmea" in o else None,
    )
    nav = _nav(data.get("nav", {}), path)
    c = data.get("clock", {})
    if not isinstance(c, dict):
        raise ConfigError(path, "clock: expected a table")
    bad = sorted(set(c) - {"source", "window", "max_drift_ppm", "max_step_s"})
    if bad:
        raise ConfigError(path, f"clock: unknown key {bad[0]!r}")
    clock = ClockConfig(
        source=str(c.get("source", "")),
        window=int(_num("clock.window", c.get("window", 64), lo=2, hi=100000, path=path)),
        max_drift_ppm=_num("clock.max_drift_ppm", c.get("max_drift_ppm", 500.0), lo=0, path=path),
        max_step_s=_num("clock.max_step_s", c.get("max_step_s", 1.0), lo=1e-3, path=path),
    )
    if clock.source and clock.source not in devices_t:
        raise ConfigError(path, f"clock.source: no device named {clock.source!r}")
    if clock.source and not protocols.get(next(d for d in devices if d.name == clock.source).protocol).time_source:
        sources = ", ".join(n for n in protocols.names() if protocols.get(n).time_source)
        raise ConfigError(path, f"clock.source: {clock.source!r} is not an nmea device or another GNSS time "
                                f"source ({sources}): the clock needs GNSS time")
    return TrialConfig(
        name=str(trial.get("name", "")), vessel=str(trial.get("vessel", "")), notes=str(trial.get("notes", "")),
        devices=devices, output=output, clock=clock, nav=nav, source_text=text, path=path,
    )


def _nmea(t: Any, path) -> NmeaOutputConfig:
    if not isinstance(t, dict):
        raise ConfigError(path, "output.nmea: expected a table")
    bad = sorted(set(t) - {"transport", "baudrate", "sentences", "rate_hz", "method", "talker"})
    if bad:
        raise ConfigError(path, f"output.nmea: unknown key {bad[0]!r}")
    d = NmeaOutputConfig()
    transport = _str("output.nmea.transport", t.get("transport", d.transport), path)
    if transport.startswith("udp://"):
        host, _, port = transport[len("udp://"):].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(path, f"output.nmea.transport: {transport!r}: give udp://HOST:PORT (udp://127.0.0.1:10110)")
    elif not transport.startswith("serial://") or len(transport) == len("serial://"):
        raise ConfigError(path, f"output.nmea.transport: {transport!r}: give udp://HOST:PORT or serial://PORT "
                                "(serial:///dev/ttyUSB0)")
    sentences = t.get("sentences", list(d.sentences))
    if (not isinstance(sentences, list) or not sentences
            or any(not isinstance(x, str) or x.upper() not in NMEA_SENTENCES for x in sentences)):
        raise ConfigError(path, f"output.nmea.sentences: {sentences!r}: a list of {', '.join(NMEA_SENTENCES)}")
    method = _str("output.nmea.method", t.get("method", ""), path)
    if method not in ("", "method1", "method2", "1", "2"):
        raise ConfigError(path, f"output.nmea.method: {method!r}: method1 or method2")
    talker = _str("output.nmea.talker", t.get("talker", d.talker), path)
    if len(talker) != 2 or not talker.isalpha() or not talker.isupper():
        raise ConfigError(path, f"output.nmea.talker: {talker!r}: two capital letters (IN, GP, II)")
    return NmeaOutputConfig(
        transport=transport,
        baudrate=int(_num("output.nmea.baudrate", t.get("baudrate", d.baudrate), lo=50, hi=4e6, path=path)),
        sentences=tuple(x.upper() for x in sentences),
        rate_hz=_num("output.nmea.rate_hz", t.get("rate_hz", d.rate_hz), lo=0.01, hi=50, path=path),
        method={"1": "method1", "2": "method2"}.get(method, method), talker=talker)


def _nav(t: Any, path) -> NavConfig:
    if not isinstance(t, dict):
        raise ConfigError(path, "nav: expected a table")
    bad = sorted(set(t) - {"gnss_until", "holdback_s", "checkpoint_s", "keep_s", "integrity", "method1", "method2"})
    if bad:
        raise ConfigError(path, f"nav: unknown key {bad[0]!r}")
    until = t.get("gnss_until")
    if until is not None and (isinstance(until, bool) or not isinstance(until, (str, int, float))):
        raise ConfigError(path, f"nav.gnss_until: {until!r}: seconds from the first data (900, \"15min\") or a UTC time")
    for m in ("method1", "method2"):
        if not isinstance(t.get(m, {}), dict):
            raise ConfigError(path, f"nav.{m}: expected a table of that method's settings")
    integrity = t.get("integrity", True)
    if not isinstance(integrity, bool):
        raise ConfigError(path, f"nav.integrity: {integrity!r}: true (the GNSS integrity monitor cuts GNSS on an alarm) or false")
    d = NavConfig()
    return NavConfig(
        gnss_until=until, integrity=integrity,
        holdback_s=_num("nav.holdback_s", t.get("holdback_s", d.holdback_s), lo=0, hi=60, path=path),
        checkpoint_s=_num("nav.checkpoint_s", t.get("checkpoint_s", d.checkpoint_s), lo=0.1, hi=3600, path=path),
        keep_s=_num("nav.keep_s", t.get("keep_s", d.keep_s), lo=0, hi=86400, path=path),
        method1=dict(t.get("method1", {})), method2=dict(t.get("method2", {})))


def load_config(path: str | pathlib.Path) -> TrialConfig:
    """Read and check a trial config file."""
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), f"cannot read ({exc})") from None
    return parse_config(text, str(p))


__all__ = ["ClockConfig", "DeviceConfig", "Mounting", "NavConfig", "NmeaOutputConfig", "OutputConfig", "TrialConfig",
           "load_config", "parse_config"]
