"""The simulated sensors and motion have the configured statistics and geometry (tokyo-bay scenario)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sim
from nav import earth
from sim.motion import KNOT, plan_route


@pytest.fixture(scope="module")
def full(sim_result):
    """The whole 70-minute default trial, seed 1 (arrays only)."""
    return sim_result("tokyo-bay-clean", seed=1)


def _C_nb(q_wxyz):
    return Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]]).as_matrix()


def _at(result, group, times_ns):
    """Row indices of a group at the given times (they must exist)."""
    t = result.streams[group]["t_ns"]
    idx = np.searchsorted(t, times_ns)
    assert np.array_equal(t[idx], times_ns)
    return idx


# --------------------------------------------------------------------------- motion


def test_route_is_the_papers_trial(full):
    sc = full.scenario
    turns, _ = plan_route(sc["route"], full.duration_s)
    outage = sc.get("scenario.outage_start_s")
    assert full.duration_s == 4200.0 and outage == 600.0
    before = [t for t in turns if t.t0 < outage]
    after = [t for t in turns if t.t0 >= outage]
    assert len(before) >= 1 and all(t.t1 < outage - 60 for t in before)  # a straight minute before the outage
    assert len(after) == 7 and all(90 <= abs(np.rad2deg(t.angle)) <= 360 for t in after)
    tr = full.streams["truth"]
    lat, lon = np.rad2deg(tr["lat_rad"][0]), np.rad2deg(tr["lon_rad"][0])
    assert (lat, lon) == (pytest.approx(35.55), pytest.approx(139.80))
    t = full.t_rel("truth")
    settled = np.ones(len(t), dtype=bool)  # five speed time constants after any turn
    for x in turns:
        settled &= ~((t >= x.t0) & (t < x.t1 + 5 * sc.get("route.speed_time_constant_s")))
    stw = tr["speed_through_water_mps"][settled]
    assert stw == pytest.approx(9.0 * KNOT, rel=0.01)
    assert tr["speed_through_water_mps"].min() > 6.0 * KNOT  # it slows in the turns


def test_each_turn_changes_the_heading_by_its_angle(full):
    turns, _ = plan_route(full.scenario["route"], full.duration_s)
    t = full.t_rel("truth")
    yaw = np.unwrap(full.streams["truth"]["yaw_rad"])
    for tr in turns:
        i0, i1 = np.searchsorted(t, tr.t0 - 5), np.searchsorted(t, tr.t1 + 5)
        # average out the wave yaw over a few seconds on either side
        before, after = yaw[i0 - 50 : i0].mean(), yaw[i1 : i1 + 50].mean()
        assert np.rad2deg(after - before) == pytest.approx(np.rad2deg(tr.angle), abs=0.5)


def test_sideslip_reaches_7_degrees_in_a_180_degree_turn(full):
    turns, _ = plan_route(full.scenario["route"], full.duration_s)
    t = full.t_rel("truth")
    tr = full.streams["truth"]
    half = [x for x in turns if abs(abs(np.rad2deg(x.angle)) - 180) < 1]
    assert len(half) == 2
    for x in half:
        sel = (t >= x.t0) & (t <= x.t1 + 30)
        drift = np.rad2deg(np.abs(tr["drift_rad"][sel])).max()       # through the water
        slip = np.rad2deg(np.abs(tr["sideslip_rad"][sel])).max()      # over ground, current included
        assert drift == pytest.approx(7.0, abs=0.5)
        assert 4.0 < slip < 10.0
    # sign: turning to starboard, the ship moves to port of its bow
    x = half[1]
    sel = (t >= x.t0 + x.ramp) & (t <= x.t1 - x.ramp)
    assert np.sign(x.angle) == 1 and np.all(tr["drift_rad"][sel] < 0)


def test_sideslip_over_ground_without_current():
    r = sim.simulate("tokyo-bay-clean", 4, 150.0, overrides={
        "sea.current_speed_mps": 0.0, "sea.current_variation_mps": 0.0,
        "route.segments": [{"straight_s": 20.0}, {"turn_deg": 180.0}]})
    slip = np.rad2deg(np.abs(r.streams["truth"]["sideslip_rad"])).max()
    assert slip == pytest.approx(7.0, abs=0.5)


def test_waves_roll_pitch_heave(full):
    tr = full.streams["truth"]
    straight = np.abs(tr["yaw_rate_route_rad_s"]) < 1e-6
    roll = np.rad2deg(tr["roll_rad"][straight])
    pitch = np.rad2deg(tr["pitch_rad"][straight])
    heave = tr["height_m"][straight]
    assert 1.0 < roll.std() < 2.0 and 2.5 < np.abs(roll).max() < 3.5
    assert 0.3 < pitch.std() < 0.8
    assert 0.1 < heave.std() < 0.3
    # vertical velocity is the heave rate
    assert np.abs(tr["v_n"][:, 2]).max() > 0.2


# --------------------------------------------------------------------------- DVL


def test_dvl_error_statistics(full):
    d, e = full.streams["dvl"], full.streams["truth_dvl_error"]
    assert d["bottom_lock"].all()
    jump = np.linalg.norm(e["jump_d"], axis=1)
    assert 3 <= np.count_nonzero(np.diff((jump > 0).astype(int)) == 1) <= 40   # occasional: ~12 an hour
    assert jump.max() <= 0.8 + 1e-12 and jump[jump > 0].min() >= 0.25 - 1e-12
    clean = jump == 0
    err = e["velocity_error_d"][clean]
    for axis, sd in ((0, 0.11), (1, 0.11)):
        assert err[:, axis].std() == pytest.approx(sd, rel=0.10)
    # the error is noise + scale x velocity: the scale comes back by least squares
    v = e["v_d_true"][clean, 0]
    scale = np.linalg.lstsq(np.column_stack([v, np.ones_like(v)]), err[:, 0], rcond=None)[0][0]
    assert scale == pytest.approx(0.002, abs=0.002)
    noise_only = err - 0.002 * e["v_d_true"][clean]
    assert noise_only[:, 0].std() == pytest.approx(0.11, rel=0.10)
    np.testing.assert_allclose(d["v_d"] - e["v_d_true"], e["velocity_error_d"], atol=1e-12)


def test_dvl_geometry_lever_arm_and_misalignment():
    """Ideal DVL = C_db C_bn (v_n + C_nb omega x r): computed here from /truth/pose alone."""
    r = sim.simulate("tokyo-bay-clean", 1, 400.0, ideal=True)
    d = r.streams["dvl"]
    tr = r.streams["truth"]
    idx = _at(r, "truth", d["t_ns"])
    C_nb = _C_nb(tr["q_nb_wxyz"][idx])
    lever = np.array(r.info["mounting"]["dvl"]["lever_arm_m"])
    mis = np.deg2rad(r.info["mounting"]["dvl"]["misalignment_deg"])
    C_bd = Rotation.from_euler("ZYX", mis[::-1]).as_matrix()
    v_b = np.einsum("nji,nj->ni", C_nb, tr["v_n"][idx]) + np.cross(tr["omega_nb_b"][idx], lever)
    v_d = v_b @ C_bd
    np.testing.assert_allclose(d["v_d"], v_d, atol=2e-5)
    # the 2.6-degree yaw shows as a rotation of the horizontal velocity on a straight leg
    straight = np.abs(tr["yaw_rate_route_rad_s"][idx]) < 1e-6
    ang = np.arctan2(d["v_d"][straight, 1], d["v_d"][straight, 0]) - np.arctan2(v_b[straight, 1], v_b[straight, 0])
    assert np.rad2deg(ang) == pytest.approx(-2.6, abs=1e-3)  # heave tilts v_b a little
    # water track: velocity through the water, i.e. over ground minus the current
    c_b = np.einsum("nji,nj->ni", C_nb, tr["current_n"][idx])
    np.testing.assert_allclose(d["water_v_d"], (v_b - c_b) @ C_bd, atol=2e-5)


def test_bottom_lock_is_lost_beyond_200_m():
    profile = [[0.0, 40.0], [100.0, 40.0], [150.0, 260.0], [250.0, 260.0], [300.0, 40.0]]
    r = sim.simulate("tokyo-bay-clean", 1, 400.0, overrides={"sea.depth_profile": profile})
    d = r.streams["dvl"]
    t = r.t_rel("dvl")
    below = np.interp(t, *np.array(profile).T) - r.scenario.get("vessel.draft_m")
    np.testing.assert_array_equal(d["bottom_lock"], below <= 200.0)
    assert (~d["bottom_lock"]).sum() > 100 and d["bottom_lock"][:100].all() and d["bottom_lock"][-50:].all()
    assert np.isnan(d["v_d"][~d["bottom_lock"]]).all() and np.isfinite(d["v_d"][d["bottom_lock"]]).all()
    assert np.isnan(d["depth_m"][~d["bottom_lock"]]).all()
    assert d["water_lock"].all() and np.isfinite(d["water_v_d"]).all()
    assert (r.streams["truth"]["water_depth_m"].max()) == pytest.approx(257.0)


# --------------------------------------------------------------------------- GNSS, gyrocompass, FOG, depth


def test_gnss_is_rtk_grade_at_the_antenna(full):
    e = full.streams["truth_gnss_error"]
    horiz = np.hypot(e["position_error_n"][:, 0], e["position_error_n"][:, 1])
    assert horiz.max() < 0.1 and np.abs(e["position_error_n"][:, 2]).max() < 0.15
    assert np.sqrt(np.mean(e["velocity_error_n"][:, :2] ** 2)) == pytest.approx(0.008, rel=0.1)  # ~1 cm/s
    # reported fix = true antenna position (IMU + C_nb lever arm) + error, from truth alone
    fix = full.streams["gnss_fix"]
    idx = _at(full, "truth", fix["t_ns"][::5])
    tr = full.streams["truth"]
    lever = np.array(full.info["mounting"]["gnss"]["lever_arm_m"])
    d_n = np.einsum("nij,j->ni", _C_nb(tr["q_nb_wxyz"][idx]), lever) + e["position_error_n"][::5]
    R_N, R_E = earth.radii(tr["lat_rad"][idx])
    north = (fix["lat_rad"][::5] - tr["lat_rad"][idx]) * (R_N + tr["height_m"][idx])
    east = (fix["lon_rad"][::5] - tr["lon_rad"][idx]) * (R_E + tr["height_m"][idx]) * np.cos(tr["lat_rad"][idx])
    np.testing.assert_allclose(north, d_n[:, 0], atol=1e-3)
    np.testing.assert_allclose(east, d_n[:, 1], atol=1e-3)
    np.testing.assert_allclose(fix["height_m"][::5] - tr["height_m"][idx], -d_n[:, 2], atol=1e-6)
    assert (fix["quality"] == 4).all() and (fix["satellites"] >= 13).all()


def test_gyrocompass_error(full):
    h, e = full.streams["heading"], full.streams["truth_heading_error"]["heading_error_rad"]
    err = np.rad2deg(e)
    settle = full.scenario.get("gyrocompass.settle_point_error_deg")
    assert abs(settle) <= 0.3 and abs(err.mean()) < 0.3
    assert err.mean() == pytest.approx(settle, abs=0.12)
    assert np.sqrt(np.mean((err - err.mean()) ** 2)) == pytest.approx(0.1, rel=0.35)
    idx = _at(full, "truth", h["t_ns"])
    true = full.streams["truth"]["yaw_rad"][idx]
    np.testing.assert_allclose(np.angle(np.exp(1j * (h["heading_rad"] - true - e))), 0.0, atol=1e-9)
    # rate of turn follows the yaw rate
    rot_err = np.rad2deg(h["rot_rad_s"] - full.motion.euler(full.t_rel("heading"), 1)[2]) * 60.0
    assert rot_err.std() == pytest.approx(0.3, rel=0.1)


def test_fog_within_0_15_degrees(full):
    e = full.streams["truth_attitude_error"]
    for key in ("roll_error_rad", "pitch_error_rad"):
        assert np.rad2deg(np.abs(e[key])).max() < 0.15
    a = full.streams["attitude_ref"]
    idx = _at(full, "truth", a["t_ns"])
    np.testing.assert_allclose(a["roll_rad"] - full.streams["truth"]["roll_rad"][idx], e["roll_error_rad"], atol=1e-12)


def test_depth(full):
    d = full.streams["depth"]
    want = full.motion.sea_depth(full.t_rel("depth")) - full.scenario.get("vessel.draft_m")
    assert (d["depth_m"] - want).std() == pytest.approx(0.1, rel=0.1)
    assert (d["offset_m"] == 3.0).all()


# --------------------------------------------------------------------------- reproducibility


def _assert_same(a, b, n=None):
    assert a.streams.keys() == b.streams.keys()
    for g in a.streams:
        for c, v in a.streams[g].items():
            w = b.streams[g][c]
            if n is not None:
                w = w[np.searchsorted(b.streams[g]["t_ns"], a.streams[g]["t_ns"][-1], "right") - len(v) :][: len(v)]
            np.testing.assert_array_equal(v, w, err_msg=f"{g}.{c}")


def test_same_seed_same_trial_and_a_short_trial_is_a_prefix():
    a = sim.simulate("tokyo-bay-clean", 7, 200.0)
    b = sim.simulate("tokyo-bay-clean", 7, 200.0)
    _assert_same(a, b)
    c = sim.simulate("tokyo-bay-clean", 8, 200.0)
    assert not np.array_equal(a.streams["imu"]["omega_ib_b"], c.streams["imu"]["omega_ib_b"])
    assert not np.array_equal(a.streams["dvl"]["v_d"], c.streams["dvl"]["v_d"])
    long = sim.simulate("tokyo-bay-clean", 7, 300.0)
    for g, s in a.streams.items():
        n = len(s["t_ns"])
        for col, v in s.items():
            np.testing.assert_allclose(v, long.streams[g][col][:n], rtol=1e-9, atol=1e-12, err_msg=f"{g}.{col}")


def test_ideal_zeroes_every_error():
    r = sim.simulate("tokyo-bay-clean", 1, 120.0, ideal=True)
    for group, cols in (("truth_imu_error", ("gyro_bias_b", "accel_bias_b")),
                        ("truth_dvl_error", ("velocity_error_d", "jump_d", "scale_error")),
                        ("truth_gnss_error", ("position_error_n", "velocity_error_n")),
                        ("truth_heading_error", ("heading_error_rad",)),
                        ("truth_attitude_error", ("roll_error_rad", "pitch_error_rad"))):
        for c in cols:
            assert not np.any(r.streams[group][c]), f"{group}.{c}"
    np.testing.assert_array_equal(r.streams["imu"]["omega_ib_b"], r.imu_truth["omega_ib_b"])
    assert r.info["ideal"] is True


def test_segment_speed_changes_and_small_turns():
    r = sim.simulate("tokyo-bay-clean", 1, 400.0, overrides={
        "route.segments": [{"straight_s": 10.0}, {"turn_deg": -10.0}, {"straight_s": 50.0, "speed_kn": 5.0}]})
    tr = r.streams["truth"]
    t = r.t_rel("truth")
    assert tr["speed_through_water_mps"][t > 300] == pytest.approx(5.0 * KNOT, rel=1e-3)
    yaw = np.unwrap(tr["yaw_rad"])
    change = yaw[(t > 60) & (t < 90)].mean() - yaw[t < 8].mean()
    assert np.rad2deg(change) == pytest.approx(-10.0, abs=0.3)  # wave yaw averaged out
    (turn,) = plan_route(r.scenario["route"])[0]
    assert turn.hold == 0.0 and abs(turn.rate) < np.deg2rad(2.5)  # too small to reach full rate


def test_accel_truth_bias_is_what_a_bias_state_estimates():
    """The accelerometers' truth bias holds their scale factor and axis errors on the sensed specific force
    (on a level ship a constant no bias state can tell from a bias); the gyros' leaves them out."""
    base = sim.simulate("tokyo-bay-clean", 1, 60.0)
    r = sim.simulate("tokyo-bay-clean", 1, 60.0, overrides={"imu.accel.scale_factor_ppm": [0.0, 0.0, 1500.0],
                                                              "imu.gyro.scale_factor_ppm": [0.0, 0.0, 3000.0]})
    t, b = r.imu_truth, base.imu_truth
    f = t["f_ib_b"]
    np.testing.assert_allclose(t["accel_bias_b"], r.streams["imu"]["f_ib_b"] - t["accel_white_b"] - f, atol=1e-12)
    np.testing.assert_allclose(t["accel_bias_b"][:, 2] - b["accel_bias_b"][:, 2], 1500e-6 * f[:, 2], atol=1e-12)
    assert np.mean(t["accel_bias_b"][:, 2] - b["accel_bias_b"][:, 2]) < -0.014  # gravity on the z axis
    np.testing.assert_array_equal(t["gyro_bias_b"], b["gyro_bias_b"])
