"""The innovation consistency monitor (nav/method2/monitor.py): NIS over windows against chi-square bounds."""

from __future__ import annotations

import numpy as np
import pytest

from nav.error_model import N_STATES
from nav.kalman import chi2_gate
from nav.method2.events import Events
from nav.method2.kernel import Outputs
from nav.method2.models import APPLIED, DVL, N_KINDS, REJECTED, Aids
from nav.method2.monitor import Monitor

SD = 0.1   # the DVL's stated sd, m/s


def _aids():
    z = np.zeros((1, 3))
    return Aids(z, z, np.zeros(3), z, z, z, np.ones(1, bool), np.zeros(3), np.zeros(2), np.array([SD, SD, 0.05]), 2,
                0.0, 1.0, 0.3, np.zeros(1), 0.01, np.zeros((1, 2)), 0.01,
                np.full(N_KINDS, chi2_gate(2, 0.999)), np.zeros(N_KINDS, np.int64), np.zeros(N_KINDS, np.int64), True)


def _block(nis, s_sd, status=APPLIED):
    """Events and outputs of len(nis) DVL pings with these NIS and innovation sds."""
    n = len(nis)
    ev = Events(np.arange(n, dtype=float), np.arange(n, dtype=np.int64), np.full(n, DVL, np.int64),
                np.zeros(n, np.int64), np.zeros(n, bool))
    nu = np.full((n, 3), np.nan)
    nu[:, :2] = 0.1
    s = np.full((n, 3), np.nan)
    s[:, :2] = s_sd
    e = np.zeros(0)
    out = Outputs(e, e, e, e, nu, s, np.asarray(nis, float), np.full(n, status, np.int64), np.zeros((n, 3)),
                  e, e, e, e, e, e, e, e, e, e, e, np.zeros(3, np.int64))
    return ev, out


def _monitor():
    return Monitor(30.0, 0.9999, 100.0, 3.0, np.full(N_KINDS, chi2_gate(2, 0.999)))


def test_a_consistent_filter_raises_no_alarm():
    rng = np.random.default_rng(1)
    mon, aids, P = _monitor(), _aids(), np.eye(N_STATES)
    for w in range(200):   # 200 windows of 30 pings with chi-square(2) NIS
        mon.add(*_block(rng.chisquare(2, 30), SD * 1.2), aids)
        aids = mon.close_window(30.0 * (w + 1), P, aids)
    assert mon.alarms == [] and np.array_equal(P, np.eye(N_STATES))


def test_a_noisier_sensor_than_stated_scales_its_measurement_noise():
    rng = np.random.default_rng(2)
    mon, aids, P = _monitor(), _aids(), np.eye(N_STATES)
    mon.add(*_block(5.0 * rng.chisquare(2, 30), SD * 1.05), aids)   # S is mostly R
    new = mon.close_window(30.0, P, aids)
    assert len(mon.alarms) == 1 and mon.alarms[0][1] == "dvl" and mon.alarms[0][5] == "R"
    factor = mon.alarms[0][4]
    assert factor == pytest.approx(mon.alarms[0][2]) and factor > 3.0
    assert new.dvl_sd[:2] == pytest.approx(SD * np.sqrt(factor) * np.ones(2))
    assert aids.dvl_sd[0] == SD                       # the old arrays are left alone
    assert np.array_equal(P, np.eye(N_STATES))


def test_an_overconfident_state_inflates_the_covariance():
    mon, aids = _monitor(), _aids()
    P = np.eye(N_STATES) * 0.5
    P[0, 1] = P[1, 0] = 0.1
    # S ten times R: the state's share; every ping rejected (counted up to the gate)
    mon.add(*_block(np.full(30, 50.0), SD * np.sqrt(10.0), REJECTED), aids)
    mon.close_window(30.0, P, aids)
    (t, kind, ratio, bound, factor, what), = mon.alarms
    gate = chi2_gate(2, 0.999)
    assert what == "P" and ratio == pytest.approx(gate / 2) and factor == pytest.approx(ratio)
    assert P[0, 0] == pytest.approx(0.5 * factor) and P[0, 1] == pytest.approx(0.1 * factor)
    assert P[16, 16] == 0.5 and P[17, 17] == 0.5        # DVL scale and yaw misalignment untouched
    assert mon.summary()["nis_covariance_inflation"] == pytest.approx(factor)


def test_a_mild_excess_is_said_not_acted_on():
    mon, aids, P = _monitor(), _aids(), np.eye(N_STATES)
    mon.add(*_block(np.full(30, 4.0), SD * 1.05), aids)    # 2 x its dof: over the bound, under 3x
    assert mon.close_window(30.0, P, aids) is aids
    assert [a[5] for a in mon.alarms] == ["-"] and np.array_equal(P, np.eye(N_STATES))
