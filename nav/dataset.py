"""Load a dataset (MCAP) into time-ordered numpy arrays, one group per stream.

Everything downstream of this module (Method 1, Method 2, evaluation, viz)
works on :class:`Trial` arrays: no per-message Python objects in the hot path.
Times are int64 ns since the Unix epoch (UTC); angles in radians; frames as
named (``_b`` body FRD, ``_n`` NED, ``_d`` the DVL's frame).

Each stream is a :class:`Stream`: a mapping of column name to array, all of
the same length, sorted by ``t_ns`` (the sensor time of validity).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from google.protobuf.message import DecodeError

from schemas.dataset import DATASET_METADATA, CorruptDatasetError, DatasetReader, decode_metadata_values
from schemas.messages import OUTAGE_START_LABEL
from schemas.sensors_pb2 import DVL_VELOCITY_FRAME_NED as _DVL_NED


class Stream(dict):
    """Columns of one stream: ``t_ns`` (int64 ns) plus named arrays of equal length."""

    @property
    def t_ns(self) -> np.ndarray:
        return self["t_ns"]

    def __len__(self) -> int:  # number of samples, not of columns
        t = self.get("t_ns")
        return 0 if t is None else int(t.shape[0])

    def __bool__(self) -> bool:
        return len(self) > 0

    def slice(self, mask_or_index) -> Stream:
        """A new Stream with the rows selected by a boolean mask or index array."""
        return Stream({k: v[mask_or_index] for k, v in self.items()})

    def between(self, start_ns: int | None = None, end_ns: int | None = None) -> Stream:
        """Rows with start_ns <= t_ns < end_ns."""
        t = self.t_ns
        lo = 0 if start_ns is None else int(np.searchsorted(t, start_ns, "left"))
        hi = len(t) if end_ns is None else int(np.searchsorted(t, end_ns, "left"))
        return Stream({k: v[lo:hi] for k, v in self.items()})


def _vec(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def _gnss_v_n(m) -> tuple[float, float, float]:
    """v_n of a GnssVelocity; from speed and course over ground when the message has none.

    A receiver that sends only VTG/RMC (and a table imported without the
    ``v_n_*`` columns) gives speed and course alone; the contract says down is
    0 then, so north and east follow from them rather than reading as zeros.
    """
    if m.HasField("v_n"):
        return (m.v_n.x, m.v_n.y, m.v_n.z)
    return (m.speed_mps * math.cos(m.course_rad), m.speed_mps * math.sin(m.course_rad), 0.0)


# topic -> (group name, {column: (dtype, extractor)})
_EXTRACT: dict[str, tuple[str, dict[str, tuple[Any, Any]]]] = {
    "/imu": ("imu", {
        "omega_ib_b": ((np.float64, 3), lambda m: _vec(m.angular_velocity_b)),   # rad/s, b
        "f_ib_b": ((np.float64, 3), lambda m: _vec(m.specific_force_b)),         # m/s^2, b
        "temperature_c": (np.float64, lambda m: m.temperature_c),
        "sequence": (np.int64, lambda m: m.sequence),
        "status": (np.int64, lambda m: m.status),
    }),
    "/dvl": ("dvl", {
        "v_d": ((np.float64, 3), lambda m: _vec(m.bottom_velocity_d)),          # m/s, DVL frame
        # earth-frame velocities (PD0/PD6 set to earth coordinates) are not a body velocity: no lock for the methods
        "bottom_lock": (np.bool_, lambda m: m.bottom_lock and m.velocity_frame != _DVL_NED),
        "water_v_d": ((np.float64, 3), lambda m: _vec(m.water_velocity_d)),
        "water_lock": (np.bool_, lambda m: m.water_lock),
        "depth_m": (np.float64, lambda m: m.depth_m),
    }),
    "/gnss/fix": ("gnss_fix", {
        "lat_rad": (np.float64, lambda m: np.deg2rad(m.latitude_deg)),
        "lon_rad": (np.float64, lambda m: np.deg2rad(m.longitude_deg)),
        "height_m": (np.float64, lambda m: m.height_m),
        "quality": (np.int64, lambda m: m.quality),
        "satellites": (np.int64, lambda m: m.satellites),
        "hdop": (np.float64, lambda m: m.hdop),
        "sd_n_m": (np.float64, lambda m: m.sd_north_m),
        "sd_e_m": (np.float64, lambda m: m.sd_east_m),
        "sd_d_m": (np.float64, lambda m: m.sd_down_m),
    }),
    "/gnss/velocity": ("gnss_vel", {
        "v_n": ((np.float64, 3), _gnss_v_n),                                       # m/s, NED
        "speed_mps": (np.float64, lambda m: m.speed_mps),
        "course_rad": (np.float64, lambda m: m.course_rad),
    }),
    "/heading": ("heading", {
        "heading_rad": (np.float64, lambda m: m.heading_rad),
        "rot_rad_s": (np.float64, lambda m: m.rate_of_turn_rad_s if m.has_rate_of_turn else np.nan),
        "valid": (np.bool_, lambda m: m.valid),
    }),
    "/attitude/reference": ("attitude_ref", {
        "roll_rad": (np.float64, lambda m: m.roll_rad),
        "pitch_rad": (np.float64, lambda m: m.pitch_rad),
    }),
    "/depth": ("depth", {
        "depth_m": (np.float64, lambda m: m.depth_m),
    }),
    "/truth/pose": ("truth", {
        "lat_rad": (np.float64, lambda m: np.deg2rad(m.latitude_deg)),
        "lon_rad": (np.float64, lambda m: np.deg2rad(m.longitude_deg)),
        "height_m": (np.float64, lambda m: m.height_m),
        "q_nb_wxyz": ((np.float64, 4), lambda m: (m.q_nb.w, m.q_nb.x, m.q_nb.y, m.q_nb.z)),
        "roll_rad": (np.float64, lambda m: m.roll_rad),
        "pitch_rad": (np.float64, lambda m: m.pitch_rad),
        "yaw_rad": (np.float64, lambda m: m.yaw_rad),
        "v_n": ((np.float64, 3), lambda m: _vec(m.v_n)),
        "v_b": ((np.float64, 3), lambda m: _vec(m.v_b)),
        "omega_nb_b": ((np.float64, 3), lambda m: _vec(m.omega_nb_b)),
        "sideslip_rad": (np.float64, lambda m: m.sideslip_rad),
        "current_n": ((np.float64, 3), lambda m: _vec(m.current_n)),
        "water_depth_m": (np.float64, lambda m: m.water_depth_m),
    }),
    "/truth/imu_error": ("truth_imu_error", {
        "gyro_bias_b": ((np.float64, 3), lambda m: _vec(m.gyro_bias_b)),
        "accel_bias_b": ((np.float64, 3), lambda m: _vec(m.accel_bias_b)),
        "temperature_c": (np.float64, lambda m: m.temperature_c),
    }),
    "/truth/dvl_error": ("truth_dvl_error", {
        "velocity_error_d": ((np.float64, 3), lambda m: _vec(m.velocity_error_d)),
        "jump_d": ((np.float64, 3), lambda m: _vec(m.jump_d)),
        "scale_error": (np.float64, lambda m: m.scale_error),
        "misalignment_yaw_rad": (np.float64, lambda m: m.misalignment_yaw_rad),
        "bottom_lock": (np.bool_, lambda m: m.bottom_lock),
    }),
    "/truth/heading_error": ("truth_heading_error", {
        "heading_error_rad": (np.float64, lambda m: m.heading_error_rad),
    }),
    "/truth/attitude_error": ("truth_attitude_error", {
        "roll_error_rad": (np.float64, lambda m: m.roll_error_rad),
        "pitch_error_rad": (np.float64, lambda m: m.pitch_error_rad),
    }),
    "/truth/gnss_error": ("truth_gnss_error", {
        "position_error_n": ((np.float64, 3), lambda m: _vec(m.position_error_n)),
        "velocity_error_n": ((np.float64, 3), lambda m: _vec(m.velocity_error_n)),
    }),
}

STREAMS = tuple(group for group, _ in _EXTRACT.values())


@dataclass
class Annotation:
    start_ns: int
    end_ns: int
    label: str
    text: str


@dataclass
class Trial:
    """A whole dataset as arrays.

    Attributes
    ----------
    streams : dict of group name -> Stream
        ``imu``, ``dvl``, ``gnss_fix``, ``gnss_vel``, ``heading``,
        ``attitude_ref``, ``depth``, and for simulations ``truth`` and
        ``truth_*_error``. A stream the file does not have is an empty Stream.
    info : dict
        The ``seatrial.dataset`` metadata, JSON values decoded.
    annotations : list of Annotation
    config_toml : str or None
        The trial config attachment, if any.
    path : str
    card : dict
        The dataset card (``seatrial.card``, schemas/card.py), {} when there is none.
    """

    streams: dict[str, Stream]
    info: dict[str, Any] = field(default_factory=dict)
    annotations: list[Annotation] = field(default_factory=list)
    config_toml: str | None = None
    path: str = ""
    card: dict[str, Any] = field(default_factory=dict)

    def __getattr__(self, name: str) -> Stream:
        streams = self.__dict__.get("streams", {})
        if name in streams:
            return streams[name]
        if name in STREAMS:  # a stream the dataset does not have reads as empty, as load() gives it
            return Stream(t_ns=np.zeros(0, np.int64))
        raise AttributeError(name)

    @property
    def outage_start_ns(self) -> int | None:
        """The marked GNSS outage start: the annotation, else the metadata key."""
        for a in self.annotations:
            if a.label == OUTAGE_START_LABEL:
                return a.start_ns
        v = self.info.get("outage_start_ns")
        return None if v is None else int(v)

    @property
    def has_truth(self) -> bool:
        return bool(self.streams.get("truth"))

    @property
    def mounting(self) -> dict[str, dict[str, Any]]:
        """Per device: ``lever_arm_m`` [x, y, z] from the IMU in b, ``misalignment_deg`` [roll, pitch, yaw]."""
        return self.info.get("mounting") or {}

    @property
    def start_ns(self) -> int:
        return min(int(s.t_ns[0]) for s in self.streams.values() if len(s))

    @property
    def end_ns(self) -> int:
        return max(int(s.t_ns[-1]) for s in self.streams.values() if len(s))


def _row_function(cols):
    """One function giving a message's columns as a flat tuple (one call per message)."""
    fns = [(fn, isinstance(dtype, tuple)) for dtype, fn in cols.values()]

    def row(m):
        out = []
        for fn, wide in fns:
            if wide:
                out.extend(fn(m))
            else:
                out.append(fn(m))
        return out

    return row


def _columns(items: list, cols) -> Stream:
    """A Stream from (t_ns, flat row) pairs: one array conversion per stream."""
    n = len(items)
    s = Stream()
    s["t_ns"] = np.fromiter((t for t, _ in items), dtype=np.int64, count=n)
    width = sum(d[1] if isinstance(d, tuple) else 1 for d, _ in cols.values())
    table = np.array([r for _, r in items], dtype=np.float64).reshape(n, width)
    k = 0
    for name, (dtype, _) in cols.items():
        if isinstance(dtype, tuple):
            base, w = dtype
            s[name] = np.ascontiguousarray(table[:, k : k + w], dtype=base)
            k += w
        else:
            s[name] = table[:, k].astype(dtype)
            k += 1
    if n and np.any(np.diff(s["t_ns"]) < 0):
        s = s.slice(np.argsort(s["t_ns"], kind="stable"))
    return s


def _parse(cls, data: bytes, path: str, topic: str):
    msg = cls()
    try:
        msg.ParseFromString(data)
    except DecodeError:
        raise CorruptDatasetError(path, f"a message on {topic} does not decode as {cls.DESCRIPTOR.full_name}") from None
    return msg


def load(path: str | os.PathLike, streams: tuple[str, ...] | None = None) -> Trial:
    """Read a dataset into a :class:`Trial`.

    Parameters
    ----------
    path : the MCAP file
    streams : group names to load (default all of ``STREAMS``)

    Raises
    ------
    schemas.dataset.DatasetError
        On a file that is not MCAP, corrupt, truncated or hostile.
    """
    wanted = set(STREAMS if streams is None else streams)
    topics = {t: spec for t, spec in _EXTRACT.items() if spec[0] in wanted}
    rows: dict[str, list] = {t: [] for t in topics}
    reader = DatasetReader(path)
    annotations: list[Annotation] = []
    info: dict[str, Any] = {}
    config = None
    card: dict[str, Any] = {}
    from mcap.records import Attachment, Metadata

    from schemas.card import CARD_METADATA, decode as decode_card

    from schemas.messages import Annotation as AnnotationMsg

    rowfn = {t: _row_function(cols) for t, (_, cols) in topics.items()}
    decoders: dict[int, Any] = {}
    for record in reader.records():
        if isinstance(record, Metadata):
            if record.name == DATASET_METADATA:
                info = decode_metadata_values(dict(record.metadata))
            elif record.name == CARD_METADATA:
                card = decode_card(dict(record.metadata))
            continue
        if isinstance(record, Attachment):
            if record.name in ("config.toml", "trial.toml") and config is None:
                config = record.data.decode("utf-8", errors="replace")
            continue
        channel_id = getattr(record, "channel_id", None)
        if channel_id is None or not hasattr(record, "data"):
            continue
        channel = reader.channels[channel_id]
        topic = channel.topic
        if topic == "/annotations":
            msg = _parse(AnnotationMsg, record.data, reader.path, topic)
            annotations.append(Annotation(msg.start_ns, msg.end_ns, msg.label, msg.text))
            continue
        if topic not in topics:
            continue
        cls = decoders.get(channel_id)
        if cls is None:
            cls = decoders[channel_id] = reader.message_class(channel)
        msg = _parse(cls, record.data, reader.path, topic)
        rows[topic].append((record.publish_time or msg.time_ns or record.log_time, rowfn[topic](msg)))

    out: dict[str, Stream] = {}
    for topic, (group, cols) in _EXTRACT.items():
        out[group] = _columns(rows.get(topic, []), cols)
    annotations.sort(key=lambda a: a.start_ns)
    return Trial(streams=out, info=info, annotations=annotations, config_toml=config, path=str(path), card=card)
