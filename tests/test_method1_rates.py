"""Method 1 counts its windows and gates in seconds: the same trial with 1 Hz GNSS still gates its bias.

With the windows counted in samples of a fixed 0.2 s (``round(gate_window_s / dt_s)``),
a 1 Hz receiver made the 60 s gate a 300 s window that never matched its span:
the yaw-rate bias was silently zero.
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import replay
from nav.dataset import Trial

DEG = np.pi / 180.0


def _with_gnss_every(trial: Trial, step: int) -> Trial:
    streams = dict(trial.streams)
    for name in ("gnss_vel", "gnss_fix"):
        s = streams[name]
        streams[name] = s.slice(np.arange(0, len(s), step))
    return Trial(streams=streams, info=dict(trial.info), annotations=list(trial.annotations),
                 config_toml=trial.config_toml, path=trial.path)


@pytest.fixture(scope="module")
def loaded(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    return sim_result("tokyo-bay-clean", 1, SHORT_TRIAL_S).as_trial()


@pytest.mark.parametrize("step", [1, 5])   # the simulator's 5 Hz, and 1 Hz
def test_the_gate_opens_and_the_bias_is_estimated_at_any_gnss_rate(loaded, step):
    trial = _with_gnss_every(loaded, step)
    rate = 1e9 * (len(trial.gnss_vel) - 1) / (trial.gnss_vel.t_ns[-1] - trial.gnss_vel.t_ns[0])
    assert rate == pytest.approx(5.0 / step, rel=0.01)
    _, traces, summary = replay.replay(trial, "1")
    tr = traces["method1"]
    assert not [e for e in tr.events if e.kind == "direction-kf" and e.level == "warning"]
    assert tr["direction_kf/gated"].values.sum() > 10
    t0 = summary["outage_start_ns"]
    err = loaded.truth_imu_error
    true_bias = float(np.interp(t0, err.t_ns, err["gyro_bias_b"][:, 2]))
    # the bias is the window's gyro mean less the least-squares COG trend, whose noise grows as
    # 1/sqrt(epochs in the window): the 5 Hz bar of test_method1_sim, widened by sqrt(5) at 1 Hz
    assert abs(tr.summary["initial_bias_deg_s"] * DEG - true_bias) < 0.004 * np.sqrt(step) * DEG
    m = summary["methods"]["method1"]
    assert m["final_horizontal_error_m"] < 60.0
    assert m["max_heading_error_deg"] < 1.2
