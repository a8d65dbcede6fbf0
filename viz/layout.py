"""The entity layout every seatrial recording shares (replay and live), and the
small conversions at Rerun's boundary.

Entity paths (all under the one timeline :data:`TIMELINE`, sensor time UTC)::

    /map/reference/track          GeoLineStrings, static   reference track (truth, else RTK GNSS)
    /map/reference/position       GeoPoints                reference position over time
    /map/gnss_leg                 GeoLineStrings, static   GNSS fixes before the outage
    /map/outage_start             GeoPoints, static        where GNSS was cut
    /map/<method>/track           GeoLineStrings, static   the method's navigated track
    /map/<method>/position        GeoPoints                the method's position over time
    /world                        ViewCoordinates FRD, static (NED: x north, y east, z down)
    /world/vessel                 Transform3D              attitude q_nb (body b FRD in n)
    /world/vessel/hull, /axes     Boxes3D, Arrows3D, static
    /world/vessel/<device>        Transform3D, static      mounting: lever arm, misalignment
    /errors/{horizontal,north,east}/<method>   m
    /errors/heading/<method>      deg
    /attitude/heading/{gyrocompass,reference,<method>}   deg
    /attitude/{roll,pitch}/{fog,reference,<method>}      deg
    /speed/{gnss,dvl_raw,reference,<method>}             m/s
    /<method>/<group>/<name>      every other series of a method's trace
    /events/trial, /events/<method>   TextLog
    /summary                      TextDocument (markdown results table), static

Angles are stored in radians by nav; what a person reads is in degrees, so a
series whose unit is an angle is converted here (:func:`display_unit`).
"""

from __future__ import annotations

import numpy as np

#: the one timeline: sensor time of validity, UTC, as datetime64[ns]
TIMELINE = "sensor_time"
APPLICATION_ID = "seatrial"

MAP = "/map"
WORLD = "/world"
VESSEL = "/world/vessel"
ERRORS = "/errors"
ATTITUDE = "/attitude"
SPEED = "/speed"
EVENTS = "/events"
SUMMARY = "/summary"
CARD = "/card"

#: trace series that have a fixed place in the layout (see nav.trace)
STANDARD_SERIES = {
    "solution/lat_rad", "solution/lon_rad", "solution/heading_rad", "solution/roll_rad",
    "solution/pitch_rad", "solution/speed_mps", "error/horizontal_m", "error/north_m",
    "error/east_m", "error/heading_rad", "baseline/lat_rad", "baseline/lon_rad",
}
#: how many sd the bounds drawn around a state are
SD_BOUND = 3.0

RGB = tuple[int, int, int]
REFERENCE_COLOR: RGB = (230, 230, 230)
#: the reference (truth) in time series: dim, so that the sensors and methods drawn over it stay visible
REFERENCE_LINE_COLOR: RGB = (120, 120, 120)
GNSS_COLOR: RGB = (60, 200, 90)
OUTAGE_COLOR: RGB = (255, 60, 60)
SENSOR_COLOR: RGB = (240, 200, 40)     # gyrocompass, FOG
DVL_COLOR: RGB = (150, 150, 150)
REJECTED_COLOR: RGB = (255, 40, 40)
_METHOD_COLORS: tuple[RGB, ...] = (
    (255, 140, 30),    # method1: orange
    (40, 150, 255),    # method2: blue
    (200, 90, 255),    # a third (e.g. method2 with heading aid): purple
    (0, 210, 200),
    (255, 90, 170),
)
_PALETTE: tuple[RGB, ...] = (
    (40, 150, 255), (255, 140, 30), (60, 200, 90), (230, 70, 70), (200, 90, 255),
    (0, 210, 200), (240, 200, 40), (255, 90, 170), (160, 160, 160),
)
_LEVELS = {"info": "INFO", "warning": "WARN", "warn": "WARN", "error": "ERROR", "debug": "DEBUG"}

_DEG = 180.0 / np.pi
#: unit as stored -> (unit as shown, scale)
_UNITS = {
    "rad": ("deg", _DEG),
    "rad/s": ("deg/s", _DEG),
    "rad/h": ("deg/h", _DEG),
    "rad/s^2": ("deg/s^2", _DEG),
    "rad^2": ("deg^2", _DEG**2),
    "(rad/s)^2": ("(deg/s)^2", _DEG**2),
    "rad/s/sqrt(Hz)": ("deg/s/sqrt(Hz)", _DEG),
    "rad/sqrt(s)": ("deg/sqrt(s)", _DEG),
}


def method_color(methods: list[str] | tuple[str, ...], method: str) -> RGB:
    """A method's colour, stable by its rank among the methods of one run."""
    names = sorted(methods, key=method_sort_key)
    return _METHOD_COLORS[names.index(method) % len(_METHOD_COLORS)] if method in names else _PALETTE[-1]


def palette(i: int) -> RGB:
    return _PALETTE[i % len(_PALETTE)]


def method_sort_key(name: str) -> tuple[int, str]:
    digits = "".join(c for c in name if c.isdigit())
    return (int(digits) if digits else 99, name)


def method_title(name: str) -> str:
    """``method1`` -> ``Method 1``, ``method2_heading_aid`` -> ``Method 2 heading aid``."""
    head, _, rest = name.partition("_")
    if head.startswith("method") and head[6:].isdigit():
        title = f"Method {head[6:]}"
    else:
        title = head.replace("-", " ").capitalize()
    return f"{title} {rest.replace('_', ' ')}".strip()


def display_unit(unit: str) -> tuple[str, float]:
    """(unit shown to a person, scale factor): angles in rad become degrees."""
    return _UNITS.get(unit.strip(), (unit, 1.0))


#: name suffix -> unit, for series whose unit lives in their name (``bias_rad_s``, ``vx_mps``)
_SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_rad", "rad"), ("_mps2", "m/s^2"), ("_mps", "m/s"), ("_deg_s", "deg/s"),
                 ("_deg", "deg"), ("_m", "m"), ("_s", "s"), ("_c", "C"))


def series_unit(unit: str, name: str = "") -> tuple[str, float]:
    """(unit shown, scale) of a series or column: its unit, else the unit its name ends in; rad -> deg."""
    if not unit.strip():
        for suffix, u in _SUFFIX_UNITS:
            if name.endswith(suffix):
                unit = u
                break
    return display_unit(unit)


def strip_unit_suffix(name: str) -> str:
    """``bias_rad_s`` -> ``bias``; a name without a unit suffix is returned as is."""
    for suffix, _ in _SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def series_label(name: str, unit: str) -> str:
    """What a person reads in a legend: ``bias_rad_s`` shown in deg/s -> ``bias (deg/s)``."""
    base = name
    for suffix, _ in _SUFFIX_UNITS:
        if base.endswith(suffix) and len(base) > len(suffix):
            base = base[: -len(suffix)]
            break
    base = base.replace("_", " ").strip()
    return f"{base} ({unit})" if unit else base


#: trace groups that are acronyms, written as such in plot titles
ACRONYMS = {"dvl", "dzupt", "gnss", "imu", "ins", "kf", "nis", "nees", "fog", "cog"}


def group_title(group: str) -> str:
    """A trace group as a person reads it in a title: ``dzupt`` -> ``DZUPT``, ``speed_kf`` -> ``speed KF``."""
    return " ".join(w.upper() if w in ACRONYMS else w for w in group.split("_"))


def text_level(level: str) -> str:
    """nav.trace.Event level -> Rerun TextLog level."""
    return _LEVELS.get(level.lower(), level.upper())


def entity_part(name: str) -> str:
    """A safe entity path part from a label ("x bow" -> "x_bow")."""
    out = "".join(c if (c.isalnum() or c in "_-.") else "_" for c in name.strip())
    return out or "_"


def q_wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton quaternions, scalar first (nav's ``q_nb_wxyz``) -> Rerun's scalar last (xyzw).

    The one place the order changes (DESIGN.md "Frames and units"). Accepts (4,)
    or (N, 4); returns float64 of the same shape.
    """
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion needs 4 components, got shape {q.shape}")
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def euler_to_q_nb_wxyz(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Attitude from roll, pitch, yaw (ZYX, b FRD in n NED) as ``q_nb_wxyz``, (N, 4) (math in nav.rotations)."""
    from nav.rotations import euler_zyx_to_quat_wxyz

    return euler_zyx_to_quat_wxyz(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (roll_rad, pitch_rad, yaw_rad)))


def ns_to_datetime64(t_ns: np.ndarray) -> np.ndarray:
    """int64 ns since the Unix epoch -> datetime64[ns] (no copy when already int64)."""
    return np.asarray(t_ns, dtype=np.int64).view("datetime64[ns]")
