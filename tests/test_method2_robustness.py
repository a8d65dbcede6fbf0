"""Method 2 says when it cannot be trusted, and recovers from a divergence.

QA findings: no warning without a DVL or after a too-short alignment; once
diverged (GNSS antenna lever arm unknown) the chi-square gate rejected every
DVL ping for good; "NIS 13.8 > 13.8"; every normal rejection was a warning.
All on the shared short trial (tokyo-bay-clean seed 1, 600 s GNSS + 900 s outage).
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import method2
from nav.method2.trace import _distinct
from nav.replay import blind
from tests.conftest import SHORT_TRIAL_S
from tests.test_method2_sim import _horizontal_error


@pytest.fixture(scope="module")
def trial(sim_result):
    return sim_result("tokyo-bay-clean", seed=1, duration_s=SHORT_TRIAL_S).as_trial()


@pytest.fixture(scope="module")
def normal_run(trial):
    return method2.run(blind(trial, trial.outage_start_ns), trial.outage_start_ns)


def _warnings(trace, kind):
    return [e for e in trace.events if e.kind == kind and e.level == "warning"]


def test_normal_run_has_no_warning_and_rejections_are_info(normal_run):
    """Item 4: a normal run's few gate rejections are info events; no warning line at all."""
    assert normal_run.summary["dvl_rejected"] > 0
    rej = [e for e in normal_run.events if e.kind == "dvl-rejected"]
    assert len(rej) == normal_run.summary["dvl_rejected"] and all(e.level == "info" for e in rej)
    assert [e.kind for e in normal_run.events if e.level != "info"] == []
    assert normal_run.summary["dvl_gate_reopened"] == 0
    assert normal_run.summary["dvl_updates_after_outage"] > 800  # 900 s of 1 Hz pings, a few rejected
    assert normal_run.summary["heading_sd_at_outage_deg"] < 0.5


def test_rejection_text_tells_nis_from_gate():
    """Item 4: "NIS 13.8 > 13.8" no more: as many decimals as it takes."""
    a, b = _distinct(13.8161, 13.8155)
    assert a != b and float(a) > float(b)
    assert _distinct(53.04, 13.8155) == ("53.0", "13.8")


def test_warns_without_dvl(trial):
    """Item 1: no /dvl stream, or no bottom lock after the outage start: a warning and the summary say so."""
    seen = blind(trial, trial.outage_start_ns)
    seen.streams.pop("dvl")
    out = method2.run(seen, trial.outage_start_ns)
    assert out.summary["dvl_updates_after_outage"] == 0
    w = _warnings(out, "no-dvl")
    assert len(w) == 1 and "no /dvl" in w[0].text and w[0].t_ns == trial.outage_start_ns

    seen = blind(trial, trial.outage_start_ns)
    dvl = seen.streams["dvl"].slice(np.arange(len(seen.dvl)))
    dvl["bottom_lock"] = dvl["bottom_lock"] & (dvl.t_ns < trial.outage_start_ns)
    seen.streams["dvl"] = dvl
    out = method2.run(seen, trial.outage_start_ns)
    assert out.summary["dvl_updates_after_outage"] == 0 and out.summary["dvl_used"] > 500  # the 600 s GNSS leg at 1 Hz
    w = _warnings(out, "no-dvl")
    assert len(w) == 1 and "no bottom lock" in w[0].text


def test_warns_after_a_too_short_alignment(trial, normal_run):
    """Item 2: outage 10 s after the start (the 2 km case): a short-alignment warning; none after 600 s."""
    t_out = trial.start_ns + int(10e9)
    out = method2.run(blind(trial, t_out), t_out)
    w = _warnings(out, "short-alignment")
    assert len(w) == 1 and w[0].t_ns == t_out
    assert out.summary["alignment_s"] < 15.0
    _, err = _horizontal_error(out, trial, t_out)
    _, err_normal = _horizontal_error(normal_run, trial, trial.outage_start_ns)
    # the warning is deserved: 435 m (1,093 m before the velocity corrections counted in F, nav/method2/kernel.py,
    # kept the unknown heading unknown) where the 600 s alignment ends 19 m off
    assert err.max() > 300.0 and err.max() > 10.0 * err_normal.max()


def test_gate_reopens_after_divergence(trial, normal_run):
    """Item 3: without the GNSS antenna lever arm the filter diverges; the gate reopens instead of
    rejecting every ping for good (284 km and 1483 rejections before; about 2 km now, heading 0.6 deg sd)."""
    seen = blind(trial, trial.outage_start_ns)
    seen.info = {k: v for k, v in seen.info.items() if k != "mounting"}
    # neither the gate reopening nor the innovation monitor (nav/method2/monitor.py)
    stuck = method2.run(seen, trial.outage_start_ns, {"dvl_gate_reopen_s": 0.0, "nis_monitor": False})
    _, err_stuck = _horizontal_error(stuck, trial, trial.outage_start_ns)
    assert err_stuck[-1] > 50e3 and stuck.summary["dvl_rejected"] > 1000  # the divergence is real
    # the monitor alone finds it from the innovations (the filter's own sd said nothing) and holds the filter
    caught = method2.run(seen, trial.outage_start_ns, {"dvl_gate_reopen_s": 0.0})
    _, err_caught = _horizontal_error(caught, trial, trial.outage_start_ns)
    assert err_caught.max() < 4000.0 and caught.summary["nis_alarms"] > 0
    assert len(_warnings(caught, "inconsistent")) == 1

    # the gate reopening by itself (with the monitor too, fewer pings are rejected: "caught" above, and below)
    out = method2.run(seen, trial.outage_start_ns, {"nis_monitor": False})
    _, err = _horizontal_error(out, trial, trial.outage_start_ns)
    assert err.max() < 4000.0
    assert out.summary["dvl_gate_reopened"] > 0
    w = _warnings(out, "dvl-gate-reopened")
    assert len(w) == out.summary["dvl_gate_reopened"]
    assert w[0].text.startswith("DVL gate reopened after 10 rejections: filter had diverged")
    assert _warnings(out, "dvl-rejected-many")
    both = method2.run(seen, trial.outage_start_ns)
    _, err_both = _horizontal_error(both, trial, trial.outage_start_ns)
    assert err_both.max() < 4000.0 and both.summary["dvl_rejected"] < out.summary["dvl_rejected"]
    # on the normal trial the DVL jumps stay rejected: the reopening never fires (see also
    # test_method2_sim.test_dvl_jumps_rejected_by_the_gate, which runs with it on)
    assert normal_run.summary["dvl_gate_reopened"] == 0
