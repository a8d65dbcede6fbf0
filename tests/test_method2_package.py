"""Method 2's package shape: state and step, the event table, nothing compiled at import.

Stepping the filter block by block (as live navigation will) must give the
numbers of one step over the trial; the event table must hand the kernel
each measurement at the IMU sample that closes it, in the kinds' order.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from nav import method2
from nav.method2 import events as events_table
from nav.method2.models import DVL, GNSS_POSITION, GNSS_VELOCITY, HEADING, SURFACE
from nav.replay import blind
from tests.conftest import SHORT_TRIAL_S


@pytest.fixture(scope="module")
def seen(sim_result):
    trial = sim_result("tokyo-bay", seed=1, duration_s=SHORT_TRIAL_S).as_trial()
    return blind(trial, trial.outage_start_ns), trial.outage_start_ns


@pytest.mark.parametrize("config", [{}, {"heading_aid": "gyrocompass", "roll_pitch": "complementary", "smooth": True}])
def test_blocks_of_60_s_give_the_one_step_result(seen, config):
    trial, t_out = seen
    one = method2.run(trial, t_out, config)
    many = method2.run(trial, t_out, config, block_s=60.0)
    odd = method2.run(trial, t_out, config, block_s=7.37)  # blocks that cut propagation intervals and events
    assert set(one.series) == set(many.series) == set(odd.series)
    for name, s in one.series.items():
        for other in (many, odd):
            o = other[name]
            assert np.array_equal(s.t_ns, o.t_ns), name
            np.testing.assert_allclose(o.values, s.values, rtol=1e-12, atol=1e-12, err_msg=name)
    assert [(e.t_ns, e.kind) for e in one.events] == [(e.t_ns, e.kind) for e in many.events]
    for key in ("dvl_used", "dvl_rejected", "gnss_position_used", "dvl_gate_reopened"):
        assert one.summary[key] == many.summary[key] == odd.summary[key]


def test_step_refuses_a_block_out_of_order(seen):
    trial, t_out = seen
    state = method2.init({}, trial, t_out)
    gen = method2.blocks(state, 60.0)
    next(gen)
    imu, ev = next(gen)
    with pytest.raises(ValueError, match="block starts at IMU sample"):
        method2.step(state, imu, ev)


def test_event_table_orders_by_closing_sample_then_kind():
    imu_t = np.arange(10) * 0.125                    # samples 0..9, alignment at sample 2 (0.25 s)
    i0 = 2
    kinds = [(HEADING, np.array([0.3, 0.5])), (GNSS_POSITION, np.array([0.125, 0.25, 0.45, 1.2])),
             (GNSS_VELOCITY, np.array([0.42])), (DVL, np.array([0.26, 0.5])), (SURFACE, np.array([0.26, 0.5]))]
    ev = events_table.build(imu_t, i0, kinds, SURFACE)
    # the fix at 0.125 s is before the alignment sample: not in the table; the one at 0.25 s is taken at sample 3
    got = list(zip(ev.i.tolist(), ev.kind.tolist(), ev.row.tolist()))
    assert got == [(3, GNSS_POSITION, 1), (3, DVL, 0), (3, SURFACE, 0), (3, HEADING, 0),
                   (4, GNSS_POSITION, 2), (4, GNSS_VELOCITY, 0), (4, DVL, 1), (4, SURFACE, 1), (4, HEADING, 1),
                   (10, GNSS_POSITION, 3)]     # after the last sample: never reached
    assert ev.snap.tolist() == [k == SURFACE for _, k, _ in got]
    part = events_table.between(ev, 4, 9)
    assert part.i.tolist() == [4] * 5


def test_closing_sample_skips_repeated_imu_times_and_keeps_row_order():
    imu_t = np.array([0.0, 0.1, 0.2, 0.2, 0.3, 0.4])
    # 0.15 closes at 2; 0.2 too (the repeated sample 3 is not stepped over); 0.25 at 4; a row out of
    # time order is never taken before the row before it
    assert events_table.closing_sample(imu_t, 0, np.array([0.15, 0.2, 0.25, 0.05])).tolist() == [2, 2, 4, 4]
    assert events_table.closing_sample(imu_t, 1, np.array([0.05, 0.1, 0.12])).tolist() == [-1, 2, 2]


def test_import_compiles_nothing():
    code = ("import nav.method2 as m, nav.method2.kernel as k, nav.method2.models as mo\n"
            "assert not m._warm and not k.run_block.signatures and not mo.measure.signatures\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_runtime_excludes_the_warm_up(seen):
    trial, t_out = seen
    method2.warm_up()
    assert method2.warm_up() == 0.0  # once a process
    tr = method2.run(trial, t_out)
    assert "compile_s" not in tr.summary
    assert 0 < tr.summary["filter_loop_s"] <= tr.summary["runtime_s"]


def test_warm_up_waits_for_the_background_compile():
    code = ("import nav.method2 as m\n"
            "m.warm_up_in_background()\n"
            "p = m._background\n"
            "assert p is not None\n"
            "m.warm_up()\n"
            "assert p.returncode == 0 and m._background is None and m._warm\n"
            "m.warm_up_in_background()\n"
            "assert m._background is None  # already loaded here: nothing started\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600)
