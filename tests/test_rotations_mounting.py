"""nav.rotations (one home for ZYX Euler angles) and nav.mounting (one reader, one default)."""

import numpy as np
import pytest

from nav.error_model import mm3
from nav.mounting import MountingError, device_mounting, missing, missing_warning
from nav.rotations import (dcm_to_euler_zyx, euler_zyx_to_dcm, euler_zyx_to_dcm_nb, euler_zyx_to_quat_wxyz,
                           quat_wxyz_to_dcm)


def _product(roll, pitch, yaw):
    """Rz Ry Rx as a matrix product (the former builder in nav.measurements.dvl)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return mm3(Rz, mm3(Ry, Rx))


def test_compiled_and_numpy_forms_agree_bit_for_bit_and_match_the_product():
    rng = np.random.default_rng(7)
    angles = rng.uniform(-np.pi, np.pi, (200, 3)) * np.array([1.0, 0.5, 1.0])
    batch = euler_zyx_to_dcm(angles[:, 0], angles[:, 1], angles[:, 2])
    for (r, p, y), C in zip(angles, batch):
        C_nb, dC = euler_zyx_to_dcm_nb(r, p, y)
        np.testing.assert_array_equal(C_nb, C)
        np.testing.assert_allclose(C, _product(r, p, y), rtol=0, atol=1e-15)
        h = 1e-6
        fd = (euler_zyx_to_dcm(r, p, y + h) - euler_zyx_to_dcm(r, p, y - h)) / (2 * h)
        np.testing.assert_allclose(dC, fd, atol=1e-9)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-14)
    # a yaw-only mounting (every simulated trial's DVL) is the same bits as the former product
    for y in rng.uniform(-np.pi, np.pi, 50):
        np.testing.assert_array_equal(euler_zyx_to_dcm_nb(0.0, 0.0, y)[0] + 0.0, _product(0.0, 0.0, y) + 0.0)


def test_round_trips_and_quaternions():
    rng = np.random.default_rng(8)
    n = 100
    roll, pitch, yaw = rng.uniform(-3, 3, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-3, 3, n)
    C = euler_zyx_to_dcm(roll, pitch, yaw)
    r2, p2, y2 = dcm_to_euler_zyx(C)
    np.testing.assert_allclose(np.c_[r2, p2, y2], np.c_[roll, pitch, yaw], atol=1e-9)
    q = euler_zyx_to_quat_wxyz(roll, pitch, yaw)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(quat_wxyz_to_dcm(q), C, atol=1e-14)
    # 2.6 deg to starboard in yaw: a ping along the DVL's x axis is 2.6 deg to starboard of the bow
    v_b = euler_zyx_to_dcm(0.0, 0.0, np.radians(2.6)) @ [1.0, 0.0, 0.0]
    assert np.degrees(np.arctan2(v_b[1], v_b[0])) == pytest.approx(2.6)


def test_explicit_zeros_are_a_mounting_and_absence_is_one_stated_default():
    zeros = {"dvl": {"lever_arm_m": [0, 0, 0], "misalignment_deg": [0, 0, 0]}}
    m = device_mounting(zeros, "dvl")
    assert m.given
    np.testing.assert_array_equal(m.lever_arm_b, 0.0)
    np.testing.assert_array_equal(m.C_b_device, np.eye(3))
    assert missing(zeros, ("dvl",)) == []
    assert missing_warning([]) is None
    absent = device_mounting({"gnss": {"lever_arm_m": [1, 0, -9]}}, "dvl")
    assert not absent.given and not absent.lever_arm_b.any() and not absent.misalignment_rad.any()
    gnss = device_mounting({"gnss": {"lever_arm_m": [1, 0, -9]}}, "gnss")
    assert gnss.given and list(gnss.lever_arm_b) == [1, 0, -9] and not gnss.misalignment_rad.any()
    assert missing({"gnss": {"lever_arm_m": [1, 0, -9]}}) == ["dvl"]
    text = missing_warning(["gnss", "dvl"])
    assert text.startswith("the dataset gives no mounting (lever arm, misalignment) for gnss and dvl")
    assert "assumed at the IMU" in text and "[0.0, 0.0, 0.0] deg" in text
    with pytest.raises(MountingError, match="three"):
        device_mounting({"dvl": {"lever_arm_m": [1, 2]}}, "dvl")
    with pytest.raises(MountingError, match="three"):
        device_mounting({"dvl": {"misalignment_deg": ["a", 0, 0]}}, "dvl")


def test_replay_warns_only_for_an_absent_mounting(capsys):
    from nav.dataset import Trial
    from seatrial.commands.replay import say_mounting

    zeros = {"lever_arm_m": [0.0, 0.0, 0.0], "misalignment_deg": [0.0, 0.0, 0.0]}
    say_mounting(Trial(streams={}, info={"mounting": {"gnss": zeros, "dvl": zeros}}))
    assert "mounting" not in capsys.readouterr().err
    say_mounting(Trial(streams={}, info={"mounting": {"gnss": zeros}}))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no mounting (lever arm, misalignment) for dvl: assumed at the IMU" in err


def test_recorder_writes_a_mounting_only_where_the_config_gives_one():
    from recorder.config import parse_config

    cfg = parse_config('[devices.a]\ntransport = "tcp"\nhost = "h"\nport = 1\n'
                       '[devices.b]\ntransport = "tcp"\nhost = "h"\nport = 2\n'
                       '[devices.b.mounting]\nlever_arm_m = [0, 0, 0]\n', None)
    mounting = cfg.dataset_info()["mounting"]
    assert "a" not in mounting
    assert mounting["b"] == {"lever_arm_m": [0.0, 0.0, 0.0], "misalignment_deg": [0.0, 0.0, 0.0]}
    assert device_mounting(mounting, "b").given and not device_mounting(mounting, "a").given
