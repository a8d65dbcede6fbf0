"""Method 1 uses its ship models (slip, crab, current) only where the GNSS leg supports them, and says so.

An AUV-like trial: the simulator's vessel without its sideslip physics (drift
gain 0.1 s instead of the ship's 2.8 s: 0.25 deg of slip at full rate instead
of 7). The slip model, scaled on the leg's turns to the ship's 7 deg, would
then turn the track the wrong way in every turn.
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import method1, replay


@pytest.fixture(scope="module")
def auv_like(sim_result):
    return sim_result("tokyo-bay-clean", 1, None, overrides={"route.drift_gain_s": 0.1}).as_trial()


@pytest.fixture(scope="module")
def auv_runs(auv_like):
    out = {}
    for drift in ("auto", "model"):
        _, traces, summary = replay.replay(auv_like, "1", config={"method1": {"drift": drift}})
        out[drift] = (traces["method1"], summary["methods"]["method1"])
    return out


def test_the_slip_model_is_not_applied_where_the_vessel_does_not_slip(auv_runs):
    tr, m = auv_runs["auto"]
    assert tr.summary["slip"] is False
    assert tr.summary["no_slip_leg_rms_m"] < tr.summary["ship_model_leg_rms_m"]
    said = [e for e in tr.events if e.kind == "slip" and e.level == "warning"]
    assert len(said) == 1 and "does not fit the GNSS leg" in said[0].text and "slip correction off" in said[0].text
    assert not np.any(tr["slip/slip_rad"].values)
    # the paper's model forced on the same data: slip applied, and worse
    forced, m_forced = auv_runs["model"]
    assert forced.summary["slip"] is True
    assert m["max_horizontal_error_m"] < 0.85 * m_forced["max_horizontal_error_m"]   # 41 against 55 m (seed 1)


def test_never_worse_than_integrating_the_gyro_and_the_dvl(auv_runs):
    for drift in ("auto",):
        _, m = auv_runs[drift]
        assert m["baseline_final_horizontal_error_m"] is not None
        # where the DVL has bottom lock its drift angle is used, the models only stand in while it is lost:
        # the two tracks differ by that coast (10.86 against 10.84 m final, 29.76 m max both, seed 1)
        assert m["final_horizontal_error_m"] <= 1.01 * m["baseline_final_horizontal_error_m"]
        assert m["max_horizontal_error_m"] <= 1.01 * m["baseline_max_horizontal_error_m"]


def test_a_ship_model_the_leg_does_not_support_gives_the_plain_integration(auv_like, monkeypatch):
    """When the DVL's own drift angle explains the leg better, the solution is the baseline, and that is said."""
    real = method1.drift._ship_model_fit

    def dvl_better(*a, **k):
        fit = real(*a, **k)
        return {**fit, "dvl_rms_m": 0.5 * min(fit["model_rms_m"], fit["no_slip_rms_m"] or np.inf)}

    monkeypatch.setattr(method1.drift, "_ship_model_fit", dvl_better)
    _, traces, summary = replay.replay(auv_like, "1")
    tr, m = traces["method1"], summary["methods"]["method1"]
    assert tr.summary["ship_model_applied"] is False and tr.summary["slip"] is False
    np.testing.assert_array_equal(tr["solution/lat_rad"].values, tr["baseline/lat_rad"].values)
    assert m["final_horizontal_error_m"] == m["baseline_final_horizontal_error_m"]
    said = [e for e in tr.events if e.kind == "ship-model"]
    assert len(said) == 1 and said[0].level == "warning" and "the data do not support it" in said[0].text
    # drift=model keeps the paper's model whatever the leg says, and says that too
    _, traces, _ = replay.replay(auv_like, "1", config={"method1": {"drift": "model"}})
    assert traces["method1"].summary["ship_model_applied"] is True
    assert any("kept (drift=model)" in e.text for e in traces["method1"].events if e.kind == "ship-model")
