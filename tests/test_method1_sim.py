"""Method 1 on the simulated tokyo-bay trial (the short one: GNSS leg + 15 min of outage).

The trial is taken in memory (``SimResult.as_trial``); the MCAP path is exercised end to end by
``tests/test_replay_runner.py::test_cli_json_and_table`` on the same trial.

The full 60-minute, seeds 1-5 figures come from ``bench/bench_method1.py --seeds 1-5``.
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import replay
from nav.earth import wrap_pi

DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def loaded(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    return sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S).as_trial()


@pytest.fixture(scope="module")
def runs(loaded):
    out = {}
    for name, cfg in {"default": {}, "no_slip": {"slip": False, "drift": "model"}, "dvl_drift": {"drift": "dvl"},
                      "speed_filter": {"velocity": "kf"}, "model": {"drift": "model"}}.items():
        _, traces, summary = replay.replay(loaded, "1", config={"method1": cfg})
        out[name] = (traces["method1"], summary)
    return out


def test_speed_filter_is_better_than_the_dvl_alone(runs):
    # the speed filter's speed (velocity="kf"); the default dead-reckons with the DVL's own velocity where the
    # GNSS leg says it holds the track better (here), whose speed is the DVL's
    m = runs["speed_filter"][1]["methods"]["method1"]
    assert m["reference"] == "truth"
    assert m["speed_error_sd_mps"] < 0.65 * m["dvl_speed_error_sd_mps"]   # 0.057 against 0.118 m/s (seed 1)
    assert 0.09 < m["dvl_speed_error_sd_mps"] < 0.14  # the DVL's own 0.11 m/s (plus jumps)


def test_horizontal_error_after_15_minutes(runs):
    m = runs["default"][1]["methods"]["method1"]
    assert 890 < m["outage_s"] <= 900
    # the paper's bar is 1 km after 60 min; a quarter of the way the drift must be well inside it
    # (seeds 1-5 over 60 min: bench/bench_method1.py, docs/nav.md)
    assert m["final_horizontal_error_m"] < 60.0    # 18 m (seed 1)
    assert m["max_horizontal_error_m"] < 60.0
    assert m["max_heading_error_deg"] < 1.2        # 0.77 deg


def test_initial_bias_and_heading_match_the_truth(runs, loaded):
    trace, summary = runs["default"]
    t0 = summary["outage_start_ns"]
    err = loaded.truth_imu_error
    true_bias = float(np.interp(t0, err.t_ns, err["gyro_bias_b"][:, 2]))
    assert abs(trace.summary["initial_bias_deg_s"] * DEG - true_bias) < 0.004 * DEG
    yaw = float(np.interp(t0, loaded.truth.t_ns, np.unwrap(loaded.truth["yaw_rad"])))
    assert abs(wrap_pi(trace.summary["initial_heading_deg"] * DEG - yaw)) < 0.5 * DEG
    assert trace.summary["dzupt_updates"] >= 5


def test_slip_model_follows_the_true_sideslip_and_straightens_the_course(runs, loaded):
    """The slip angle tracks the simulator's sideslip; with it the direction of motion is closer to the true course."""
    truth = loaded.truth
    course_true = np.unwrap(np.arctan2(truth["v_n"][:, 1], truth["v_n"][:, 0]))

    def course_rms(trace):
        c = trace["solution/course_rad"]
        e = wrap_pi(c.values - np.interp(c.t_ns, truth.t_ns, course_true))
        return float(np.sqrt(np.mean(e**2)))

    # the models everywhere (drift="model"): the default uses them only where the DVL has no bottom lock
    with_slip, without = runs["model"][0], runs["no_slip"][0]
    assert course_rms(with_slip) < 0.85 * course_rms(without)
    slip = with_slip["slip/slip_rad"]
    true_slip = np.interp(slip.t_ns, truth.t_ns, truth["sideslip_rad"])
    assert np.corrcoef(slip.values, true_slip)[0, 1] > 0.7
    assert 5.0 * DEG < np.max(np.abs(slip.values)) < 9.0 * DEG
    assert np.all(without["slip/slip_rad"].values == 0.0)


def test_slip_correction_moves_the_track_as_the_true_drift_moved_the_ship(runs, sim_result):
    """The slip model's displacement of the track matches the simulator's own drift through the water.

    D_true = sum of u [d(psi + beta_w) - d(psi)] dt over the outage (u speed through the water, beta_w the
    true drift angle, psi the true heading); D_model = the track with the slip correction less the track
    without it (same heading, speed and current in both runs, so sensor noise drops out).
    """
    from tests.conftest import SHORT_TRIAL_S

    sim = sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S)
    # the models everywhere (drift="model"): the default uses them only where the DVL has no bottom lock
    with_slip, without = runs["model"][0], runs["no_slip"][0]
    t0 = runs["default"][1]["outage_start_ns"]
    t_ns = with_slip["position/ned_m"].t_ns
    d_model = with_slip["position/ned_m"].values[-1] - without["position/ned_m"].values[-1]
    t = np.arange((t0 - sim.start_ns) * 1e-9, (int(t_ns[-1]) - sim.start_ns) * 1e-9, 0.1)
    _, _, yaw = sim.motion.euler(t)
    u, beta = sim.motion.speed_through_water(t), sim.motion.drift(t)
    d_true = 0.1 * np.sum(u[:, None] * (np.column_stack([np.cos(yaw + beta), np.sin(yaw + beta)])
                                         - np.column_stack([np.cos(yaw), np.sin(yaw)])), axis=0)
    assert np.hypot(*d_true) > 15.0                       # two turns (90 and 180 deg) of drift
    assert np.hypot(*(d_model - d_true)) < 0.1 * np.hypot(*d_true)   # 3 % on seed 1


def test_current_is_estimated_from_the_dvl(runs, loaded):
    trace, _summary = runs["default"]
    c = trace["current/current_n_mps"]
    truth = loaded.truth
    true_c = np.column_stack([np.interp(c.t_ns, truth.t_ns, truth["current_n"][:, i]) for i in range(2)])
    assert np.max(np.hypot(*(c.values - true_c).T)) < 0.05   # 0.2 m/s current
    assert any(e.kind == "current" for e in trace.events)


def test_measured_drift_variant_runs_and_is_accurate(runs):
    m = runs["dvl_drift"][1]["methods"]["method1"]
    assert m["final_horizontal_error_m"] < 100.0


def test_trace_holds_every_intermediate(runs):
    trace = runs["default"][0]
    for name in ("direction_kf/direction_rad", "direction_kf/covariance", "direction_kf/innovation", "direction_kf/gated",
                 "dzupt/bias_rad_s", "dzupt/window", "heading/bias_rad_s", "slip/slip_rad", "speed_kf/state",
                 "speed_kf/covariance", "speed_kf/sd", "dvl/innovation", "dvl/innovation_sd", "solution/lat_rad",
                 "solution/heading_rad", "solution/speed_mps", "position/ned_m", "error/horizontal_m",
                 "error/heading_rad", "error/speed_mps", "error/dvl_speed_mps", "temperature/change_c"):
        assert name in trace, name
        assert len(trace[name].t_ns) > 0, name
    kinds = {e.kind for e in trace.events}
    assert {"outage-start", "dzupt", "direction-kf"} <= kinds
    P = trace["speed_kf/covariance"].values
    assert np.all(P[:, 0] > 0)


def test_temperature_change_beyond_the_range_is_an_event(loaded):
    _, traces, _ = replay.replay(loaded, "1", config={"method1": {"temperature_range_c": 0.1}})
    events = [e for e in traces["method1"].events if e.kind == "temperature"]
    assert events and events[0].level == "warning"
    _, traces, _ = replay.replay(loaded, "1", config={"method1": {"temperature_range_c": 5.0}})
    assert not [e for e in traces["method1"].events if e.kind == "temperature"]
