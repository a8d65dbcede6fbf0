"""The stream table: which topic carries which message, and how its fields become array columns.

One declarative table, read both ways (STYLE.md 17): ``nav.dataset.load``
turns a file's messages into the arrays the methods use with
:func:`columns_of`, and ``sim.writer`` turns the simulator's arrays into
messages with :func:`serialize`. Adding a field to a stream is one
:class:`Column` here.

A :class:`Column` names an array column and the message field it comes from.
A field holding a sub-message (``Vector3``, ``Quaternion``) gives a column of
its components in the sub-message's field order (x, y, z / w, x, y, z).
Units and frames are the contract's (schemas/*.proto): SI, radians, frames
``_b`` body FRD, ``_n`` NED, ``_d`` the DVL's frame; latitude and longitude
are degrees on the wire and radians in the arrays (``degrees=True``).

Every column is written; ``load=False`` columns (a device's status word, the
GNSS geoid separation, ...) are not part of the loaded arrays
(``sim.simulate.CONTRACT_COLUMNS``). Each message's ``time_ns`` is the
stream's ``t_ns``; loading takes the record's publish time, else
``time_ns``, else the log time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from schemas.imu_frame import utc_ns_to_gps
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_NED
from schemas.messages import (
    Attitude, AttitudeErrorState, Depth, Dvl, DvlErrorState, GnssErrorState, GnssFix, GnssVelocity, Heading,
    HeadingErrorState, Imu, ImuErrorState, TruthPose,
)
from schemas.wire import Layout


@dataclass(frozen=True)
class Column:
    """One array column and the message field it is read from and written to.

    Attributes
    ----------
    name : the column (``omega_ib_b``)
    field : the message field (``angular_velocity_b``); a sub-message gives one column per component
    unit, frame : as the contract states them (documentation; ``frame`` empty for scalars)
    degrees : the field is in degrees, the column in radians
    when : a bool field of the message; the column reads NaN where it is false, and is written true where the column is not NaN
    absent : for a sub-message field: the column where the message does not have it, from the stream's other columns
    load : part of the loaded arrays
    """

    name: str
    field: str
    unit: str
    frame: str = ""
    degrees: bool = False
    when: str = ""
    absent: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None
    load: bool = True


@dataclass(frozen=True)
class StreamSpec:
    """A stream: its group name in the arrays, its topic, its message, its columns.

    ``frame_id`` is written into every message that has the field;
    ``derived`` gives the values of further fields from the stream's columns
    when writing (the IMU's GPS week and time of week from ``t_ns``).
    On loading, ``adjust`` gives columns their meaning for the methods from
    the decoded ones (a DVL velocity in earth coordinates is no body-velocity
    lock), and ``keep`` selects the rows that are data for them (an invalid
    GNSS fix stays in the file, it is not a fix).
    """

    group: str
    topic: str
    message: type
    columns: tuple[Column, ...]
    frame_id: str = ""
    derived: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None
    adjust: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None
    keep: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None

    @cached_property
    def layout(self) -> Layout:
        return Layout.of(self.message)

    @property
    def loaded(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns if c.load)


def _v_n_from_course(cols: dict[str, np.ndarray]) -> np.ndarray:
    """v_n of a GnssVelocity without one: from speed and course over ground, down 0 (the contract's rule).

    A receiver that sends only VTG/RMC (and a table imported without the
    ``v_n_*`` columns) gives speed and course alone.
    """
    s, c = cols["speed_mps"], cols["course_rad"]
    return np.stack([s * np.cos(c), s * np.sin(c), np.zeros_like(s)], axis=1)


def _body_velocity_lock(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Earth-frame (NED) velocities (a PD0/PD6 DVL set to earth coordinates) are not a body velocity."""
    return {"bottom_lock": cols["bottom_lock"].astype(bool) & (cols["velocity_frame"] != DVL_VELOCITY_FRAME_NED)}


def _valid_fix(cols: dict[str, np.ndarray]) -> np.ndarray:
    """A fix the receiver marks invalid (quality 0, no position: GnssFix.invalid) is no fix."""
    return ~cols["invalid"].astype(bool)


def _gps_time(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    week, tow = utc_ns_to_gps(cols["t_ns"])
    return {"gps_week": week, "gps_tow_ns": tow}


C = Column
#: every stream of the contract (DESIGN.md's channel table), in the order nav.dataset lists them
STREAMS: tuple[StreamSpec, ...] = (
    StreamSpec("imu", "/imu", Imu, (
        C("omega_ib_b", "angular_velocity_b", "rad/s", "b"),
        C("f_ib_b", "specific_force_b", "m/s^2", "b"),
        C("temperature_c", "temperature_c", "degC"),
        C("sequence", "sequence", "count"),
        C("status", "status", "bits"),
    ), frame_id="imu", derived=_gps_time),
    StreamSpec("dvl", "/dvl", Dvl, (
        C("v_d", "bottom_velocity_d", "m/s", "d"),
        C("bottom_lock", "bottom_lock", "bool"),
        C("water_v_d", "water_velocity_d", "m/s", "d"),
        C("water_lock", "water_lock", "bool"),
        C("depth_m", "depth_m", "m"),
        C("status", "status", "bits", load=False),
        C("velocity_frame", "velocity_frame", "enum DvlVelocityFrame", load=False),
    ), frame_id="dvl", adjust=_body_velocity_lock),
    StreamSpec("gnss_fix", "/gnss/fix", GnssFix, (
        C("lat_rad", "latitude_deg", "rad", degrees=True),
        C("lon_rad", "longitude_deg", "rad", degrees=True),
        C("height_m", "height_m", "m"),
        C("quality", "quality", "GGA quality"),
        C("satellites", "satellites", "count"),
        C("hdop", "hdop", "1"),
        C("sd_n_m", "sd_north_m", "m", "n"),
        C("sd_e_m", "sd_east_m", "m", "n"),
        C("sd_d_m", "sd_down_m", "m", "n"),
        C("geoid_separation_m", "geoid_separation_m", "m", load=False),
        C("correction_age_s", "correction_age_s", "s", load=False),
        C("invalid", "invalid", "bool", load=False),
    ), frame_id="gnss", keep=_valid_fix),
    StreamSpec("gnss_vel", "/gnss/velocity", GnssVelocity, (
        C("v_n", "v_n", "m/s", "n", absent=_v_n_from_course),
        C("speed_mps", "speed_mps", "m/s"),
        C("course_rad", "course_rad", "rad"),
        C("speed_sd_mps", "speed_sd_mps", "m/s", load=False),
    ), frame_id="gnss"),
    StreamSpec("heading", "/heading", Heading, (
        C("heading_rad", "heading_rad", "rad"),
        C("rot_rad_s", "rate_of_turn_rad_s", "rad/s", when="has_rate_of_turn"),
        C("valid", "valid", "bool"),
    ), frame_id="gyrocompass"),
    StreamSpec("attitude_ref", "/attitude/reference", Attitude, (
        C("roll_rad", "roll_rad", "rad"),
        C("pitch_rad", "pitch_rad", "rad"),
    ), frame_id="fog"),
    StreamSpec("depth", "/depth", Depth, (
        C("depth_m", "depth_m", "m"),
        C("offset_m", "offset_m", "m", load=False),
    ), frame_id="dvl"),
    StreamSpec("truth", "/truth/pose", TruthPose, (
        C("lat_rad", "latitude_deg", "rad", degrees=True),
        C("lon_rad", "longitude_deg", "rad", degrees=True),
        C("height_m", "height_m", "m"),
        C("q_nb_wxyz", "q_nb", "1", "b to n"),
        C("roll_rad", "roll_rad", "rad"),
        C("pitch_rad", "pitch_rad", "rad"),
        C("yaw_rad", "yaw_rad", "rad"),
        C("v_n", "v_n", "m/s", "n"),
        C("v_b", "v_b", "m/s", "b"),
        C("omega_nb_b", "omega_nb_b", "rad/s", "b"),
        C("sideslip_rad", "sideslip_rad", "rad"),
        C("current_n", "current_n", "m/s", "n"),
        C("water_depth_m", "water_depth_m", "m"),
    )),
    StreamSpec("truth_imu_error", "/truth/imu_error", ImuErrorState, (
        C("gyro_bias_b", "gyro_bias_b", "rad/s", "b"),
        C("accel_bias_b", "accel_bias_b", "m/s^2", "b"),
        C("temperature_c", "temperature_c", "degC"),
    )),
    StreamSpec("truth_dvl_error", "/truth/dvl_error", DvlErrorState, (
        C("velocity_error_d", "velocity_error_d", "m/s", "d"),
        C("jump_d", "jump_d", "m/s", "d"),
        C("scale_error", "scale_error", "1"),
        C("misalignment_yaw_rad", "misalignment_yaw_rad", "rad"),
        C("bottom_lock", "bottom_lock", "bool"),
    )),
    StreamSpec("truth_heading_error", "/truth/heading_error", HeadingErrorState, (
        C("heading_error_rad", "heading_error_rad", "rad"),
    )),
    StreamSpec("truth_attitude_error", "/truth/attitude_error", AttitudeErrorState, (
        C("roll_error_rad", "roll_error_rad", "rad"),
        C("pitch_error_rad", "pitch_error_rad", "rad"),
    )),
    StreamSpec("truth_gnss_error", "/truth/gnss_error", GnssErrorState, (
        C("position_error_n", "position_error_n", "m", "n"),
        C("velocity_error_n", "velocity_error_n", "m/s", "n"),
    )),
)
del C

BY_GROUP = {s.group: s for s in STREAMS}
BY_TOPIC = {s.topic: s for s in STREAMS}


def _leaves(lay: Layout, name: str) -> list[tuple[str, ...]]:
    """The leaf paths of a field: itself, or its sub-message's components in field order."""
    f = lay.descriptor.fields_by_name[name]
    if f.message_type is None:
        return [(name,)]
    return [(name, g.name) for g in f.message_type.fields if (name, g.name) in lay.paths]


# --------------------------------------------------------------------------- reading


def columns_of(spec: StreamSpec, lay: Layout, F: np.ndarray, I: np.ndarray, P: np.ndarray,
               publish_ns: np.ndarray, log_ns: np.ndarray) -> dict[str, np.ndarray]:
    """The loaded columns (and ``t_ns``) of decoded messages, unsorted.

    ``lay`` is the layout of the class the messages were decoded with (the
    contract's, or one built from the file's own schema, matched by field name).
    """
    raw: dict[str, np.ndarray] = {}
    for c in spec.columns:
        leaves = _leaves(lay, c.field)
        values = [lay.column(p, F, I) for p in leaves]
        v = values[0] if len(values) == 1 and len(leaves[0]) == 1 else np.stack(values, axis=1)
        if c.degrees:
            v = np.deg2rad(v)
        if c.when:
            v = np.where(lay.column((c.when,), F, I), v, np.nan)
        raw[c.name] = v
    if spec.adjust is not None:
        raw.update(spec.adjust(raw))
    out = {}
    for c in spec.columns:
        v = raw[c.name]
        if c.absent is not None:
            v = np.where(lay.has(c.field, P)[:, None], v, c.absent(raw))
        if c.load:
            out[c.name] = np.ascontiguousarray(v)
    time_ns = lay.column(("time_ns",), F, I)
    out["t_ns"] = np.where(publish_ns != 0, publish_ns, np.where(time_ns != 0, time_ns, log_ns)).astype(np.int64)
    if spec.keep is not None:
        rows = spec.keep(raw)
        if not rows.all():
            out = {k: v[rows] for k, v in out.items()}
    return out


# --------------------------------------------------------------------------- writing


def serialize(spec: StreamSpec, stream: dict[str, np.ndarray]) -> tuple[bytes, np.ndarray]:
    """Serialize every row of a stream (columns as named here, plus ``t_ns``) to its messages.

    Returns ``(data, ends)`` (message i is ``data[ends[i - 1]:ends[i]]``),
    byte for byte what protobuf's ``SerializeToString`` gives for the same
    values. A column the stream lacks is left at its default; an integer out
    of its field's range raises ValueError, as protobuf does.
    """
    lay = spec.layout
    n = len(stream["t_ns"])
    F = np.zeros((n, lay.n_float))
    I = np.zeros((n, lay.n_int), np.int64)
    values: dict[str, np.ndarray] = {"time_ns": stream["t_ns"]}
    messages = []
    for c in spec.columns:
        if c.name not in stream:
            continue
        v = np.asarray(stream[c.name])
        if c.degrees:
            v = np.rad2deg(v)
        if c.when:
            values[c.when] = ~np.isnan(v)
        values[c.field] = v
    if spec.derived is not None:
        values.update(spec.derived(stream))
    for name, v in values.items():
        leaves = _leaves(lay, name)
        if len(leaves[0]) == 2:
            messages.append(name)
            v = np.asarray(v).reshape(n, len(leaves))
            for k, path in enumerate(leaves):
                _put(lay, path, v[:, k], F, I)
        else:
            _put(lay, leaves[0], np.asarray(v), F, I)
    strings = {"frame_id": spec.frame_id} if spec.frame_id and "frame_id" in lay.descriptor.fields_by_name else {}
    return lay.encode(F, I, tuple(messages), strings)


_RANGES = {"int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1), "enum": (-(2**31), 2**31 - 1),
           "uint64": (0, 2**63 - 1), "int64": (-(2**63), 2**63 - 1), "bool": (0, 1)}


def _put(lay: Layout, path: tuple[str, ...], v: np.ndarray, F: np.ndarray, I: np.ndarray) -> None:
    table, col = lay.paths[path]
    if table == "F":
        F[:, col] = v
        return
    from google.protobuf.descriptor import FieldDescriptor as FD

    kind = {FD.TYPE_INT32: "int32", FD.TYPE_ENUM: "enum", FD.TYPE_UINT32: "uint32", FD.TYPE_UINT64: "uint64",
            FD.TYPE_BOOL: "bool"}.get(lay.types[path], "int64")
    iv = v.astype(np.int64)
    if kind != "bool" and len(iv) and (iv.min() < _RANGES[kind][0] or iv.max() > _RANGES[kind][1]
                                       or (v.dtype.kind == "f" and not np.array_equal(iv, v))):
        raise ValueError(f"{lay.descriptor.full_name}.{'.'.join(path)}: a value outside its {kind} range")
    I[:, col] = (v != 0) if kind == "bool" else iv


__all__ = ["BY_GROUP", "BY_TOPIC", "Column", "STREAMS", "StreamSpec", "columns_of", "serialize"]
