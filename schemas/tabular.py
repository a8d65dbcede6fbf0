"""Datasets as tables: one CSV or Parquet file per stream, and back.

A dataset from another system comes in (``seatrial import csv DIR``) and a
shared dataset goes out (``seatrial export trial.mcap --format csv|parquet``)
through this module. The column layout is derived from the protobuf
descriptors of the data contract, with names that carry unit and frame
(``omega_ib_b_x_rad_s``, ``v_n_north_m_s``); the README (Exported tables: columns) lists them.

Every table has

- ``time_ns``: the sensor's time of validity, int64 ns since the Unix epoch,
  UTC (the message's own ``time_ns``; for messages without one, the MCAP
  publish time);
- ``log_time_ns``: the receive time (MCAP log time), int64 ns UTC;
- ``publish_time_ns`` only where the MCAP publish time differs from
  ``time_ns`` in some row;
- then one column per scalar field: vectors split per axis (x, y, z in b and
  d; north, east, down in n), quaternions per component (w, x, y, z),
  bytes as hex (``data_hex``), enums as their integer code, repeated fields
  and nested lists as JSON (``tags_json``, ``devices_json``), timestamps
  as int ns (``timestamp_ns``).

Beside the tables, ``dataset.json`` holds the metadata records (the
``seatrial.dataset`` values decoded from JSON), the channel list (file,
topic, schema, count) and the attachments, each also written as a file
(``config.toml``). ``/gnss/location`` is not exported when ``/gnss/fix`` is:
it is the writer's mirror of the fix and is rebuilt on import.

Import checks every cell: a missing required column, an unknown column, a
value that is not a number, or a time that goes backwards raises
:class:`TableError` naming the file and the row (row 1 is the header, as in
a spreadsheet).
"""

from __future__ import annotations

import base64
import csv
import heapq
import json
import math
import operator
import os
import pathlib
import re
from collections.abc import Callable, Iterable, Iterator
from array import array
from dataclasses import dataclass, field
from typing import Any

from google.protobuf import json_format
from google.protobuf.descriptor import FieldDescriptor

from schemas.dataset import DATASET_METADATA, DatasetError, DatasetReader, DatasetWriter, decode_metadata_values
from schemas.messages import MESSAGE_TYPES, TOPICS, message_type_for_topic

FORMATS = ("csv", "parquet")
DATASET_JSON = "dataset.json"
LOCATION_TOPIC, FIX_TOPIC = "/gnss/location", "/gnss/fix"


class TableError(DatasetError):
    """A table (CSV/Parquet) cannot be imported or exported; ``str()`` names the file and row."""


class MissingDependencyError(DatasetError):
    """An optional dependency (pyarrow for Parquet) is not installed."""


# --------------------------------------------------------------------------- column layout

# (message, vector field) -> (column prefix, axes, unit suffix)
_XYZ, _NED = ("x", "y", "z"), ("north", "east", "down")
VECTOR_COLUMNS: dict[tuple[str, str], tuple[str, tuple[str, ...], str]] = {
    ("seatrial.v1.Imu", "angular_velocity_b"): ("omega_ib_b", _XYZ, "rad_s"),
    ("seatrial.v1.Imu", "specific_force_b"): ("f_ib_b", _XYZ, "m_s2"),
    ("seatrial.v1.Dvl", "bottom_velocity_d"): ("v_bottom_d", _XYZ, "m_s"),
    ("seatrial.v1.Dvl", "water_velocity_d"): ("v_water_d", _XYZ, "m_s"),
    ("seatrial.v1.GnssVelocity", "v_n"): ("v_n", _NED, "m_s"),
    ("seatrial.v1.TruthPose", "v_n"): ("v_n", _NED, "m_s"),
    ("seatrial.v1.TruthPose", "v_b"): ("v_b", _XYZ, "m_s"),
    ("seatrial.v1.TruthPose", "omega_nb_b"): ("omega_nb_b", _XYZ, "rad_s"),
    ("seatrial.v1.TruthPose", "current_n"): ("current_n", _NED, "m_s"),
    ("seatrial.v1.ImuErrorState", "gyro_bias_b"): ("gyro_bias_b", _XYZ, "rad_s"),
    ("seatrial.v1.ImuErrorState", "accel_bias_b"): ("accel_bias_b", _XYZ, "m_s2"),
    ("seatrial.v1.DvlErrorState", "velocity_error_d"): ("velocity_error_d", _XYZ, "m_s"),
    ("seatrial.v1.DvlErrorState", "jump_d"): ("jump_d", _XYZ, "m_s"),
    ("seatrial.v1.GnssErrorState", "position_error_n"): ("position_error_n", _NED, "m"),
    ("seatrial.v1.GnssErrorState", "velocity_error_n"): ("velocity_error_n", _NED, "m_s"),
    ("seatrial.v1.NavSolution", "v_n"): ("v_n", _NED, "m_s"),
}

#: columns an imported table must have, per message (time_ns always); the rest default
REQUIRED: dict[str, tuple[str, ...]] = {
    "seatrial.v1.Imu": ("omega_ib_b_x_rad_s", "omega_ib_b_y_rad_s", "omega_ib_b_z_rad_s",
                        "f_ib_b_x_m_s2", "f_ib_b_y_m_s2", "f_ib_b_z_m_s2"),
    "seatrial.v1.Dvl": ("v_bottom_d_x_m_s", "v_bottom_d_y_m_s", "bottom_lock"),
    "seatrial.v1.GnssFix": ("latitude_deg", "longitude_deg", "height_m"),
    "seatrial.v1.GnssVelocity": ("speed_mps", "course_rad"),
    "seatrial.v1.Heading": ("heading_rad",),
    "seatrial.v1.Attitude": ("roll_rad", "pitch_rad"),
    "seatrial.v1.Depth": ("depth_m",),
    "seatrial.v1.Annotation": ("start_ns", "label"),
    "seatrial.v1.RawBytes": ("data_hex",),
}

#: float columns whose missing value means "unknown" (NaN) rather than 0
NAN_DEFAULTS = {"sd_north_m", "sd_east_m", "sd_down_m", "correction_age_s", "speed_sd_mps", "depth_m"}
#: bool columns that default to true when the table does not have them
TRUE_DEFAULTS = {("seatrial.v1.Heading", "valid")}

_INT_TYPES = {FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_UINT64,
              FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SINT64, FieldDescriptor.TYPE_FIXED32, FieldDescriptor.TYPE_FIXED64,
              FieldDescriptor.TYPE_SFIXED32, FieldDescriptor.TYPE_SFIXED64}
_FLOAT_TYPES = {FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT}
_INT_RANGES = {
    FieldDescriptor.TYPE_UINT32: (0, 2**32 - 1), FieldDescriptor.TYPE_FIXED32: (0, 2**32 - 1),
    FieldDescriptor.TYPE_UINT64: (0, 2**64 - 1), FieldDescriptor.TYPE_FIXED64: (0, 2**64 - 1),
    FieldDescriptor.TYPE_INT32: (-(2**31), 2**31 - 1), FieldDescriptor.TYPE_SINT32: (-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_SFIXED32: (-(2**31), 2**31 - 1),
}
_INT64 = (-(2**63), 2**63 - 1)


@dataclass
class Column:
    """One column: its name, the field path inside the message, and its kind."""

    name: str
    path: tuple[str, ...]
    kind: str  # "int", "float", "bool", "str", "hex", "json", "ts"
    field_type: int = 0
    default: Any = None

    @property
    def arrow_type(self) -> str:
        return {"int": "int64", "float": "float64", "bool": "bool", "ts": "int64"}.get(self.kind, "string")


@dataclass
class Layout:
    """The columns of one message type."""

    message: str
    columns: list[Column]
    has_time_field: bool
    by_name: dict[str, Column] = field(init=False)
    getters: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.by_name = {c.name: c for c in self.columns}
        self.getters = [_getter(c) for c in self.columns]


def _columns(desc, prefix: tuple[str, ...] = (), name_prefix: str = "", top: str = "") -> list[Column]:
    top = top or desc.full_name
    out: list[Column] = []
    for f in sorted(desc.fields, key=lambda f: f.number):
        path = prefix + (f.name,)
        base = f"{name_prefix}{f.name}"
        if f.is_repeated:
            out.append(Column(f"{base}_json", path, "json"))
        elif f.type == FieldDescriptor.TYPE_MESSAGE:
            sub = f.message_type
            if sub.full_name == "google.protobuf.Timestamp":
                out.append(Column(f"{base}_ns", path, "ts"))
            elif not prefix and (top, f.name) in VECTOR_COLUMNS:
                col_prefix, axes, unit = VECTOR_COLUMNS[(top, f.name)]
                for axis, comp in zip(axes, ("x", "y", "z")):
                    out.append(Column(f"{col_prefix}_{axis}_{unit}", path + (comp,), "float", FieldDescriptor.TYPE_DOUBLE))
            else:
                out += _columns(sub, path, f"{base}_", top)
        elif f.type in _FLOAT_TYPES:
            out.append(Column(base, path, "float", f.type, math.nan if f.name in NAN_DEFAULTS else 0.0))
        elif f.type in _INT_TYPES or f.type == FieldDescriptor.TYPE_ENUM:
            out.append(Column(base, path, "int", f.type, 0))
        elif f.type == FieldDescriptor.TYPE_BOOL:
            out.append(Column(base, path, "bool", f.type, (top, f.name) in TRUE_DEFAULTS))
        elif f.type == FieldDescriptor.TYPE_BYTES:
            out.append(Column(f"{base}_hex", path, "hex", f.type, b""))
        else:
            out.append(Column(base, path, "str", f.type, ""))
    return out


_LAYOUTS: dict[str, Layout] = {}


def layout(message_class) -> Layout:
    """The table layout of a protobuf message class (cached by full name)."""
    desc = message_class.DESCRIPTOR
    got = _LAYOUTS.get(desc.full_name)
    if got is None:
        has_time = "time_ns" in desc.fields_by_name and not desc.fields_by_name["time_ns"].is_repeated
        cols = [c for c in _columns(desc) if c.path != ("time_ns",)]
        got = _LAYOUTS[desc.full_name] = Layout(desc.full_name, cols, has_time)
    return got


#: longest table or attachment file name stem; file systems allow 255 bytes for a whole name
MAX_STEM = 100


def file_stem(topic: str) -> str:
    """The table name of a topic: ``/gnss/fix`` -> ``gnss_fix`` (a long one shortened, see :func:`_short`)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", topic.strip("/")).strip("_")
    return _short(stem or "root", topic)


def _short(stem: str, original: str) -> str:
    """A stem of at most MAX_STEM characters: a long one keeps its start and gains a hash of the original.

    The topic or attachment name itself travels in dataset.json, so nothing is lost.
    """
    if len(stem) <= MAX_STEM:
        return stem
    import hashlib

    return f"{stem[:MAX_STEM - 9]}_{hashlib.sha1(original.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"


def topic_for_stem(stem: str) -> str | None:
    """The standard topic a table name stands for, or None."""
    for topic in TOPICS:
        if file_stem(topic) == stem:
            return topic
    if stem.startswith("raw_") and len(stem) > 4:
        return "/raw/" + stem[4:]
    return None


# --------------------------------------------------------------------------- message <-> row


def _get(msg, path: tuple[str, ...]):
    for name in path[:-1]:
        msg = getattr(msg, name)
    return getattr(msg, path[-1])


def _holder(msg, path: tuple[str, ...]):
    for name in path[:-1]:
        msg = getattr(msg, name)
    return msg


def _getter(c: Column) -> Callable[[Any], Any]:
    if c.kind in ("int", "float", "bool", "str"):
        return operator.attrgetter(".".join(c.path))
    if c.kind == "hex":
        get = operator.attrgetter(".".join(c.path))
        return lambda msg: get(msg).hex()
    if c.kind == "ts":
        get = operator.attrgetter(".".join(c.path))
        return lambda msg: get(msg).ToNanoseconds()

    def as_json(msg):
        holder = _holder(msg, c.path)
        value = getattr(holder, c.path[-1])
        fd = holder.DESCRIPTOR.fields_by_name[c.path[-1]]
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            return json.dumps([json_format.MessageToDict(v, preserving_proto_field_name=True) for v in value])
        if fd.type == FieldDescriptor.TYPE_BYTES:
            return json.dumps([v.hex() for v in value])
        return json.dumps(list(value))

    return as_json


def message_row(lay: Layout, msg) -> list[Any]:
    """The cells of one message, in layout order (native Python values)."""
    return [get(msg) for get in lay.getters]


def _set(msg, c: Column, value) -> None:
    holder = _holder(msg, c.path)
    name = c.path[-1]
    if c.kind == "json":
        fd = holder.DESCRIPTOR.fields_by_name[name]
        target = getattr(holder, name)
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            for item in value:
                json_format.ParseDict(item, target.add())
        elif fd.type == FieldDescriptor.TYPE_BYTES:
            target.extend(bytes.fromhex(v) for v in value)
        else:
            target.extend(value)
    elif c.kind == "ts":
        getattr(holder, name).FromNanoseconds(value)
    else:
        setattr(holder, name, value)


# --------------------------------------------------------------------------- cell parsing

_TRUE = {"true", "1", "yes", "t", "y"}
_FALSE = {"false", "0", "no", "f", "n"}


class _CellError(Exception):
    pass


def _parse_int(value, lo_hi=_INT64) -> int:
    if type(value) is str and value.isdigit():  # the common case: plain non-negative digits
        out = int(value)
        if out <= lo_hi[1]:
            return out
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        out = value
    elif isinstance(value, float):
        if not value.is_integer():
            raise _CellError(f"not an integer ({value!r})")
        out = int(value)
    elif value is None or (isinstance(value, str) and not value.strip()):
        raise _CellError("empty (an integer is needed)")
    else:
        text = str(value).strip()
        try:
            out = int(text)
        except ValueError:
            raise _CellError(f"not an integer ({text[:40]!r})") from None
    if not lo_hi[0] <= out <= lo_hi[1]:
        raise _CellError(f"{out} is out of range")
    return out


def _parse_float(value) -> float:
    if type(value) is str:
        try:
            return float(value)
        except ValueError:
            pass
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if value is None:
        return math.nan
    text = str(value).strip()
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise _CellError(f"not a number ({text[:40]!r})") from None


def _parse_bool(value) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    text = "" if value is None else str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise _CellError(f"not true/false ({str(value)[:40]!r})")


def _parser(c: Column) -> Callable[[Any], Any]:
    """The cell parser of a column (a plain function for the common kinds: import's hot path)."""
    if c.kind == "float":
        return _parse_float
    if c.kind in ("int", "ts"):
        lo_hi = _INT_RANGES.get(c.field_type, _INT64)
        return lambda v: _parse_int(v, lo_hi)
    if c.kind == "bool":
        return _parse_bool
    return lambda v: _parse_cell(c, v)


def _setter(c: Column) -> Callable[[Any, Any], None]:
    if c.kind in ("int", "float", "bool", "str", "hex"):
        if len(c.path) == 1:
            name = c.path[0]
            return lambda msg, v: setattr(msg, name, v)
        if len(c.path) == 2:
            outer, name = c.path
            return lambda msg, v: setattr(getattr(msg, outer), name, v)
    return lambda msg, v: _set(msg, c, v)


def _parse_cell(c: Column, value):
    if c.kind == "float":
        return _parse_float(value)
    if c.kind in ("int", "ts"):
        return _parse_int(value, _INT_RANGES.get(c.field_type, _INT64))
    if c.kind == "bool":
        return _parse_bool(value)
    if c.kind == "hex":
        text = "" if value is None else str(value).strip()
        try:
            return bytes.fromhex(text)
        except ValueError:
            raise _CellError(f"not hexadecimal bytes ({text[:40]!r})") from None
    if c.kind == "json":
        text = "" if value is None else str(value).strip()
        if not text:
            return []
        try:
            out = json.loads(text)
        except json.JSONDecodeError:
            raise _CellError(f"not a JSON list ({text[:40]!r})") from None
        if not isinstance(out, list):
            raise _CellError("not a JSON list")
        return out
    text = "" if value is None else str(value)
    if _SURROGATES.search(text):
        raise _CellError("not valid UTF-8 text")
    return text


_SURROGATES = re.compile("[\udc80-\udcff]")


# --------------------------------------------------------------------------- export


def _store(c: Column):
    """A compact column store: typed arrays for numbers (8 bytes a cell), lists otherwise."""
    if c.kind == "float":
        return array("d")
    if c.kind in ("int", "ts") and c.field_type not in (FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_FIXED64):
        return array("q")
    if c.kind == "bool":
        return array("b")
    return []


#: rows a table holds in memory before they are written out (export streams: memory stays flat in the trial's length)
FLUSH_ROWS = 65_536


@dataclass
class _Sink:
    """One table being exported: up to :data:`FLUSH_ROWS` rows in typed columns, then written out to its file.

    The table has a ``publish_time_ns`` column only when some row's publish
    time differs from its time; rows written before the first such row are
    rewritten once with the column added (their publish time is their time).
    """

    file: str
    topic: str
    message_class: Any
    layout: Layout
    schema: str
    channel_metadata: dict[str, str]
    times: array = field(default_factory=lambda: array("q"))
    log_times: array = field(default_factory=lambda: array("q"))
    publish_times: array = field(default_factory=lambda: array("q"))
    columns: list = field(default_factory=list)
    count: int = 0                    # rows written out so far
    with_publish: bool = False        # some row so far has publish time != time
    path: pathlib.Path | None = None  # the table's file, once its first rows are written
    fmt: str = "csv"
    _out: Any = None                  # the open CSV file or Parquet writer
    _csv: Any = None

    def __post_init__(self) -> None:
        self.columns = [_store(c) for c in self.layout.columns]

    def __len__(self) -> int:
        return self.count + len(self.times)

    def add(self, row: list[Any]) -> None:
        for store, value in zip(self.columns, row):
            store.append(value)

    def flush(self) -> None:
        """Write the rows held to the table's file (opened at the first rows) and let them go."""
        if not len(self.times):
            return
        publish = self.with_publish or any(p != t for p, t in zip(self.publish_times, self.times))
        if publish and not self.with_publish and self._out is not None:
            self._add_publish_column()
        self.with_publish = publish
        if self.fmt == "csv":
            if self._out is None:
                self._out = open(self.path, "w", newline="", encoding="utf-8")
                self._csv = csv.writer(self._out, lineterminator="\n")
                self._csv.writerow(_names(self.layout, publish))
            _csv_rows(self._csv, self, publish)
        else:
            pa, pq = _pyarrow()
            table = _arrow_table(self, publish)
            if self._out is None:
                self._out = pq.ParquetWriter(self.path, table.schema, compression="zstd")
            self._out.write_table(table)
        self.count += len(self.times)
        self.times, self.log_times, self.publish_times = array("q"), array("q"), array("q")
        self.columns = [_store(c) for c in self.layout.columns]

    def close(self) -> None:
        self.flush()
        if self._out is not None:
            self._out.close()
            self._out = self._csv = None

    def _add_publish_column(self) -> None:
        """The rows written so far (their publish time is their time) rewritten with a publish_time_ns column."""
        old = self.path.with_name(self.path.name + ".partial")
        self._out.close()
        os.replace(self.path, old)
        if self.fmt == "csv":
            with open(old, encoding="utf-8", newline="") as src, open(self.path, "w", encoding="utf-8", newline="") as dst:
                t, lt, rest = next(src).split(",", 2)
                dst.write(f"{t},{lt},publish_time_ns,{rest}")
                for line in src:  # time_ns and log_time_ns are integers: the first two fields, never quoted
                    t, lt, rest = line.split(",", 2)
                    dst.write(f"{t},{lt},{t},{rest}")
            self._out = open(self.path, "a", newline="", encoding="utf-8")
            self._csv = csv.writer(self._out, lineterminator="\n")
        else:
            pa, pq = _pyarrow()
            src = pq.ParquetFile(old)
            self._out = None
            for i in range(src.num_row_groups):
                g = src.read_row_group(i)
                g = g.add_column(2, "publish_time_ns", g.column("time_ns")).replace_schema_metadata(g.schema.metadata)
                if self._out is None:
                    self._out = pq.ParquetWriter(self.path, g.schema, compression="zstd")
                self._out.write_table(g)
        old.unlink()


def export_dataset(path: str | os.PathLike, out_dir: str | os.PathLike, fmt: str = "csv",
                   progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Write one table per stream of a dataset into out_dir, plus dataset.json and the attachments.

    Returns the ``dataset.json`` content. Raises DatasetError on a bad input
    file, MissingDependencyError when Parquet is asked for without pyarrow.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (use {' or '.join(FORMATS)})")
    if fmt == "parquet":
        _pyarrow()
    out = pathlib.Path(out_dir)
    if out.exists() and not out.is_dir():
        raise TableError(str(out), "exists and is not a directory")
    from schemas import dataset_set

    path = dataset_set.single(path)
    if dataset_set.is_set(path):  # a rotated set: its members in time order, into the same tables
        ds = dataset_set.DatasetSet.open(path)
        paths, source = ds.paths, ds.name
    else:
        paths, source = [path], None
    sinks: dict[Any, _Sink] = {}
    used_files: set[str] = {DATASET_JSON}
    metadata: dict[str, dict[str, Any]] = {}
    attachments: list[Any] = []
    attachments_seen: set[tuple[str, bytes]] = set()
    topics_seen: set[str] = set()
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)  # the tables are written as the messages are read
    try:
        return _export(paths, source, out, fmt, progress, sinks, used_files, metadata, attachments, attachments_seen,
                       topics_seen)
    except BaseException:
        for sink in sinks.values():  # a bad input (or an interrupt) leaves no half tables behind
            try:
                if sink._out is not None:
                    sink._out.close()
            finally:
                for f in (sink.path, sink.path.with_name(sink.path.name + ".partial")):
                    if f is not None and f.exists():
                        f.unlink()
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise


def _export(paths, source, out: pathlib.Path, fmt: str, progress, sinks, used_files, metadata, attachments,
            attachments_seen, topics_seen) -> dict[str, Any]:
    """export_dataset's reading and writing: each table's rows written out every FLUSH_ROWS (memory flat)."""
    from mcap.records import Attachment, Message, Metadata

    n = 0
    for member in paths:
        reader = DatasetReader(member)
        by_id: dict[int, _Sink] = {}
        for record in reader.records():
            if isinstance(record, Message):
                sink = by_id.get(record.channel_id)
                if sink is None:
                    channel = reader.channels.get(record.channel_id)
                    if channel is None:
                        raise DatasetError(reader.path, f"message on unknown channel {record.channel_id}")
                    cls = reader.message_class(channel)
                    key = (channel.topic, cls.DESCRIPTOR.full_name, json.dumps(dict(channel.metadata), sort_keys=True))
                    sink = by_id[record.channel_id] = sinks.get(key)
                if sink is None:
                    stem = file_stem(channel.topic)
                    name, k = f"{stem}.{fmt}", 2
                    while name in used_files:
                        name, k = f"{stem}_{k}.{fmt}", k + 1
                    used_files.add(name)
                    sink = sinks[key] = by_id[record.channel_id] = _Sink(
                        name, channel.topic, cls, layout(cls), cls.DESCRIPTOR.full_name, dict(channel.metadata),
                        path=out / name, fmt=fmt)
                    topics_seen.add(channel.topic)
                msg = sink.message_class()
                try:
                    msg.ParseFromString(record.data)
                except Exception:
                    raise DatasetError(reader.path, f"a message on {sink.topic} does not decode as {sink.schema}") from None
                t = msg.time_ns if sink.layout.has_time_field else record.publish_time
                sink.times.append(t)
                sink.log_times.append(record.log_time)
                sink.publish_times.append(record.publish_time)
                sink.add(message_row(sink.layout, msg))
                if len(sink.times) >= FLUSH_ROWS:
                    sink.flush()
                n += 1
                if progress is not None and n % 10000 == 0:
                    progress(n)
            elif isinstance(record, Metadata):
                if record.name in metadata:  # a later member of a set repeats it: the first member's
                    continue
                metadata[record.name] = decode_metadata_values(dict(record.metadata), round_trip=True) if record.name == DATASET_METADATA else dict(record.metadata)
            elif isinstance(record, Attachment):
                if (record.name, bytes(record.data)) not in attachments_seen:
                    attachments_seen.add((record.name, bytes(record.data)))
                    attachments.append(record)

    skip_location = FIX_TOPIC in topics_seen
    channels = []
    for sink in sinks.values():
        mirrored = skip_location and sink.topic == LOCATION_TOPIC
        entry = {
            "file": None if mirrored else sink.file, "topic": sink.topic, "schema": sink.schema,
            "count": len(sink), "metadata": sink.channel_metadata,
        }
        if mirrored:
            entry["mirror_of"] = FIX_TOPIC
        if sink.schema not in MESSAGE_TYPES:  # a schema from outside the contract travels with it
            entry["schema_b64"] = _schema_b64(reader, sink.schema)
        channels.append(entry)
        sink.close()
        if mirrored:  # the fix's mirror: rebuilt on import, not a table of its own
            sink.path.unlink()
    att_entries = []
    for a in attachments:
        name = _safe_attachment_name(a.name, used_files)
        used_files.add(name)
        (out / name).write_bytes(a.data)
        att_entries.append({"name": a.name, "file": name, "media_type": a.media_type,
                            "log_time_ns": a.log_time, "create_time_ns": a.create_time})
    info = {
        "format": fmt, "source": os.path.basename(reader.path) if source is None else source, "metadata": metadata,
        "channels": channels, "attachments": att_entries,
    }
    (out / DATASET_JSON).write_text(json.dumps(info, indent=2, sort_keys=False, allow_nan=True) + "\n")
    return info


def _schema_b64(reader: DatasetReader, name: str) -> str:
    for s in reader.schemas.values():
        if s.name == name:
            return base64.b64encode(s.data).decode("ascii")
    return ""


def _safe_attachment_name(name: str, used: set[str]) -> str:
    base = os.path.basename(name.replace("\\", "/")) or "attachment"
    base = re.sub(r"[^A-Za-z0-9_.-]+", "_", base).lstrip(".") or "attachment"
    if len(base) > MAX_STEM:
        stem, dot, ext = base.rpartition(".")
        ext = ext[:20] if dot and 0 < len(ext) <= 20 else ""
        base = _short(stem if ext else base, name) + (f".{ext}" if ext else "")
    if base.endswith((".csv", ".parquet")):
        base += ".bin"
    cand, k = base, 2
    while cand in used:
        stem, dot, ext = base.partition(".")
        cand = f"{stem}_{k}{dot}{ext}"
        k += 1
    return cand


def _names(lay: Layout, with_publish: bool) -> list[str]:
    return ["time_ns", "log_time_ns"] + (["publish_time_ns"] if with_publish else []) + [c.name for c in lay.columns]


def _csv_rows(w, sink: _Sink, with_publish: bool) -> None:
    """The rows a sink holds, as CSV rows."""
    lead = [sink.times, sink.log_times] + ([sink.publish_times] if with_publish else [])
    formatters = [str] * len(lead) + [_CSV_FORMAT.get(c.kind, str) for c in sink.layout.columns]
    for row in zip(*lead, *sink.columns):
        w.writerow([fmt_(v) for fmt_, v in zip(formatters, row)])


def _arrow_table(sink: _Sink, with_publish: bool):
    """The rows a sink holds, as a typed Arrow table (the topic and schema in its metadata)."""
    pa, pq = _pyarrow()
    lead = [sink.times, sink.log_times] + ([sink.publish_times] if with_publish else [])
    arrays = [pa.array(a, pa.int64()) for a in lead]
    for c, values in zip(sink.layout.columns, sink.columns):
        if c.kind == "bool":
            arrays.append(pa.array([bool(v) for v in values], pa.bool_()))
        elif c.kind == "int" and c.field_type in (FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_FIXED64):
            arrays.append(pa.array(values, pa.uint64()))
        else:
            arrays.append(pa.array(values, getattr(pa, c.arrow_type)()))
    table = pa.Table.from_arrays(arrays, names=_names(sink.layout, with_publish))
    return table.replace_schema_metadata({"seatrial.topic": sink.topic, "seatrial.schema": sink.schema})


_CSV_FORMAT = {
    "float": repr,  # shortest text that reads back to the same double (nan, inf too)
    "bool": lambda v: "true" if v else "false",
}


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise MissingDependencyError(None, "Parquet needs pyarrow: pip install 'seatrial[parquet]'") from None
    return pa, pq


# --------------------------------------------------------------------------- import


@dataclass
class _Source:
    """One table to import."""

    file: pathlib.Path
    topic: str
    message_class: Any
    channel_metadata: dict[str, str] = field(default_factory=dict)


def _read_rows(path: pathlib.Path, fmt: str) -> tuple[list[str], Iterator[tuple[int, list[Any]]]]:
    """(header, iterator of (row number, cells)); row 1 is the header."""
    if fmt == "csv":
        f = open(path, newline="", encoding="utf-8-sig", errors="surrogateescape")  # bad bytes caught per cell
        r = csv.reader(f)
        try:
            header = next(r)
        except StopIteration:
            f.close()
            raise TableError(str(path), "empty file (no header row)") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            f.close()
            raise TableError(str(path), f"row 1: not readable as CSV ({exc})") from None

        def rows():
            with f:
                try:
                    for row in r:
                        if not row or (len(row) == 1 and not row[0].strip()):
                            continue  # blank line
                        yield r.line_num, row
                except (csv.Error, UnicodeDecodeError) as exc:
                    raise TableError(str(path), f"row {r.line_num + 1}: not readable as CSV ({exc})") from None

        return [h.strip() for h in header], rows()
    _, pq = _pyarrow()
    try:
        table = pq.read_table(path)
    except Exception as exc:
        raise TableError(str(path), f"not a readable Parquet file ({str(exc).splitlines()[0][:120]})") from None
    header = list(table.column_names)
    columns = [table.column(i).to_pylist() for i in range(table.num_columns)]

    def prow():
        for i in range(table.num_rows):
            yield i + 2, [col[i] for col in columns]

    return header, prow()


def _messages_from_table(src: _Source, fmt: str) -> Iterator[tuple[int, int, int, Any]]:
    """(log_time_ns, order, publish_time_ns, message) for every row, checked."""
    lay = layout(src.message_class)
    name = str(src.file)
    header, rows = _read_rows(src.file, fmt)
    seen: set[str] = set()
    for h in header:
        if h in seen:
            raise TableError(name, f"row 1: column {h!r} appears twice")
        seen.add(h)
    allowed = {"time_ns", "log_time_ns", "publish_time_ns"} | set(lay.by_name)
    unknown = [h for h in header if h not in allowed]
    if unknown:
        raise TableError(name, f"row 1: unknown column {unknown[0]!r} for {lay.message} (see the README, Exported tables: columns)")
    required = ("time_ns",) + REQUIRED.get(lay.message, ())
    missing = [c for c in required if c not in seen]
    if missing:
        raise TableError(name, f"row 1: missing column {missing[0]!r} (a {lay.message} table needs {', '.join(required)})")
    index = {h: i for i, h in enumerate(header)}
    i_time, i_log, i_pub = index["time_ns"], index.get("log_time_ns"), index.get("publish_time_ns")
    present = [(lay.by_name[h], i, _parser(lay.by_name[h]), _setter(lay.by_name[h])) for h, i in index.items() if h in lay.by_name]
    absent = [c for c in lay.columns if c.name not in index and c.default not in (None, 0, 0.0, "", b"", False)]
    if lay.message == "seatrial.v1.Heading" and "has_rate_of_turn" not in index and "rate_of_turn_rad_s" in index:
        absent.append(Column("has_rate_of_turn", ("has_rate_of_turn",), "bool", FieldDescriptor.TYPE_BOOL, True))
    width = len(header)
    last_time = None
    for order, (rownum, cells) in enumerate(rows):
        if len(cells) != width:
            raise TableError(name, f"row {rownum}: {len(cells)} cells, the header has {width}")
        try:
            t = _parse_int(cells[i_time])
        except _CellError as exc:
            raise TableError(name, f"row {rownum}: column 'time_ns': {exc}") from None
        if last_time is not None and t < last_time:
            raise TableError(name, f"row {rownum}: time_ns goes backwards ({t} after {last_time}); rows must be sorted by time")
        last_time = t
        log_t = t if i_log is None else _time_cell(name, rownum, "log_time_ns", cells[i_log])
        pub_t = t if i_pub is None else _time_cell(name, rownum, "publish_time_ns", cells[i_pub])
        msg = src.message_class()
        if lay.has_time_field:
            msg.time_ns = t
        for c, i, parse, put in present:
            try:
                put(msg, parse(cells[i]))
            except _CellError as exc:
                raise TableError(name, f"row {rownum}: column {c.name!r}: {exc}") from None
            except (ValueError, TypeError, json_format.ParseError) as exc:
                raise TableError(name, f"row {rownum}: column {c.name!r}: {str(exc).splitlines()[0][:120]}") from None
        for c in absent:
            _set(msg, c, c.default)
        if order == 0:
            _check_epoch(name, rownum, t)
        yield log_t, order, pub_t, msg


#: 1973-03-03T09:46:40Z in ns: a sea trial's time_ns below this is in another unit or from another epoch
_EPOCH_NS_MIN = 10**17


def _check_epoch(name: str, rownum: int, t: int) -> None:
    """Refuse times that are not ns since the Unix epoch (seconds, ms or us; times from the logger's start)."""
    if t >= _EPOCH_NS_MIN:
        return
    import datetime as _dt

    when = _dt.datetime.fromtimestamp(t // 10**9, _dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    unit = next((u for lim, u in ((10**11, "seconds"), (10**14, "milliseconds"), (10**17, "microseconds"))
                 if 10**8 <= t < lim), None)
    guess = f"; it looks like {unit} since the epoch" if unit else ""
    raise TableError(name, f"row {rownum}: time_ns {t} is {when}{guess}: time_ns must be int nanoseconds "
                           "since the Unix epoch, UTC (README, Exported tables: columns)")


def _tagged(k: int, src: _Source, fmt: str):
    for log_t, order, pub_t, msg in _messages_from_table(src, fmt):
        yield log_t, k, order, pub_t, msg, src.topic


def _metadata_of(info: dict[str, Any], src_dir: pathlib.Path) -> dict[str, dict[str, Any]]:
    meta = info.get("metadata") or {}
    if not isinstance(meta, dict) or not all(isinstance(v, dict) for v in meta.values()):
        raise TableError(str(src_dir / DATASET_JSON), "'metadata' is not an object of records (name -> {key: value})")
    return meta


def _time_cell(name: str, rownum: int, column: str, value) -> int:
    try:
        return _parse_int(value)
    except _CellError as exc:
        raise TableError(name, f"row {rownum}: column {column!r}: {exc}") from None


def import_tables(in_dir: str | os.PathLike, output: str | os.PathLike, fmt: str = "csv") -> dict[str, int]:
    """Build a dataset from a folder of tables (as export writes them, or from another system).

    Without ``dataset.json`` the tables are matched to topics by name
    (``imu.csv`` -> ``/imu``, ``raw_gnss.csv`` -> ``/raw/gnss``) and a
    ``config.toml`` beside them is attached. Returns the message count per topic.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (use {' or '.join(FORMATS)})")
    if fmt == "parquet":
        _pyarrow()
    src_dir = pathlib.Path(in_dir)
    if not src_dir.exists():
        raise TableError(str(src_dir), "no such directory")
    if not src_dir.is_dir():
        raise TableError(str(src_dir), "not a directory")
    info: dict[str, Any] = {}
    info_path = src_dir / DATASET_JSON
    if info_path.exists():
        try:
            info = json.loads(info_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TableError(str(info_path), f"not valid JSON ({exc})") from None
        if not isinstance(info, dict):
            raise TableError(str(info_path), "not a JSON object")
    sources = _sources(src_dir, fmt, info)
    if not sources:
        raise TableError(str(src_dir), f"no .{fmt} tables to import")

    streams = [_tagged(k, src, fmt) for k, src in enumerate(sources)]
    mirror = not any(s.topic == LOCATION_TOPIC for s in sources)
    out_path = pathlib.Path(output)
    tmp = out_path.with_name(out_path.name + ".partial")
    try:
        with DatasetWriter(tmp, mirror_location=mirror) as w:
            meta = _metadata_of(info, src_dir)
            if DATASET_METADATA in meta:
                w.set_dataset_info(meta[DATASET_METADATA])
            for name, values in meta.items():
                if name != DATASET_METADATA:
                    w.add_metadata(name, values)  # the writer encodes the values
            for a in _attachments(src_dir, info):
                w.attach(a["name"], a["data"], a.get("media_type") or "application/octet-stream", int(a.get("log_time_ns") or 0))
            for src in sources:
                w.channel(src.topic, src.message_class, src.channel_metadata)
            for log_t, _, _, pub_t, msg, topic in heapq.merge(*streams, key=lambda e: (e[0], e[1], e[2])):
                w.write(topic, msg, log_time_ns=log_t, publish_time_ns=pub_t)
            counts = dict(w.counts)
        os.replace(tmp, out_path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return counts


def _inside(src_dir: pathlib.Path, name: Any, what: str) -> pathlib.Path:
    """A file named in dataset.json: a plain file name in the folder, never a path out of it
    (a stranger's dataset.json must not pull ~/.ssh/id_rsa into the dataset)."""
    if not isinstance(name, str) or not name or name != os.path.basename(name) or name in (".", "..") or "\\" in name:
        raise TableError(str(src_dir / DATASET_JSON), f"{what}: {name!r} is not a plain file name in the folder")
    return _no_link(src_dir / name)


def _no_link(path: pathlib.Path) -> pathlib.Path:
    if path.is_symlink():
        raise TableError(str(path), "is a symbolic link; import reads only plain files inside the folder")
    return path


def _sources(src_dir: pathlib.Path, fmt: str, info: dict[str, Any]) -> list[_Source]:
    out: list[_Source] = []
    listed = info.get("channels")
    if listed is not None and not isinstance(listed, list):
        raise TableError(str(src_dir / DATASET_JSON), "'channels' is not a list")
    if listed:
        for entry in listed:
            if not isinstance(entry, dict) or not isinstance(entry.get("topic"), str):
                raise TableError(str(src_dir / DATASET_JSON), "a channel entry has no topic")
            if entry.get("mirror_of") or not entry.get("file"):
                continue
            file = _inside(src_dir, entry["file"], f"channel {entry['topic']}")
            meta = entry.get("metadata") or {}
            if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
                raise TableError(str(src_dir / DATASET_JSON), f"channel {entry['topic']}: metadata is not an object of strings")
            if not file.exists():
                raise TableError(str(file), f"no such file (listed in {DATASET_JSON})")
            if file.suffix != f".{fmt}":
                raise TableError(str(file), f"is not a .{fmt} table (import it with `seatrial import {file.suffix.lstrip('.')} DIR`)")
            cls = _message_class(entry, src_dir)
            out.append(_Source(file, entry["topic"], cls, dict(entry.get("metadata") or {})))
        return out
    for file in sorted(src_dir.glob(f"*.{fmt}")):
        _no_link(file)
        topic = topic_for_stem(file.stem)
        if topic is None:
            known = ", ".join(sorted(f"{file_stem(t)}.{fmt}" for t in TOPICS if t != LOCATION_TOPIC))
            raise TableError(str(file), f"unknown stream (expected one of {known}, raw_<device>.{fmt}, or a {DATASET_JSON} listing it)")
        out.append(_Source(file, topic, message_type_for_topic(topic)))
    return out


def _message_class(entry: dict[str, Any], src_dir: pathlib.Path):
    name = entry.get("schema") or ""
    cls = MESSAGE_TYPES.get(name)
    if cls is not None:
        return cls
    if not name:
        cls = message_type_for_topic(entry["topic"])
        if cls is None:
            raise TableError(str(src_dir / DATASET_JSON), f"channel {entry['topic']} has no schema")
        return cls
    data = entry.get("schema_b64")
    if not data:
        raise TableError(str(src_dir / DATASET_JSON), f"schema {name!r} of {entry['topic']} is not in the contract and has no schema_b64")
    from google.protobuf import descriptor_pool, message_factory
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    try:
        fds = FileDescriptorSet()
        fds.ParseFromString(base64.b64decode(data))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    except Exception:
        raise TableError(str(src_dir / DATASET_JSON), f"schema_b64 of {entry['topic']} is not a protobuf descriptor set of {name}") from None


def _attachments(src_dir: pathlib.Path, info: dict[str, Any]) -> Iterable[dict[str, Any]]:
    listed = info.get("attachments")
    if listed is None:
        cfg = src_dir / "config.toml"
        if cfg.exists() or cfg.is_symlink():
            _no_link(cfg)
            yield {"name": "config.toml", "data": cfg.read_bytes(), "media_type": "application/toml"}
        return
    if not isinstance(listed, list):
        raise TableError(str(src_dir / DATASET_JSON), "'attachments' is not a list")
    for a in listed:
        if not isinstance(a, dict) or not isinstance(a.get("name"), str):
            raise TableError(str(src_dir / DATASET_JSON), "an attachment entry has no name")
        file = _inside(src_dir, a.get("file"), f"attachment {a['name']!r}")
        if not file.is_file():
            raise TableError(str(src_dir / DATASET_JSON), f"attachment {a.get('name')!r}: file {a.get('file')!r} is missing")
        yield {**a, "data": file.read_bytes()}


__all__ = [
    "Column", "FORMATS", "Layout", "MissingDependencyError", "TableError", "export_dataset", "file_stem",
    "import_tables", "layout", "message_row", "topic_for_stem",
]
