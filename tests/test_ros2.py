"""ROS 2 bags: ``export --format ros2`` writes standard messages that rosbags
reads back with the same counts and values; ``import ros2`` reads them back,
and reads bags that rosbags itself writes (MCAP and SQLite) with a topic map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rosbags.highlevel import AnyReader  # the test extra installs rosbags
from rosbags.rosbag2 import StoragePlugin, Writer

from schemas import ros2
from schemas.dataset import DatasetReader
from seatrial.cli import main
from tests._dataset_samples import T0_NS, write_sample


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    path = tmp_path_factory.mktemp("ros2") / "t.mcap"
    write_sample(path, seconds=5.0)
    return path


def _ours(path):
    out = {}
    for topic, msg, raw in DatasetReader(path).decoded():
        out.setdefault(topic, []).append((raw.log_time, msg))
    return out


def _bag(path):
    store = ros2._rosbags()
    out = {}
    with AnyReader([path], default_typestore=store) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        for c, t, data in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(data, c.msgtype)))
    return types, out


@pytest.mark.parametrize("name", ["out.mcap", "out_bag"])
def test_export_rosbags_reads_same_counts_and_values(trial, tmp_path, name):
    out = tmp_path / name
    assert main(["export", str(trial), "--format", "ros2", "-o", str(out)]) == 0
    ours = _ours(trial)
    types, bag = _bag(out)
    assert types == {"/imu/data": "sensor_msgs/msg/Imu", "/gnss/fix": "sensor_msgs/msg/NavSatFix",
                     "/gnss/vel": "geometry_msgs/msg/TwistStamped", "/dvl/twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
                     "/heading": "geometry_msgs/msg/QuaternionStamped", "/attitude": "geometry_msgs/msg/QuaternionStamped",
                     "/nmea/gnss": "nmea_msgs/msg/Sentence"}
    for ours_t, ros_t in [("/imu", "/imu/data"), ("/gnss/fix", "/gnss/fix"), ("/gnss/velocity", "/gnss/vel"),
                          ("/dvl", "/dvl/twist"), ("/heading", "/heading"), ("/attitude/reference", "/attitude")]:
        assert len(bag[ros_t]) == len(ours[ours_t]) > 0, ros_t
        for (lt, m), (bt, r) in zip(ours[ours_t], bag[ros_t]):
            assert bt == lt and r.header.stamp.sec * 10**9 + r.header.stamp.nanosec == m.time_ns
    for (_, m), (_, r) in zip(ours["/imu"], bag["/imu/data"]):  # FRD -> FLU, exactly
        w, f = m.angular_velocity_b, m.specific_force_b
        assert (r.angular_velocity.x, r.angular_velocity.y, r.angular_velocity.z) == (w.x, -w.y, -w.z)
        assert (r.linear_acceleration.x, r.linear_acceleration.y, r.linear_acceleration.z) == (f.x, -f.y, -f.z)
        assert r.orientation_covariance[0] == -1
    assert bag["/imu/data"][0][1].linear_acceleration.z > 9  # ROS: +g on z at rest
    for (_, m), (_, r) in zip(ours["/gnss/fix"], bag["/gnss/fix"]):
        assert (r.latitude, r.longitude, r.altitude) == (m.latitude_deg, m.longitude_deg, m.height_m)
        assert r.position_covariance[0] == m.sd_east_m ** 2 and r.position_covariance[4] == m.sd_north_m ** 2
    for (_, m), (_, r) in zip(ours["/heading"], bag["/heading"]):  # ENU yaw = pi/2 - heading
        q = r.quaternion
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2))
        assert abs(math.remainder(yaw - (math.pi / 2 - m.heading_rad), 2 * math.pi)) < 1e-12
    for (_, m), (_, r) in zip(ours["/dvl"], bag["/dvl/twist"]):
        v = m.bottom_velocity_d
        lin = r.twist.twist.linear
        assert (lin.x, lin.y, lin.z) == (v.x, -v.y, -v.z) and (r.twist.covariance[0] < 0) == (not m.bottom_lock)
    sentences = [r.sentence for _, r in bag["/nmea/gnss"]]
    assert sentences == ["$GPZDA,221320.00,14,11,2023,00,00*6A"] * len(ours["/raw/gnss"])


def test_export_import_round_trip(trial, tmp_path):
    bag = tmp_path / "out.mcap"
    back = tmp_path / "back.mcap"
    assert main(["export", str(trial), "--format", "ros2", "-o", str(bag)]) == 0
    assert main(["import", "ros2", str(bag), "-o", str(back)]) == 0
    a, b = _ours(trial), _ours(back)
    for topic in ("/imu", "/gnss/fix", "/gnss/velocity", "/dvl", "/heading", "/attitude/reference"):
        assert [t for t, _ in b[topic]] == [t for t, _ in a[topic]], topic
    for (_, m), (_, n) in zip(a["/imu"], b["/imu"]):
        assert n.angular_velocity_b == m.angular_velocity_b and n.specific_force_b == m.specific_force_b
        assert n.time_ns == m.time_ns and n.frame_id == m.frame_id
    for (_, m), (_, n) in zip(a["/gnss/fix"], b["/gnss/fix"]):
        assert (n.latitude_deg, n.longitude_deg, n.height_m) == (m.latitude_deg, m.longitude_deg, m.height_m)
        assert n.sd_north_m == pytest.approx(m.sd_north_m, rel=1e-15) and n.quality == m.quality
    for (_, m), (_, n) in zip(a["/gnss/velocity"], b["/gnss/velocity"]):
        assert n.v_n == m.v_n
    for (_, m), (_, n) in zip(a["/dvl"], b["/dvl"]):
        assert n.bottom_velocity_d == m.bottom_velocity_d and n.bottom_lock == m.bottom_lock
    for (_, m), (_, n) in zip(a["/heading"], b["/heading"]):
        assert abs(math.remainder(n.heading_rad - m.heading_rad, 2 * math.pi)) < 1e-12
    for (_, m), (_, n) in zip(a["/attitude/reference"], b["/attitude/reference"]):
        assert n.roll_rad == pytest.approx(m.roll_rad, abs=1e-12) and n.pitch_rad == pytest.approx(m.pitch_rad, abs=1e-12)
    assert [n.data for _, n in b["/raw/gnss"]] == [b"$GPZDA,221320.00,14,11,2023,00,00*6A\r\n"] * len(a["/raw/gnss"])


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_import_a_bag_rosbags_wrote(tmp_path, storage, capsys):
    store = ros2._rosbags()
    T = store.types
    bag = tmp_path / "ins_bag"
    rng = np.random.default_rng(3)
    gyro = rng.normal(0, 0.01, (20, 3))
    lat = 35.5 + rng.normal(0, 1e-4, 20)

    def header(i):
        t = T0_NS + i * 10_000_000
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="ins")

    V3 = T["geometry_msgs/msg/Vector3"]
    with Writer(bag, version=9, storage_plugin=storage) as w:
        ci = w.add_connection("/ins/imu", "sensor_msgs/msg/Imu", typestore=store)
        cf = w.add_connection("/ins/fix", "sensor_msgs/msg/NavSatFix", typestore=store)
        cn = w.add_connection("/ins/nmea", "nmea_msgs/msg/Sentence", typestore=store)
        for i in range(20):
            t = T0_NS + i * 10_000_000
            imu = T["sensor_msgs/msg/Imu"](
                header=header(i), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9), angular_velocity=V3(x=gyro[i, 0], y=gyro[i, 1], z=gyro[i, 2]),
                angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.1, y=0.0, z=9.8),
                linear_acceleration_covariance=np.zeros(9))
            w.write(ci, t + 1000, store.serialize_cdr(imu, "sensor_msgs/msg/Imu"))
            fix = T["sensor_msgs/msg/NavSatFix"](
                header=header(i), status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1), latitude=float(lat[i]),
                longitude=139.8, altitude=40.0, position_covariance=np.zeros(9), position_covariance_type=0)
            w.write(cf, t + 2000, store.serialize_cdr(fix, "sensor_msgs/msg/NavSatFix"))
            s = T["nmea_msgs/msg/Sentence"](header=header(i), sentence=f"$HEHDT,{i}.0,T*00")
            w.write(cn, t + 3000, store.serialize_cdr(s, "nmea_msgs/msg/Sentence"))
    out = tmp_path / "trial.mcap"
    # the IMU and fix types are unique in this bag, so they are found by type; the NMEA topic by its type too
    assert main(["import", "ros2", str(bag), "-o", str(out), "--topic", "/ins/nmea=/raw/gyrocompass"]) == 0
    got = _ours(out)
    assert len(got["/imu"]) == len(got["/gnss/fix"]) == len(got["/raw/gyrocompass"]) == 20
    for i, (t, m) in enumerate(got["/imu"]):
        assert t == T0_NS + i * 10_000_000 + 1000 and m.time_ns == T0_NS + i * 10_000_000
        assert (m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z) == (gyro[i, 0], -gyro[i, 1], -gyro[i, 2])
        assert m.specific_force_b.z == -9.8
    assert [m.latitude_deg for _, m in got["/gnss/fix"]] == lat.tolist()
    assert math.isnan(got["/gnss/fix"][0][1].sd_north_m)  # covariance unknown
    assert got["/raw/gyrocompass"][3][1].data == b"$HEHDT,3.0,T*00\r\n"
    info = DatasetReader(out).metadata()["seatrial.dataset"]
    assert '"/ins/imu": "/imu"' in info["source"]
    # bad mappings: one line each
    capsys.readouterr()
    assert main(["import", "ros2", str(bag), "-o", str(tmp_path / "x.mcap"), "--topic", "/ins/fix=/imu"]) == 1
    err = capsys.readouterr().err
    assert "/ins/fix carries sensor_msgs/msg/NavSatFix; /imu needs sensor_msgs/msg/Imu" in err and err.count("\n") == 1
    assert main(["import", "ros2", str(bag), "-o", str(tmp_path / "x.mcap"), "--topic", "/nope=/imu"]) == 1
    assert "no such topic in the bag" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_import_not_a_bag(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all")
    assert main(["import", "ros2", str(junk), "-o", str(tmp_path / "x.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and "not a ROS 2 bag" in err and err.count("\n") == 1


def test_without_rosbags_one_line(trial, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rosbags", None)  # as if not installed
    assert main(["export", str(trial), "--format", "ros2", "-o", str(tmp_path / "o.mcap")]) == 1
    assert capsys.readouterr().err == "seatrial: ROS 2 bags need rosbags: pip install 'seatrial[ros2]'\n"
    assert not (tmp_path / "o.mcap").exists()
