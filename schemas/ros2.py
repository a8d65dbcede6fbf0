"""Datasets as ROS 2 bags and back: standard messages, CDR, via ``rosbags``.

    export_bag(dataset, out) -> dict[ros topic, count]      # MCAP bag (a file *.mcap, or a bag folder)
    import_bag(bag, out, topics=None) -> dict[topic, count]  # rosbag2 folder (MCAP or SQLite) or a lone .mcap

The mapping (one table, :data:`MAPPINGS`, both directions built from it):

====================  ==========================  ===============================================
seatrial              ROS 2 topic                 message
====================  ==========================  ===============================================
``/imu``              ``/imu/data``               ``sensor_msgs/msg/Imu``: angular_velocity,
                                                  linear_acceleration (specific force) in the IMU's
                                                  FLU frame (REP 103: x fwd, y left, z up; +9.8 on z
                                                  at rest); orientation unknown (covariance[0] = -1)
``/gnss/fix``         ``/gnss/fix``               ``sensor_msgs/msg/NavSatFix``; status from the fix
                                                  quality (none -1, SPS/PPS 0, DGPS/SBAS 1, RTK 2);
                                                  covariance (E, N, U) from the position sd
``/gnss/velocity``    ``/gnss/vel``               ``geometry_msgs/msg/TwistStamped``, ENU, m/s (as
                                                  nmea_navsat_driver's ``vel``)
``/dvl``              ``/dvl/twist``              ``geometry_msgs/msg/TwistWithCovarianceStamped``:
                                                  bottom-track velocity in the DVL's FLU frame;
                                                  no bottom lock: covariance[0] = -1
``/heading``          ``/heading``                ``geometry_msgs/msg/QuaternionStamped``: yaw in
                                                  ENU (REP 103, yaw = pi/2 - true heading), as
                                                  nmea_navsat_driver's ``heading`` topic
``/attitude/...``     ``/attitude``               ``geometry_msgs/msg/QuaternionStamped``: roll and
                                                  pitch of the FLU body in ENU (yaw 0 unless known)
``/raw/<device>``     ``/nmea/<device>``          ``nmea_msgs/msg/Sentence``: one per NMEA sentence
                                                  (``$``/``!`` to the line end, bytes before it
                                                  skipped), stamped with its receive time
====================  ==========================  ===============================================

Header stamps are the sensor's time of validity, the bag's timestamps the
receive (log) time. Frames: FRD -> FLU is (x, -y, -z), NED -> ENU is
(y, x, -z). Binary raw streams (PD0, Xsens) have no standard ROS message and
are left out, as is everything else not in the table (truth, diagnostics);
``export_bag`` reports what it left out.
"""

from __future__ import annotations

import math
import os
import pathlib
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas.messages import Attitude, Dvl, FixQuality, GnssFix, GnssVelocity, Heading, Imu, RawBytes

SENTENCE_MSG = "std_msgs/Header header\nstring sentence\n"
NAN = float("nan")


class Ros2Error(Exception):
    """A bag cannot be written or read as asked (rosbags missing, unknown topic, bad mapping)."""

    def __init__(self, path, message: str):
        super().__init__(f"{path}: {message}" if path else message)


def _rosbags():
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise Ros2Error(None, "ROS 2 bags need rosbags: pip install 'seatrial[ros2]'") from None
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(SENTENCE_MSG, "nmea_msgs/msg/Sentence"))
    return store


# --------------------------------------------------------------------------- frames and stamps


def _flu(v) -> tuple[float, float, float]:
    """FRD -> FLU (also FLU -> FRD)."""
    return v[0], -v[1], -v[2]


def _enu(v) -> tuple[float, float, float]:
    """NED -> ENU (also ENU -> NED)."""
    return v[1], v[0], -v[2]


def _q_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _euler_from_q(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _wrap(a: float) -> float:
    """An angle in [0, 2 pi)."""
    a = math.fmod(a, 2 * math.pi)
    return a + 2 * math.pi if a < 0 else a


def _frd_from_enu_attitude(roll_flu: float, pitch_flu: float, yaw_enu: float) -> tuple[float, float, float]:
    return roll_flu, -pitch_flu, math.pi / 2 - yaw_enu


class _Types:
    """rosbags message classes and a header builder, from one typestore."""

    def __init__(self, store):
        self.store = store
        t = store.types
        self.Header, self.Time = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
        self.Vector3, self.Quaternion = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]
        self.Twist, self.TwistWithCovariance = t["geometry_msgs/msg/Twist"], t["geometry_msgs/msg/TwistWithCovariance"]
        self.NavSatStatus = t["sensor_msgs/msg/NavSatStatus"]

    def header(self, t_ns: int, frame_id: str):
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self.Header(stamp=self.Time(sec=sec, nanosec=nsec), frame_id=frame_id)

    def v3(self, v):
        return self.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, wxyz):
        return self.Quaternion(w=wxyz[0], x=wxyz[1], y=wxyz[2], z=wxyz[3])


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _cov(n: int, diag=None, first: float | None = None) -> np.ndarray:
    c = np.zeros(n * n, dtype=np.float64)
    if diag is not None:
        for i, d in enumerate(diag):
            c[i * (n + 1)] = d
    if first is not None:
        c[0] = first
    return c


# --------------------------------------------------------------------------- the table


_NAVSAT_STATUS = {  # FixQuality -> NavSatStatus.status
    FixQuality.FIX_QUALITY_NONE: -1, FixQuality.FIX_QUALITY_SPS: 0, FixQuality.FIX_QUALITY_PPS: 0,
    FixQuality.FIX_QUALITY_DEAD_RECKONING: 0, FixQuality.FIX_QUALITY_DGPS: 1,
    FixQuality.FIX_QUALITY_RTK_FIXED: 2, FixQuality.FIX_QUALITY_RTK_FLOAT: 2,
}
_QUALITY = {-1: FixQuality.FIX_QUALITY_NONE, 0: FixQuality.FIX_QUALITY_SPS, 1: FixQuality.FIX_QUALITY_DGPS,
            2: FixQuality.FIX_QUALITY_RTK_FIXED}


def _imu_to(T: _Types, m: Imu):
    cls = T.store.types["sensor_msgs/msg/Imu"]
    w, f = m.angular_velocity_b, m.specific_force_b
    return cls(header=T.header(m.time_ns, m.frame_id or "imu"), orientation=T.quat((1.0, 0.0, 0.0, 0.0)),
               orientation_covariance=_cov(3, first=-1.0), angular_velocity=T.v3(_flu((w.x, w.y, w.z))),
               angular_velocity_covariance=_cov(3), linear_acceleration=T.v3(_flu((f.x, f.y, f.z))),
               linear_acceleration_covariance=_cov(3))


def _imu_from(r) -> Imu:
    m = Imu(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id)
    a, f = r.angular_velocity, r.linear_acceleration
    m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z = _flu((a.x, a.y, a.z))
    m.specific_force_b.x, m.specific_force_b.y, m.specific_force_b.z = _flu((f.x, f.y, f.z))
    return m


def _fix_to(T: _Types, m: GnssFix):
    cls = T.store.types["sensor_msgs/msg/NavSatFix"]
    status = T.NavSatStatus(status=_NAVSAT_STATUS.get(m.quality, 0), service=T.NavSatStatus.SERVICE_GPS)
    sd = (m.sd_east_m, m.sd_north_m, m.sd_down_m)
    known = all(s == s and s > 0 for s in sd)
    return cls(header=T.header(m.time_ns, m.frame_id or "gnss"), status=status, latitude=m.latitude_deg,
               longitude=m.longitude_deg, altitude=m.height_m,
               position_covariance=_cov(3, [s * s for s in sd]) if known else _cov(3),
               position_covariance_type=cls.COVARIANCE_TYPE_DIAGONAL_KNOWN if known else cls.COVARIANCE_TYPE_UNKNOWN)


def _fix_from(r) -> GnssFix:
    m = GnssFix(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id, latitude_deg=r.latitude,
                longitude_deg=r.longitude, height_m=r.altitude, quality=_QUALITY.get(int(r.status.status), 0))
    c = r.position_covariance
    if int(r.position_covariance_type) >= 2:
        m.sd_east_m, m.sd_north_m, m.sd_down_m = (math.sqrt(c[0]), math.sqrt(c[4]), math.sqrt(c[8]))
    else:
        m.sd_east_m = m.sd_north_m = m.sd_down_m = NAN
    return m


def _vel_to(T: _Types, m: GnssVelocity):
    cls = T.store.types["geometry_msgs/msg/TwistStamped"]
    v = m.v_n
    return cls(header=T.header(m.time_ns, m.frame_id or "gnss"),
               twist=T.Twist(linear=T.v3(_enu((v.x, v.y, v.z))), angular=T.v3((0.0, 0.0, 0.0))))


def _vel_from(r) -> GnssVelocity:
    v = _enu((r.twist.linear.x, r.twist.linear.y, r.twist.linear.z))
    m = GnssVelocity(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id, speed_mps=math.hypot(v[0], v[1]),
                     course_rad=_wrap(math.atan2(v[1], v[0])))
    m.v_n.x, m.v_n.y, m.v_n.z = v
    m.speed_sd_mps = NAN
    return m


def _dvl_to(T: _Types, m: Dvl):
    cls = T.store.types["geometry_msgs/msg/TwistWithCovarianceStamped"]
    v = m.bottom_velocity_d
    lin = _enu((v.x, v.y, v.z)) if m.velocity_frame == 2 else _flu((v.x, v.y, v.z))
    frame = "enu" if m.velocity_frame == 2 else (m.frame_id or "dvl")
    return cls(header=T.header(m.time_ns, frame),
               twist=T.TwistWithCovariance(twist=T.Twist(linear=T.v3(lin), angular=T.v3((0.0, 0.0, 0.0))),
                                           covariance=_cov(6, first=None if m.bottom_lock else -1.0)))


def _dvl_from(r) -> Dvl:
    lin = r.twist.twist.linear
    m = Dvl(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id, bottom_lock=bool(r.twist.covariance[0] >= 0),
            depth_m=NAN)
    if r.header.frame_id == "enu":
        m.velocity_frame = 2
        m.frame_id = ""
        v = _enu((lin.x, lin.y, lin.z))
    else:
        v = _flu((lin.x, lin.y, lin.z))
    m.bottom_velocity_d.x, m.bottom_velocity_d.y, m.bottom_velocity_d.z = v
    return m


def _heading_to(T: _Types, m: Heading):
    cls = T.store.types["geometry_msgs/msg/QuaternionStamped"]
    return cls(header=T.header(m.time_ns, m.frame_id or "gyrocompass"),
               quaternion=T.quat(_q_from_euler(0.0, 0.0, math.pi / 2 - m.heading_rad)))


def _heading_from(r) -> Heading:
    q = r.quaternion
    _, _, yaw = _euler_from_q(q.w, q.x, q.y, q.z)
    return Heading(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id, heading_rad=_wrap(math.pi / 2 - yaw), valid=True)


def _attitude_to(T: _Types, m: Attitude):
    cls = T.store.types["geometry_msgs/msg/QuaternionStamped"]
    yaw = math.pi / 2 - m.yaw_rad if m.has_yaw else 0.0
    return cls(header=T.header(m.time_ns, m.frame_id or "attitude"),
               quaternion=T.quat(_q_from_euler(m.roll_rad, -m.pitch_rad, yaw)))


def _attitude_from(r) -> Attitude:
    q = r.quaternion
    roll, pitch, yaw = _frd_from_enu_attitude(*_euler_from_q(q.w, q.x, q.y, q.z))
    return Attitude(time_ns=_stamp_ns(r.header), frame_id=r.header.frame_id, roll_rad=roll, pitch_rad=pitch)


@dataclass(frozen=True)
class Mapping:
    """One stream: our topic (a prefix for families), the ROS topic, the ROS type, and the two conversions."""

    topic: str
    ros_topic: str
    ros_type: str
    message_class: Any
    to_ros: Callable | None
    from_ros: Callable


MAPPINGS = (
    Mapping("/imu", "/imu/data", "sensor_msgs/msg/Imu", Imu, _imu_to, _imu_from),
    Mapping("/gnss/fix", "/gnss/fix", "sensor_msgs/msg/NavSatFix", GnssFix, _fix_to, _fix_from),
    Mapping("/gnss/velocity", "/gnss/vel", "geometry_msgs/msg/TwistStamped", GnssVelocity, _vel_to, _vel_from),
    Mapping("/dvl", "/dvl/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", Dvl, _dvl_to, _dvl_from),
    Mapping("/heading", "/heading", "geometry_msgs/msg/QuaternionStamped", Heading, _heading_to, _heading_from),
    Mapping("/attitude/reference", "/attitude", "geometry_msgs/msg/QuaternionStamped", Attitude, _attitude_to, _attitude_from),
    Mapping("/raw/", "/nmea/", "nmea_msgs/msg/Sentence", RawBytes, None, None),  # sentences: see below
)
_BY_TOPIC = {m.topic: m for m in MAPPINGS}
_BY_ROS_TOPIC = {m.ros_topic: m for m in MAPPINGS}
_NMEA_LINE = re.compile(rb"[$!][^\r\n]*")


def _sentences(buffer: bytearray, data: bytes) -> list[str]:
    """Complete NMEA sentences (``$``/``!`` to the line end) from a device's byte stream; the rest stays buffered."""
    buffer.extend(data)
    out = []
    while True:
        end = buffer.find(b"\n")
        if end < 0:
            if len(buffer) > 4096:  # no line end in sight: binary data, not NMEA
                del buffer[:]
            return out
        line = bytes(buffer[:end]).rstrip(b"\r")
        del buffer[: end + 1]
        m = _NMEA_LINE.search(line)  # from the first $ or !: garbage before a sentence is skipped
        if m and len(m.group(0)) > 1:
            try:
                out.append(m.group(0).decode("ascii"))
            except UnicodeDecodeError:
                pass


# --------------------------------------------------------------------------- export


def export_bag(dataset, out) -> dict[str, Any]:
    """Write the dataset's standard streams as a ROS 2 bag (MCAP storage, CDR).

    ``out`` ending in ``.mcap`` gets one MCAP file (profile ros2, ros2msg
    schemas), readable by ``ros2 bag``, Foxglove and rosbags; otherwise a
    rosbag2 folder (metadata.yaml and the MCAP file). Returns
    ``{"counts": {ros topic: n}, "left_out": {our topic: n}}``.
    """
    store = _rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer

    from schemas.dataset import DatasetReader

    T = _Types(store)
    out = pathlib.Path(out)
    single = out.suffix == ".mcap"
    if out.exists():
        raise Ros2Error(out, "exists (use --force to replace it)")
    work = pathlib.Path(tempfile.mkdtemp(dir=out.parent if out.parent.exists() else None, prefix=".ros2-"))
    bag_dir = work / (out.stem if single else out.name)
    counts: dict[str, int] = {}
    left_out: dict[str, int] = {}
    reader = DatasetReader(dataset)
    try:
        with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns: dict[str, Any] = {}
            buffers: dict[str, bytearray] = {}

            def conn(ros_topic, ros_type):
                if ros_topic not in conns:
                    conns[ros_topic] = writer.add_connection(ros_topic, ros_type, typestore=store)
                    counts[ros_topic] = 0
                return conns[ros_topic]

            for topic, msg, raw in reader.decoded():
                mapping = _BY_TOPIC.get(topic)
                if mapping is not None:
                    ros = mapping.to_ros(T, msg)
                    c = conn(mapping.ros_topic, mapping.ros_type)
                    writer.write(c, raw.log_time, store.serialize_cdr(ros, mapping.ros_type))
                    counts[mapping.ros_topic] += 1
                elif topic.startswith("/raw/"):
                    device = topic[len("/raw/"):]
                    sentences = _sentences(buffers.setdefault(device, bytearray()), msg.data)
                    if not sentences:
                        continue
                    ros_topic = "/nmea/" + re.sub(r"[^A-Za-z0-9_/]", "_", device)
                    c = conn(ros_topic, "nmea_msgs/msg/Sentence")
                    cls = store.types["nmea_msgs/msg/Sentence"]
                    for s in sentences:
                        data = store.serialize_cdr(cls(header=T.header(msg.time_ns or raw.log_time, device), sentence=s),
                                                   "nmea_msgs/msg/Sentence")
                        writer.write(c, raw.log_time, data)
                        counts[ros_topic] += 1
                elif topic != "/gnss/location":  # the fix's Foxglove mirror: /gnss/fix carries it
                    left_out[topic] = left_out.get(topic, 0) + 1
        if single:
            files = list(bag_dir.glob("*.mcap"))
            if len(files) != 1:
                raise Ros2Error(out, f"rosbags wrote {len(files)} MCAP files, expected one")
            os.replace(files[0], out)
        else:
            os.replace(bag_dir, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"counts": counts, "left_out": left_out}


# --------------------------------------------------------------------------- import


def default_topics(connections) -> dict[str, str]:
    """ROS topic -> our topic for the bag's connections that the table knows (by topic name, then by type)."""
    out: dict[str, str] = {}
    by_type: dict[str, list] = {}
    for c in connections:
        by_type.setdefault(c.msgtype, []).append(c.topic)
    for c in connections:
        m = _BY_ROS_TOPIC.get(c.topic)
        if m is not None and m.ros_type == c.msgtype:
            out[c.topic] = m.topic
        elif c.msgtype == "nmea_msgs/msg/Sentence":
            out[c.topic] = "/raw/" + (c.topic.rsplit("/", 1)[-1] or "nmea")
    taken = set(out.values())
    for m in MAPPINGS:
        if m.topic in taken or m.to_ros is None:
            continue
        candidates = [t for t in by_type.get(m.ros_type, []) if t not in out]
        # a type two of our streams share (QuaternionStamped) is matched by name only
        shared = sum(1 for x in MAPPINGS if x.ros_type == m.ros_type) > 1
        if len(candidates) == 1 and not shared:
            out[candidates[0]] = m.topic
            taken.add(m.topic)
    return out


def _mapping_for(topic: str) -> Mapping | None:
    if topic.startswith("/raw/"):
        return _BY_TOPIC["/raw/"]
    return _BY_TOPIC.get(topic)


def import_bag(bag, out, topics: dict[str, str] | None = None) -> dict[str, int]:
    """Build a seatrial dataset from a ROS 2 bag; returns {our topic: count}.

    ``topics`` maps ROS topics to ours (``{"/ins/imu": "/imu"}``), on top of
    :func:`default_topics`; a ROS topic mapped to ``""`` is left out. The
    output is written to ``out.partial`` and renamed when complete.
    """
    store = _rosbags()
    from rosbags.highlevel import AnyReader

    from schemas.dataset import DatasetWriter

    bag = pathlib.Path(bag)
    if not bag.exists():
        raise Ros2Error(bag, "no such file or folder")
    try:
        reader = AnyReader([bag], default_typestore=store)
        reader.open()
    except Exception as exc:
        raise Ros2Error(bag, f"not a ROS 2 bag rosbags can read ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    try:
        conns = list(reader.connections)
        names = {c.topic for c in conns}
        chosen = default_topics(conns)
        for ros_topic, ours in (topics or {}).items():
            if ros_topic not in names:
                raise Ros2Error(bag, f"--topic {ros_topic}: no such topic in the bag (topics: {', '.join(sorted(names))})")
            if ours and _mapping_for(ours) is None:
                known = ", ".join(m.topic + ("<device>" if m.topic.endswith("/") else "") for m in MAPPINGS)
                raise Ros2Error(bag, f"--topic {ros_topic}={ours}: not a stream seatrial imports (one of {known})")
            if ours:
                chosen[ros_topic] = ours
            else:
                chosen.pop(ros_topic, None)
        for ros_topic, ours in chosen.items():
            want = _mapping_for(ours).ros_type
            got = next(c.msgtype for c in conns if c.topic == ros_topic)
            if got != want:
                raise Ros2Error(bag, f"{ros_topic} carries {got}; {ours} needs {want}")
        if len(set(chosen.values())) != len(chosen):
            raise Ros2Error(bag, "two ROS topics map to the same stream: choose with --topic ROS_TOPIC=STREAM")
        if not chosen:
            raise Ros2Error(bag, f"no topic seatrial can import (topics: {', '.join(sorted(names))}); map one with --topic")
        out = pathlib.Path(out)
        partial = out.with_name(out.name + ".partial")
        selected = [c for c in conns if c.topic in chosen]
        seq: dict[str, int] = {}
        try:
            with DatasetWriter(partial) as w:
                w.set_dataset_info({"source": {"format": "ros2", "bag": bag.name,
                                               "topics": {t: chosen[t] for t in sorted(chosen)}}})
                for c, timestamp, data in reader.messages(connections=selected):
                    ours = chosen[c.topic]
                    ros = reader.deserialize(data, c.msgtype)
                    if ours.startswith("/raw/"):
                        n = seq.get(ours, 0)
                        seq[ours] = n + 1
                        text = (ros.sentence if ros.sentence.endswith("\n") else ros.sentence + "\r\n").encode("ascii", "replace")
                        msg = RawBytes(time_ns=timestamp, device=ours[len("/raw/"):], data=text, sequence=n)
                    else:
                        msg = _mapping_for(ours).from_ros(ros)
                    w.write(ours, msg, log_time_ns=timestamp, publish_time_ns=getattr(msg, "time_ns", 0) or timestamp)
                counts = dict(w.counts)
            os.replace(partial, out)
        except BaseException:
            try:
                os.unlink(partial)
            except OSError:
                pass
            raise
    finally:
        reader.close()
    return counts
