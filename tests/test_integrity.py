"""The GNSS integrity monitor (nav/integrity) on simulated attacks, a clean trial, and through the command line.

Short trials (15 to 25 minutes) of the attack scenarios, one seed each: the
attack starts 600 to 720 s in (drawn from the seed), after the monitor's
learning (300 s of GNSS and DVL); the bars are issue 17's (step within 2 s,
drift within 60 s). The figures over seeds 1-20 and whole trials are
bench/bench_integrity.py's.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

import sim
from nav.integrity import IntegrityError, Monitor, run
from nav.integrity.monitor import chi2_2dof, cusum_threshold
from nav.integrity.offline import AGREE_LABEL, ALARM_LABEL, sim_gnss
from seatrial.cli import main
from sim.writer import write_trial

SEED = 3


def _monitor(scenario: str, duration_s: float, seed: int = SEED, overrides=None):
    r = sim.simulate(scenario, seed=seed, duration_s=duration_s, overrides=overrides)
    return r, run(r.as_trial(), gnss=sim_gnss(r))


def test_thresholds_from_their_formulas():
    for alpha in (1e-3, 1e-9):
        assert chi2_2dof(alpha) == pytest.approx(stats.chi2.isf(alpha, 2), rel=1e-10)
    k, h = 1.5, cusum_threshold(1.5, 1e7)
    b = h + 1.166
    assert (math.exp(2 * k * b) - 2 * k * b - 1) / (2 * k * k) == pytest.approx(1e7, rel=1e-6)


@pytest.mark.parametrize("scenario, kind, bar_s", [
    ("tokyo-bay-spoof-step", "position", 2.0),
    ("tokyo-bay-spoof-drift", "drift", 60.0),
    ("tokyo-bay-time-jump", "time", 2.0),
    ("tokyo-bay-jamming", "jamming", 60.0),
])
def test_each_attack_is_found_in_time(scenario, kind, bar_s):
    r, res = _monitor(scenario, 900.0)
    t0 = r.info["attack"]["start_ns"]
    assert r.outage_start_ns is None  # the attacker feeds GNSS: no outage is marked
    assert res.alarms, f"{scenario}: no alarm"
    first = res.alarms[0]
    assert first.kind == kind
    s = res.summary()
    assert s["false_alarms"] == 0
    assert 0.0 <= s["detection_delay_s"] <= bar_s
    assert first.start_ns <= first.detected_ns
    # the outage starts no later than the first bad fix the navigation would use: before the evidence was conclusive
    assert first.start_ns - t0 <= s["detection_delay_s"] * 1e9
    if kind == "drift":  # the CUSUM's evidence starts near the pull's start, not at the detection
        assert abs(first.start_ns - t0) < 15e9
    # the fixes before the outage start (the alarm's evidence start) that the attack changed are at most a few cm
    # off the honest trial's fixes of their time (the drift's first ramped fixes), none of a step, time jump or jamming
    # beyond: no attacked fix that moves the solution is used (bench/bench_integrity.py: over seeds)
    honest = sim.simulate(scenario, seed=SEED, duration_s=900.0, overrides={"attack.kind": "none"}).as_trial().gnss_fix
    fix = r.as_trial().gnss_fix
    k = np.clip(np.searchsorted(honest.t_ns, fix.t_ns), 0, len(honest) - 1)
    lat = np.asarray(fix["lat_rad"])
    off_m = np.hypot((lat - honest["lat_rad"][k]) * 6.371e6, (fix["lon_rad"] - honest["lon_rad"][k]) * 6.371e6 * np.cos(lat))
    changed = (honest.t_ns[k] != fix.t_ns) | (off_m > 0)
    assert changed[fix.t_ns >= t0 + int(60e9)].all() or kind == "jamming"   # the attack does change the fixes
    before = changed & (fix.t_ns < first.start_ns)
    assert not np.any(before & (honest.t_ns[k] != fix.t_ns)), "a fix with an attacked time used"
    assert np.all(off_m[before] < 0.05), float(off_m[before].max())


def test_clean_trial_no_alarm():
    r, res = _monitor("tokyo-bay", 1500.0, seed=4)
    assert res.alarms == [] and res.agreements == []
    assert res.summary().get("false_alarms") is None  # no attack truth in a clean trial
    assert 0.99 < res.learned["gain_scale"] < 1.01


def test_agrees_again_after_the_spoofer_stops():
    """A spoofer that gives up: a 30 m step from 610 s, the true fixes again from 700 s (put back by hand);
    the monitor says GNSS agrees again once every test has passed for 60 s."""
    r = sim.simulate("tokyo-bay-spoof-step", seed=SEED, duration_s=1000.0,
                     overrides={"attack.start_s": [610.0, 610.0], "attack.step_m": 30.0})
    fix, vel = sim_gnss(r)
    clean = sim.simulate("tokyo-bay", seed=SEED, duration_s=1000.0).streams["gnss_fix"]
    back = fix["t_ns"] >= r.start_ns + 700 * 10**9  # the spoofer gives up at 700 s: the true fixes again
    for k in ("lat_rad", "lon_rad", "height_m"):
        fix[k] = np.where(back, clean[k], fix[k])
    res = run(r.as_trial(), gnss=(fix, vel))
    assert [a.kind for a in res.alarms] == ["position"]
    assert len(res.agreements) == 1
    g = res.agreements[0]
    assert r.start_ns + 700e9 < g.t_ns < r.start_ns + 900e9
    assert g.t_ns - g.since_ns >= 60e9


def test_velocity_that_disagrees_is_found():
    """Positions true, the reported velocity 1.5 m/s off from 620 s (a receiver or spoofer gone wrong in velocity only)."""
    r = sim.simulate("tokyo-bay", seed=SEED, duration_s=700.0)
    fix, vel = sim_gnss(r)
    t0 = r.start_ns + 620 * 10**9
    vel["v_n"] = vel["v_n"] + np.where(vel["t_ns"][:, None] >= t0, [0.0, 1.5, 0.0], 0.0)
    res = run(r.as_trial(), gnss=(fix, vel))
    assert [a.kind for a in res.alarms] == ["velocity"]
    a = res.alarms[0]
    assert a.evidence["records"] == 5 and 1.0 < a.evidence["innovation_e_mps"] < 2.0
    assert t0 - 2e9 <= a.start_ns <= t0 + 2e9 and a.detected_ns - t0 < 15e9


def test_step_api_refuses_an_unknown_kind():
    with pytest.raises(ValueError, match="unknown message kind 'sonar'"):
        Monitor().step("sonar", 0, {})


@pytest.fixture(scope="module")
def step_file(tmp_path_factory):
    r = sim.simulate("tokyo-bay-spoof-step", seed=SEED, duration_s=480.0, overrides={"attack.start_s": [420.0, 420.0]})
    path = tmp_path_factory.mktemp("integrity") / "step.mcap"
    write_trial(r, path)
    return path, r


def test_cli_json_shape_and_annotations(step_file, capsys, tmp_path):
    path, r = step_file
    assert main(["integrity", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"alarms", "agreements", "false_alarms", "detection_delay_s", "attack"}
    (a,) = out["alarms"]
    assert set(a) == {"kind", "start_ns", "detected_ns", "evidence"}
    assert a["kind"] == "position" and 190.0 < a["evidence"]["jump_m"] < 210.0
    assert out["false_alarms"] == 0 and 0.0 <= out["detection_delay_s"] <= 2.0
    # --write: the alarm as an annotation, and again (replacing, not adding)
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(path.read_bytes())
    for _ in range(2):
        assert main(["integrity", str(copy), "--write"]) == 0
    from schemas.annotations import read_annotations

    mine = [x for x in read_annotations(copy) if x.author == "seatrial integrity"]
    assert [x.label for x in mine] == [ALARM_LABEL]
    assert mine[0].start_ns == a["start_ns"] and "position" in mine[0].tags
    assert AGREE_LABEL != ALARM_LABEL
    capsys.readouterr()


def test_replay_integrity_cuts_gnss_at_the_alarm(step_file, capsys):
    path, r = step_file
    assert main(["replay", str(path), "--integrity", "--method", "2", "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    start = out["integrity"]["alarms"][0]["start_ns"]
    assert start - 2000 < out["outage_start_ns"] < start  # just before the first bad fix
    assert "GNSS integrity alarm (position)" in captured.err
    assert main(["replay", str(path), "--integrity", "--outage-start", "300"]) == 1
    assert "not both" in capsys.readouterr().err


def test_trial_without_gnss_is_one_line(tmp_path, capsys):
    r = sim.simulate("tokyo-bay", seed=1, duration_s=20.0, overrides={"gnss.enabled": False})
    path = tmp_path / "nognss.mcap"
    write_trial(r, path)
    assert main(["integrity", str(path)]) == 1
    err = capsys.readouterr().err
    assert err == f"seatrial: {path}: no GNSS fixes (/gnss/fix): nothing for the integrity monitor to check\n"
    with pytest.raises(IntegrityError):
        run(r.as_trial())
