"""A simulated dataset states its IMU's noise (the paper's Table 1), and Method 2 takes its error model from it.

tokyo-bay's IMU is the paper's CSM-MG100 (Table 1: gyro bias instability
5.4-6.0 deg/h, accelerometer static bias up to 0.52 m/s^2). Before, the
simulator wrote that only as truth (``imu_error_model``, in SI) and Method 2
ran on its defaults (tokyo-bay-clean's IMU: 3-4 deg/h, a 0.05 m/s^2 turn-on
bias), so on tokyo-bay it believed a better IMU than it had: the outage
NEES of the 9 navigation states was 25, 47, 22 on seeds 1-3 (9 consistent,
27 the issue's bar), 31.8 mean over seeds 1-20. The dataset now states the
Allan figures (``imu_noise``: what `seatrial allan` or a datasheet gives;
not the scale factors and axis errors, which stay truth only), and Method 2
takes them as it takes any dataset's.
"""

from __future__ import annotations

import numpy as np
import pytest

import sim
from nav.method2.config import Method2Config, resolve_imu_noise
from nav.replay import replay


def test_the_simulated_dataset_states_its_imus_allan_figures_and_method2_uses_them():
    sc = sim.load_scenario("tokyo-bay")
    trial = sim.simulate("tokyo-bay", 1, duration_s=30.0).as_trial()
    table = trial.info["imu_noise"]
    g = sc.data["imu"]["gyro"]
    assert table["gyro"]["bias_instability_deg_h"] == pytest.approx(g["bias_instability_deg_h"])
    assert table["gyro"]["random_walk_deg_rth"] == pytest.approx(g["random_walk_deg_rth"])
    assert table["accel"]["static_bias_mps2"] == pytest.approx(sc.data["imu"]["accel"]["static_bias_mps2"])
    assert "scale_factor_ppm" not in table["gyro"] and "nonorthogonality_mrad" not in table["gyro"]
    cfg, used = resolve_imu_noise(Method2Config(), trial)
    assert used["source"] == "dataset metadata (imu_noise)"
    assert cfg.gyro_bias_instability_deg_h == pytest.approx(g["bias_instability_deg_h"])
    assert cfg.accel_static_bias_mps2 == pytest.approx(np.abs(sc.data["imu"]["accel"]["static_bias_mps2"]))
    # a configuration that sets a figure keeps it
    cfg, used = resolve_imu_noise(Method2Config(gyro_bias_instability_deg_h=(1.0, 1.0, 1.0)), trial)
    assert cfg.gyro_bias_instability_deg_h == (1.0, 1.0, 1.0) and "from the configuration" in used["source"]
    # a mapping's figure at the default's value is given too: a rate random walk of 0 stays 0 (a constant bias)
    rrw = sim.simulate("tokyo-bay-rrw", 1, duration_s=30.0).as_trial()
    cfg, _ = resolve_imu_noise(Method2Config.from_dict({"gyro_rate_random_walk_deg_h_rth": [0.0, 0.0, 0.0]}), rrw)
    assert cfg.gyro_rate_random_walk_deg_h_rth == (0.0, 0.0, 0.0)
    assert resolve_imu_noise(Method2Config(), rrw)[0].gyro_rate_random_walk_deg_h_rth == (3.0, 3.0, 30.0)
    # an ideal trial has no noise to state: the filter keeps its own
    assert "imu_noise" not in sim.simulate("tokyo-bay", 1, duration_s=30.0, ideal=True).info


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tokyo_bay_outage_nees_within_three_times_its_dof(seed):
    trial = sim.simulate("tokyo-bay", seed).as_trial()
    _, _, summary = replay(trial, "2")
    m = summary["methods"]["method2"]
    assert m["imu_noise"]["source"] == "dataset metadata (imu_noise)"
    assert m["nees_nav_mean_outage"] <= 27.0, m["nees_nav_mean_outage"]
