"""Method 1 stepped block by block holds the running sums and the per-sample results of the last block only, with the
same numbers (nav.method1._forget; what the trace needs is kept at the trace epochs)."""

from __future__ import annotations

import numpy as np
import pytest

from nav import method1, replay


@pytest.fixture(scope="module")
def seen(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    trial = sim_result("tokyo-bay", 1, SHORT_TRIAL_S).as_trial()
    out = replay.resolve_outage_start(trial, None)
    return replay.blind(trial, out), out


def test_running_sums_are_a_window_and_the_trace_is_the_one_block_trace(seen):
    trial, out = seen
    block_ns = 30_000_000_000
    end = int(trial.imu.t_ns[-1]) + 1
    state = method1.init(None, trial, out)
    held, outage = [], []
    per_sample = ("heading_g", "hbias_g", "beta_g", "rate_lp_g", "speed_g", "v_ne_g", "ned_g", "ned_plain_g")
    for a in range(out, end, block_ns):
        state, _ = method1.step(state, method1.after(trial, a, min(a + block_ns, end)))
        held.append((len(state.cs_omega._a[: state.cs_omega._held()]), len(state.cs_f._a[: state.cs_f._held()]),
                     state.cs_wz._held(), state.cs_omega.base))
        outage.append([getattr(state, n)._held() for n in per_sample])
    n_imu = len(state.imu_t_g)
    assert round(30 * state.imu_rate) == 3000 and len(held) > 20
    assert held[-1][3] > n_imu - 1000                                   # the heads were let go
    window = round(float(state.cfg["dzupt_smooth_s"]) * state.imu_rate)
    assert max(h[0] for h in held[2:]) <= 1000                          # a step and a ping's wait, not the block
    assert max(h[1] for h in held[2:]) <= 1000
    assert max(h[2] for h in held[2:]) <= window + 3                    # one smoothing window
    assert np.max(outage[2:]) <= 1000                                   # the dead reckoning's wait, not the block
    assert len(state.ned_g) > 60_000 and state.ned_g.base > len(state.ned_g) - 1000
    with pytest.raises(IndexError, match="let go"):
        state.cs_omega.a
    with pytest.raises(IndexError, match="let go"):
        state.heading_g.at(0)
    _, trace = method1.finish(state)
    assert all(getattr(state, n)._held() == 0 for n in ("cs_omega", "cs_f", "cs_wz") + per_sample)   # all let go
    assert len(state.ned_g) == len(state.t_out)                                  # the lengths stay
    one = method1.run(trial, out)
    for name, s in one.series.items():           # the one step's trace (as tests/test_method1_step.py compares)
        np.testing.assert_array_equal(trace[name].t_ns, s.t_ns, err_msg=name)
        np.testing.assert_allclose(trace[name].values, s.values, rtol=1e-9, atol=1e-12, err_msg=name)
