"""Method 1 decides on the GNSS leg which velocity and which drift model fit the vehicle, and says so.

The ship (tokyo-bay-clean: 7 deg of slip at full rate, a sea current, DVL water track) keeps its
slip and current models; the same trial without the vessel's sideslip physics drops the slip model
(tests/test_method1_models.py holds its track against the plain integration). The Euler yaw rate
is checked in closed form.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

from nav import replay
from nav.method1 import DEFAULTS
from nav.method1.heading import _yaw_rate

DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def ship(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    trial = sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S).as_trial()
    _, traces, summary = replay.replay(trial, "1")
    return traces["method1"], summary["methods"]["method1"]


@pytest.fixture(scope="module")
def no_slip(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    trial = sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S, overrides={"route.drift_gain_s": 0.1}).as_trial()
    _, traces, _ = replay.replay(trial, "1")
    return traces["method1"]


def test_a_ship_that_slips_keeps_its_slip_model_and_says_so(ship):
    tr, _ = ship
    s = tr.summary
    assert s["slip"] is True and s["ship_model_applied"] is True
    assert s["drift_model_used"].startswith("ship model (slip, current vector)")
    assert s["ship_model_leg_rms_m"] < 0.9 * s["no_slip_leg_rms_m"]
    assert s["ship_model_leg_rms_m"] < 0.9 * s["dvl_drift_leg_rms_m"]
    said = [e for e in tr.events if e.kind == "ship-model"]
    assert len(said) == 1 and said[0].text.endswith(": used")


def test_a_vehicle_that_does_not_slip_gets_no_slip_model(no_slip):
    s = no_slip.summary
    assert s["slip"] is False
    assert "slip" not in s["drift_model_used"].removeprefix("ship model (").split(")")[0].split(", ")
    assert any(e.kind == "slip" and "slip correction off" in e.text for e in no_slip.events)


def test_the_velocity_is_chosen_on_the_leg_and_said(ship):
    tr, _ = ship
    s = tr.summary
    fit = s["velocity_leg_rms_m"]
    assert set(fit) == {"kf_rms_m", "dvl_rms_m"} and all(v > 0 for v in fit.values())
    # the speed filter must beat the DVL by the margin (its accelerometer offset is fitted on the same leg)
    expect = "kf" if fit["kf_rms_m"] < (1 - DEFAULTS["ship_model_margin"]) * fit["dvl_rms_m"] else "dvl"
    assert s["velocity_model"] == expect
    said = [e for e in tr.events if e.kind == "velocity"]
    assert len(said) == 1 and f"{fit['dvl_rms_m']:.2f} m" in said[0].text
    assert s["alignment"] == "epochs" and s["yaw_rate_model"] == "euler"


def test_the_paper_preset_keeps_the_speed_filter_and_its_models(sim_result):
    from nav.presets import load_preset
    from tests.conftest import SHORT_TRIAL_S

    trial = sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S).as_trial()
    _, traces, _ = replay.replay(trial, "1", config={"method1": load_preset("paper")["method1"]})
    s = traces["method1"].summary
    assert s["velocity_model"] == "kf" and s["velocity_leg_rms_m"] is None
    assert s["alignment"] == "direction" and s["yaw_rate_model"] == "body_z"
    assert s["ship_model_applied"] is True and s["drift_model_used"] == "ship model (slip, crab angle)"


@pytest.mark.parametrize("roll_deg, pitch_deg", [(0.0, 0.0), (0.0, 4.0), (3.0, -5.0), (20.0, 10.0)])
def test_the_euler_yaw_rate_is_the_heading_rate_whatever_the_attitude(roll_deg, pitch_deg):
    """A vehicle at constant roll and pitch turning at 2 deg/s: the body rates are C_b(e) (0, 0, psi_dot)
    (Groves Eq. 2.58 inverted), the specific force -g_b; the Euler rate gives psi_dot back."""
    phi, theta, psi_dot, g = roll_deg * DEG, pitch_deg * DEG, 2.0 * DEG, 9.8
    n = 2000
    omega = np.tile([-psi_dot * np.sin(theta), psi_dot * np.sin(phi) * np.cos(theta),
                     psi_dot * np.cos(phi) * np.cos(theta)], (n, 1))
    f = np.tile([g * np.sin(theta), -g * np.sin(phi) * np.cos(theta), -g * np.cos(phi) * np.cos(theta)], (n, 1))
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    r = types.SimpleNamespace(cfg=dict(DEFAULTS), imu_rate=100.0, yr_t0=0, yr_rp=None, yr_t_prev=0.0)
    first, rest = _yaw_rate(r, t_ns[:700], omega[:700], f[:700]), _yaw_rate(r, t_ns[700:], omega[700:], f[700:])
    np.testing.assert_allclose(np.concatenate([first, rest]), psi_dot, rtol=1e-10)
    r = types.SimpleNamespace(cfg={**DEFAULTS, "yaw_rate": "body_z"}, imu_rate=100.0, yr_t0=0, yr_rp=None, yr_t_prev=0.0)
    np.testing.assert_allclose(_yaw_rate(r, t_ns, omega, f), psi_dot * np.cos(phi) * np.cos(theta), rtol=1e-12)
