"""Alignment waits for a steady epoch, and the heading is the course minus the DVL's sideslip."""

from __future__ import annotations

import numpy as np
import pytest

from nav.method2.alignment import Inputs, align


def _inputs(turn_until_s: float, slip_deg: float = 14.0) -> Inputs:
    t = np.arange(0.0, 60.0, 0.01)
    w = np.zeros((len(t), 3))
    w[t < turn_until_s, 2] = np.radians(6.0)          # a fast turn at the start
    f = np.tile([0.0, 0.0, -9.8], (len(t), 1))
    tg = np.arange(0.0, 60.0, 1.0)
    course = np.radians(90.0)
    gv = np.column_stack([2 * np.cos(course) * np.ones(len(tg)), 2 * np.sin(course) * np.ones(len(tg)), np.zeros(len(tg))])
    llh = np.column_stack([np.full(len(tg), 0.6), np.full(len(tg), 2.4), np.zeros(len(tg))])
    td = tg + 0.3
    s = np.radians(slip_deg)
    dv = np.tile([2 * np.cos(s), 2 * np.sin(s), 0.0], (len(td), 1))
    z3 = np.zeros(3)
    return Inputs(0, t, w, f, 0.01, tg, llh, np.full((len(tg), 3), 0.1), tg, gv, np.full((len(tg), 3), 0.02),
                  td, dv, np.ones(len(td), bool), z3, z3.copy(), z3.copy())


def test_alignment_waits_out_a_fast_turn():
    al = align(_inputs(turn_until_s=8.0), None)
    # the first epoch whose [t - 1 s, ping + 1 s] window is clear of the turn
    assert al.waited_s == pytest.approx(8.0, abs=1.01) and al.waited_s >= 7.0
    assert al.yaw_rate_deg_s < 2.0
    # heading = course minus sideslip, not the course
    assert np.degrees(al.yaw0) == pytest.approx(90.0 - 14.0, abs=1e-6)
    assert al.sideslip_deg == pytest.approx(14.0, abs=1e-6)


def test_a_steady_start_aligns_on_the_first_epoch():
    al = align(_inputs(turn_until_s=0.0), None)
    assert al.waited_s == 0.0 and al.t_start == pytest.approx(1.0, abs=0.011)


def test_a_turn_that_never_ends_aligns_on_the_steadiest_epoch_within_the_wait():
    al = align(_inputs(turn_until_s=100.0), None, max_wait_s=20.0)
    assert al.waited_s <= 20.0
    assert al.yaw_rate_deg_s == pytest.approx(6.0, abs=0.01)
