"""Method 2 on the bias-random-walk trial (sim/scenarios/tokyo-bay-rrw.toml, issue 10), 15 minutes of it.

The z gyro's bias wanders by a random walk (30 deg/h/sqrt(h)), with no
Gauss-Markov part. Given that rate random walk (the error model the
simulator states), Method 2 must be consistent over the outage (mean NEES of
the 9 navigation states within a factor of 3 of 9, at the truth's epochs)
and end closer than with a constant-bias model of the same IMU (the bias
states random constants), which is over-confident (its NEES is higher). Two
seeds; the full hour and the pyins comparison: bench/bench_pyins_rrw.py.
"""

from __future__ import annotations

import pytest

from nav import method2
from nav.evaluate import evaluate
from nav.method2.consistency import evaluate_consistency
from nav.replay import blind

SHORT_S = 1500.0
SEEDS = (1, 3)


def _imu_table(scenario, rate_random_walk: bool) -> dict:
    """The scenario's stated IMU model as ``seatrial allan``'s [imu] table; without its random walk: a constant bias."""
    g, a = scenario.data["imu"]["gyro"], scenario.data["imu"]["accel"]
    k = 1.0 if rate_random_walk else 0.0
    return {"gyro": {"random_walk_deg_rth": g["random_walk_deg_rth"], "bias_instability_deg_h": g["bias_instability_deg_h"],
                     "rate_random_walk_deg_h_rth": [k * x for x in g["rate_random_walk_deg_h_rth"]],
                     "static_bias_deg_s": [abs(x) for x in g["static_bias_deg_s"]]},
            "accel": {"random_walk_mps_rth": a["random_walk_mps_rth"], "bias_instability_mps2": a["bias_instability_mps2"],
                      "rate_random_walk_mps2_rth": [k * x for x in a["rate_random_walk_mps2_rth"]],
                      "static_bias_mps2": [abs(x) for x in a["static_bias_mps2"]]}}


@pytest.fixture(scope="module")
def runs(sim_result):
    out = {}
    for seed in SEEDS:
        r = sim_result("tokyo-bay-rrw", seed=seed, duration_s=SHORT_S)
        trial = r.as_trial()
        t_out = trial.outage_start_ns
        seen = blind(trial, t_out)
        for rrw in (True, False):
            cfg = method2.Method2Config.from_dict({"imu": _imu_table(r.scenario, rrw)})
            tr = method2.run(seen, t_out, cfg)
            m = evaluate(tr, trial, t_out)
            m.update(evaluate_consistency(tr, trial, t_out))
            out[seed, rrw] = m
    return out


def test_scenario_is_a_bias_random_walk(sim_result):
    sc = sim_result("tokyo-bay-rrw", seed=1, duration_s=60.0).scenario
    g = sc.data["imu"]["gyro"]
    assert g["rate_random_walk_deg_h_rth"][2] >= 10.0 and not any(g["bias_instability_deg_h"])
    assert sc.data["dvl"]["rate_hz"] == 1.0 and sc.data["dvl"]["noise_mps"][:2] == [0.11, 0.11]


@pytest.mark.parametrize("seed", SEEDS)
def test_rate_random_walk_model_is_consistent(runs, seed):
    nees = runs[seed, True]["nees_nav_mean_outage"]
    assert 9 / 3 <= nees <= 9 * 3, nees
    assert runs[seed, False]["nees_nav_mean_outage"] > nees


def test_rate_random_walk_model_beats_a_constant_bias(runs):
    final = {rrw: sum(runs[s, rrw]["final_horizontal_error_m"] for s in SEEDS) for rrw in (True, False)}
    assert final[True] < 0.6 * final[False], final
