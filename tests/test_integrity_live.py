"""The GNSS integrity monitor on live navigation: an alarm cuts GNSS where its evidence began, as replay would.

A spoofed trial (the 200 m step of ``tokyo-bay-spoof-step``, GNSS available
throughout: nothing marks an outage) is fed message by message to
:class:`nav.live.LiveNav` with :class:`nav.integrity.live.LiveIntegrity` as
its monitor. The alarm comes within 2 s of the attack, the live navigation
stops using GNSS from the evidence's start, and its traces then equal
``replay`` of the file with the outage there, to 1 mm.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import feed_live  # noqa: E402

import sim
from nav import replay
from nav.dataset import load
from nav.integrity.live import LiveIntegrity
from nav.live import LiveNav

ATTACK_S = 420.0


@pytest.fixture(scope="module")
def spoofed(tmp_path_factory):
    path = tmp_path_factory.mktemp("guard") / "spoofed.mcap"
    r = sim.simulate("tokyo-bay-spoof-step", seed=2, duration_s=520.0,
                     overrides={"attack.start_s": [ATTACK_S, ATTACK_S]})
    sim.write_trial(r, path)
    return path


def _feed(path, nav):
    return feed_live(path, nav, 200_000_000)


def test_a_spoofed_step_cuts_gnss_live_where_the_evidence_began(spoofed):
    trial = load(spoofed)
    attack_ns = next(a.start_ns for a in trial.annotations if a.label == "gnss-attack")
    said = []
    guard = LiveIntegrity(say=said.append)
    nav = LiveNav("method2", trial.info, on_block=guard)
    guard.nav = nav
    msgs = _feed(spoofed, nav)
    assert not nav.errors and not nav.monitor_error, (nav.errors, nav.monitor_error)
    assert len(guard.alarms) == 1, said
    alarm = guard.alarms[0]
    assert alarm.kind == "position"
    assert 0 <= alarm.detected_ns - attack_ns <= 2e9            # the bar: a 200 m step found within 2 s
    assert abs(alarm.start_ns - attack_ns) <= 1.5e9             # the evidence starts at the attack
    assert nav.cut_ns == alarm.start_ns and nav.rewinds == 1
    assert said[0].startswith("GNSS integrity alarm (position): GNSS disagrees with the IMU and DVL since ")
    assert "live navigation without GNSS from" in said[0]
    # the outage start, and the alarm from its evidence to its detection, as annotations
    marks = [m for topic, m in msgs if topic == "/annotations"]
    assert [(m.start_ns, m.label) for m in marks] == [(alarm.start_ns, "gnss-outage-start")]
    notes = guard.take_annotations()
    assert [(a.label, a.start_ns, a.end_ns) for a in notes][:1] == [("gnss-integrity-alarm", alarm.start_ns,
                                                                      alarm.detected_ns)]
    assert guard.status() == "integrity: ALARM position"
    # the live navigation is what replay gives with the outage at the evidence's start: no spoofed fix used
    _, traces, _ = replay.replay(spoofed, "method2", outage_start=(alarm.start_ns - trial.start_ns) / 1e9)
    ref, live = traces["method2"], nav.traces["method2"]
    T = ref["solution/lat_rad"].t_ns
    assert np.array_equal(T, live["solution/lat_rad"].t_ns)
    R = 6.371e6
    lat_r, lon_r = ref["solution/lat_rad"].values, ref["solution/lon_rad"].values
    lat_l, lon_l = live["solution/lat_rad"].values, live["solution/lon_rad"].values
    d = np.hypot((lat_l - lat_r) * R, (lon_l - lon_r) * R * np.cos(lat_r))
    assert np.nanmax(d) < 1e-3


def test_a_clean_trial_gives_no_alarm_live(tmp_path):
    path = tmp_path / "clean.mcap"
    sim.write_trial(sim.simulate("tokyo-bay", seed=5, duration_s=520.0), path)
    trial = load(path)
    guard = LiveIntegrity()
    nav = LiveNav("method2", trial.info, on_block=guard)
    guard.nav = nav
    _feed(path, nav)
    assert guard.alarms == [] and nav.cut_ns is None and guard.monitor is not None
    assert guard.status() == "integrity: GNSS agrees"
