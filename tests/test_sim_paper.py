"""The paper's conditions (scenario tokyo-bay) and the clean trial kept as it was (tokyo-bay-clean).

Each new error source is checked for the statistics its key states, on a
trial where it is the only error (an ideal scenario with that one key set).
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

import sim
from sim import sensors
from sim.scenario import ScenarioError, load_scenario

DATA = pathlib.Path(__file__).parent / "data"
KNOT = 1852.0 / 3600.0


def _only(**overrides):
    """tokyo-bay-clean with every error off, then only the given ones on (dotted keys as _ keys: a__b -> a.b)."""
    return load_scenario("tokyo-bay-clean").ideal().with_overrides({k.replace("__", "."): v for k, v in overrides.items()})


def test_clean_trial_is_the_first_sessions_tokyo_bay():
    # tokyo-bay (seed 3, 120 s) as the first session simulated it, before the paper's conditions took its
    # name: integer columns to the bit, floating-point ones to 1e-9 of their scale (numpy's SIMD math
    # differs by a few ULP between CPUs; tests/data/make_tokyo_bay_clean_reference.py says how it was made)
    from tests.data.make_tokyo_bay_clean_reference import STEP, columns, describe

    want = json.loads((DATA / "tokyo-bay-clean-seed3-120s.reference.json").read_text())
    got = columns(sim.simulate("tokyo-bay-clean", seed=3, duration_s=120.0))
    assert set(want) <= set(got), sorted(set(want) - set(got))
    for key, ref in want.items():
        d = describe(got[key])
        assert d["shape"] == ref["shape"], key
        if "sha256" in ref:
            assert d["sha256"] == ref["sha256"], key
            continue
        assert d["nan"] == ref["nan"], key
        n = max(1, ref["shape"][0])
        scale = np.sqrt(np.asarray(ref["sumsq"]) / n) + 1e-300     # rms of each column
        for part in ("sum", "min", "max", "every"):
            if ref[part] is None:
                assert d[part] is None, (key, part)
                continue
            tol = 1e-9 * scale * (n if part == "sum" else 1)
            diff = np.abs(np.asarray(d[part], float) - np.asarray(ref[part], float))
            assert np.all(diff <= tol), (key, part, float(np.max(diff / tol)))
        np.testing.assert_allclose(d["sumsq"], ref["sumsq"], rtol=1e-8, atol=0, err_msg=key)
    assert STEP > 1


def test_tokyo_bay_has_table_1_exactly():
    m = sensors.imu_model_si(load_scenario("tokyo-bay")["imu"])
    g, a = m["gyro"], m["accel"]
    np.testing.assert_allclose(g["static_bias_rad_s"], [-7.825e-4, 3.234e-3, 2.202e-3], rtol=1e-12)
    np.testing.assert_allclose(g["noise_sd_rad_s"], [3.088e-4, 3.107e-4, 3.307e-4], rtol=1e-12)
    np.testing.assert_allclose(g["random_walk_rad_s_rthz"], [4.00e-5, 4.00e-5, 4.30e-5], rtol=1e-12)
    np.testing.assert_allclose(g["bias_instability_rad_s"], [2.63e-5, 2.90e-5, 2.67e-5], rtol=1e-12)
    # the accelerometer z static bias is the reading at rest, gravity included (-9.940 m/s^2 at 35.55 N)
    from nav.earth import gravity

    reading = np.array(a["static_bias_mps2"]) - np.array([0.0, 0.0, gravity(np.deg2rad(35.55), 0.0)])
    np.testing.assert_allclose(reading, [6.389e-2, 5.178e-1, -9.940], rtol=1e-9)
    np.testing.assert_allclose(a["noise_sd_mps2"], [9.326e-3, 1.005e-2, 9.255e-3], rtol=1e-12)
    np.testing.assert_allclose(a["random_walk_mps2_rthz"], [1.29e-3, 1.69e-3, 1.40e-3], rtol=1e-12)
    np.testing.assert_allclose(a["bias_instability_mps2"], [9.35e-4, 1.59e-3, 1.20e-3], rtol=1e-12)


def test_temperature_changes_about_one_degree():
    for seed in (1, 2):
        temp = sim.simulate("tokyo-bay", seed=seed).imu_truth["temperature_c"]
        assert 0.8 < temp.max() - temp.min() < 1.2  # "varied by only 1 deg" (section 2.1.1)


def test_noise_std_at_100hz_and_the_random_walk_are_both_kept():
    sc = _only(imu__gyro__random_walk_deg_rth=[0.1375098708313976] * 3,
               imu__gyro__noise_sd_deg_s=[0.017692936713639824] * 3)
    r = sim.simulate(sc, seed=4, duration_s=1200.0)
    w = r.imu_truth["gyro_white_b"]
    np.testing.assert_allclose(w.std(axis=0), 3.088e-4, rtol=0.02)   # the sample sd at 100 Hz
    # 1 s means: sd = N / sqrt(1 s), N = 4.0e-5 rad/s/sqrt(Hz) (unit gain at low frequency)
    means = w[: len(w) // 100 * 100].reshape(-1, 100, 3).mean(axis=1)
    np.testing.assert_allclose(means.std(axis=0), 4.0e-5, rtol=0.06)
    with pytest.raises(ValueError, match="cannot raise it"):
        load_scenario("tokyo-bay-clean").with_overrides({"imu.gyro.noise_sd_deg_s": [1.0, 0.0, 0.0]})


def test_scale_factor_and_non_orthogonality_are_recovered_from_a_turn():
    sc = _only(imu__gyro__scale_factor_ppm=[0.0, 0.0, 5000.0],
               imu__gyro__nonorthogonality_mrad=[0.0, 2.0, 0.0, -1.5, 0.0, 0.0])
    r = sim.simulate(sc, seed=1, duration_s=300.0)  # the first turn, 90 deg at 2.5 deg/s, is at 150-190 s
    true = r.imu_truth["omega_ib_b"]
    meas = r.streams["imu"]["omega_ib_b"]
    turn = np.abs(true[:, 2]) > np.deg2rad(1.0)
    assert turn.sum() > 2000
    # least squares of each axis on the three true rates: row i of M = I + diag(s) + N
    M = np.linalg.lstsq(true[turn], meas[turn], rcond=None)[0].T
    assert M[2, 2] - 1.0 == pytest.approx(5000e-6, abs=2e-6)
    assert M[0, 2] == pytest.approx(2.0e-3, abs=2e-6) and M[1, 2] == pytest.approx(-1.5e-3, abs=2e-6)


def test_mounting_misalignment_rotates_both_sensors():
    sc = _only(imu__mounting_misalignment_deg=[0.3, -0.4, 1.0])
    r = sim.simulate(sc, seed=1, duration_s=200.0)
    f_b, f_s = r.imu_truth["f_ib_b"], r.streams["imu"]["f_ib_b"]
    w_b, w_s = r.imu_truth["omega_ib_b"], r.streams["imu"]["omega_ib_b"]
    from sim.motion import rotation_from_deg

    C_bs = rotation_from_deg([0.3, -0.4, 1.0])
    np.testing.assert_allclose(f_s, f_b @ C_bs, atol=1e-12)
    np.testing.assert_allclose(w_s, w_b @ C_bs, atol=1e-15)
    # z sees gravity tilted by the mounting: the mean x, y specific force is g times the tilt
    assert abs(np.arctan2(f_s[:, 0].mean(), -f_s[:, 2].mean()) - np.arctan2(f_b[:, 0].mean(), -f_b[:, 2].mean())) \
        == pytest.approx(np.deg2rad(0.4), abs=2e-3)


def test_g_sensitivity_is_a_bias_per_g_of_specific_force():
    G = [0.03, 0.0, 0.0, 0.0, 0.03, 0.0, 0.01, 0.01, 0.02]  # deg/s per g
    r = sim.simulate(_only(imu__gyro__g_sensitivity_deg_s_per_g=G), seed=2, duration_s=200.0)
    err = r.streams["imu"]["omega_ib_b"] - r.imu_truth["omega_ib_b"]
    f = r.imu_truth["f_ib_b"]
    est = np.linalg.lstsq(f, err, rcond=None)[0].T  # rad/s per m/s^2
    np.testing.assert_allclose(est * 9.80665, np.deg2rad(np.reshape(G, (3, 3))), atol=1e-9)
    np.testing.assert_allclose(r.imu_truth["gyro_bias_b"], err, atol=1e-15)  # kept as truth bias


def test_bias_follows_the_temperature_wander():
    sc = _only(imu__temperature__wander_sd_c=0.3, imu__temperature__wander_tau_s=20.0,
               imu__gyro__temperature_coeff_deg_s_per_c=[0.0, 0.0, 0.004])
    r = sim.simulate(sc, seed=5, duration_s=1200.0)
    t = (r.imu_truth["t_ns"] - r.start_ns) * 1e-9
    tc = sc["imu"]["temperature"]
    curve = tc["final_c"] + (tc["initial_c"] - tc["final_c"]) * np.exp(-t / tc["time_constant_s"])
    wander = r.imu_truth["temperature_c"] - curve
    assert wander.std() == pytest.approx(0.3, rel=0.2)
    np.testing.assert_allclose(r.imu_truth["gyro_bias_b"][:, 2],
                               np.deg2rad(0.004) * (r.imu_truth["temperature_c"] - tc["reference_c"]), atol=1e-15)
    # off, it draws nothing: the same seed gives the clean curve
    r0 = sim.simulate(_only(), seed=5, duration_s=60.0)
    t0 = (r0.imu_truth["t_ns"] - r0.start_ns) * 1e-9
    np.testing.assert_allclose(r0.imu_truth["temperature_c"],
                               tc["final_c"] + (tc["initial_c"] - tc["final_c"]) * np.exp(-t0 / tc["time_constant_s"]),
                               rtol=0, atol=1e-12)


def test_bridge_display_quantizes_and_holds_readings():
    sc = load_scenario("tokyo-bay")
    r = sim.simulate(sc, seed=3, duration_s=1200.0)
    v = r.streams["dvl"]["v_d"]
    lock = r.streams["dvl"]["bottom_lock"]
    v = v[lock]
    step = sc.get("dvl.display.resolution_kn") * KNOT
    np.testing.assert_allclose(v[:, :2] / step, np.round(v[:, :2] / step), atol=1e-9)  # whole tenths of a knot
    assert np.all(v[:, 2] == 0.0)  # the display has no vertical speed
    shown = r.streams["truth_dvl_error"]["reading_time_s"]
    t = r.t_rel("dvl")
    age = t - shown
    lo, hi = sc.get("dvl.display.read_gap_s")
    assert age.min() >= 0.0 and age.max() <= hi + 1.0 + 1e-9   # a held reading is at most a gap (and a ping) old
    # a new reading every (lo + hi) / 2 s on average; each record holds the last one
    new = np.count_nonzero(np.diff(shown) > 0)
    assert new / (t[-1] - t[0]) == pytest.approx(2.0 / (lo + hi), rel=0.1)
    held = np.all(np.diff(r.streams["dvl"]["v_d"], axis=0) == 0.0, axis=1)
    assert held.mean() > 0.3
    # the 0.2 % scale error and the 2.6 deg misalignment
    assert sc.get("dvl.scale_error") == 0.002 and sc.get("dvl.misalignment_deg")[2] == 2.6


def test_display_settings_are_checked():
    with pytest.raises(ValueError, match="read_gap_s"):
        load_scenario("tokyo-bay").with_overrides({"dvl.display.read_gap_s": [3.0, 1.0]})
    with pytest.raises(ValueError, match="resolution_kn: must be positive"):
        load_scenario("tokyo-bay").with_overrides({"dvl.display.resolution_kn": 0.0})


def test_ideal_switches_every_new_error_off():
    sc = load_scenario("tokyo-bay").ideal()
    assert not sc.get("dvl.display.enabled") and sc.get("imu.mounting_misalignment_deg") == [0.0, 0.0, 0.0]
    r = sim.simulate(sc, seed=1, duration_s=30.0)
    np.testing.assert_array_equal(r.streams["imu"]["omega_ib_b"], r.imu_truth["omega_ib_b"])


def test_bad_scenario_noise_sd_is_a_scenario_error(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[imu.accel]\nnoise_sd_mps2 = [1.0, 0.0, 0.0]\n")
    with pytest.raises(ScenarioError, match="imu.accel.noise_sd_mps2"):
        load_scenario(f)
