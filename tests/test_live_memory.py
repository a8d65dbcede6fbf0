"""nav.live in bounded memory (issue 19): the store keeps ``retain_s`` behind the horizon, the runners' state stays flat.

A simulated trial is fed to :class:`nav.live.LiveNav` message by message, as
the recorder hands them over, with a retain window much shorter than the
trial (45 s of a 200 s trial, Method 1 calibrating on the last 30 s of GNSS,
Method 2 keeping 10 s of checkpoints): the rows the store holds, Method 2's
outputs and complementary rows stay bounded while the rows given out stay
those of ``replay`` of the file, to 1 mm, through a cut 5 s in the past. A
cut further back than the rows kept is said (``LiveNav.notes``), once.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import sim
from nav import replay
from nav.dataset import load
from nav.live import LiveNav
from schemas.dataset import DatasetReader

R_EARTH = 6.371e6
RETAIN_S, KEEP_S, LEG_S = 45.0, 10.0, 30.0
CUT_S, CUT_AT_S = 120.0, 125.0
CONFIG = {"method1": {"gnss_leg_s": LEG_S}}


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("livemem") / "t.mcap"
    sim.write_trial(sim.simulate("tokyo-bay-clean", seed=7, duration_s=200.0), path)
    return path


def _distance_m(lat_a, lon_a, lat_b, lon_b):
    return np.hypot((lat_a - lat_b) * R_EARTH, (lon_a - lon_b) * R_EARTH * np.cos(lat_b))


def _feed(path, nav, sizes):
    """The file's messages to ``nav`` as the recorder hands them over (a poll every 100 ms of IMU time); after each
    poll the sizes of what it holds go to ``sizes``."""
    out, last = [], None
    for topic, m, raw in DatasetReader(path).decoded():
        nav.add(topic, m, raw.log_time)
        if topic == "/imu" and (last is None or m.time_ns - last >= 100_000_000):
            last = m.time_ns
            out += nav.poll()
            m2 = nav.runners["method2"]
            st = m2.state
            sizes.append((len(nav.store.stream("imu")), sum(len(nav.store.stream(g)) for g in nav.store.cols),
                          0 if st is None else len(st.outputs) + len(st.block_events),
                          0 if st is None else sum(len(p) for p in st.cf_parts), len(m2.checkpoints)))
    return out + nav.finish()


def test_the_store_and_method2_stay_bounded_and_the_rows_are_replays(trial_file):
    trial = load(trial_file)
    t_cut = trial.start_ns + int(CUT_S * 1e9)
    nav = None

    def monitor(block):
        if block.end_ns >= trial.start_ns + CUT_AT_S * 1e9 and nav.cut_ns is None:
            nav.cut_gnss_from(t_cut, "integrity: test")

    nav = LiveNav("both", trial.info, CONFIG, keep_s=KEEP_S, checkpoint_s=2.0, retain_s=RETAIN_S, on_block=monitor)
    sizes: list = []
    msgs = _feed(trial_file, nav, sizes)
    assert not nav.errors and nav.store.late == 0 and nav.rewinds == 1 and not nav.notes, (nav.errors, nav.notes)
    imu_rate = len(trial.imu) / ((trial.imu.t_ns[-1] - trial.imu.t_ns[0]) / 1e9)
    s = np.array(sizes)
    # the store: at most retain_s / 0.75 behind the horizon (the rows are let go a quarter of those kept at a time)
    assert nav.store.row0("imu") > len(trial.imu) / 2
    assert s[:, 0].max() <= (RETAIN_S / 0.75 + 1.0) * imu_rate, s[:, 0].max()
    late = s[len(s) // 2:]
    assert late[:, 1].max() <= 1.3 * s[len(s) // 4: len(s) // 2, 1].max()   # flat over the second half
    # Method 2: the outputs not kept once rows were let go, of the complementary rows the last, the checkpoints of keep_s
    assert late[:, 2].max() <= 2 and late[:, 3].max() <= 1, (late[:, 2].max(), late[:, 3].max())
    assert late[:, 4].max() <= KEEP_S / 2.0 + 3
    assert nav.traces["method2"] is None and nav.traces["method1"] is not None   # the whole trace: replay's
    _, traces, _ = replay.replay(trial_file, "both", outage_start=CUT_S, config=CONFIG)
    # the live channels: before the cut and after the rewind as replay (between: what was given out with GNSS)
    rows = [m for topic, m in msgs if topic == "/nav/method2/solution"]
    t = np.array([m.time_ns for m in rows])
    assert np.all(np.diff(t) > 0)
    ref = traces["method2"]
    k = np.searchsorted(ref["solution/lat_rad"].t_ns, t)
    assert np.array_equal(ref["solution/lat_rad"].t_ns[k], t)
    d = _distance_m(np.radians([m.latitude_deg for m in rows]), np.radians([m.longitude_deg for m in rows]),
                    ref["solution/lat_rad"].values[k], ref["solution/lon_rad"].values[k])
    before, after = t < t_cut, t > trial.start_ns + (CUT_AT_S + 1.0) * 1e9
    assert before.sum() > 500 and after.sum() > 200
    assert d[before].max() < 1e-3 and d[after].max() < 1e-3, (d[before].max(), d[after].max())
    m1 = [m for topic, m in msgs if topic == "/nav/method1/solution"]
    ref1 = traces["method1"]
    assert np.array_equal([m.time_ns for m in m1], ref1["solution/lat_rad"].t_ns)
    d1 = _distance_m(np.radians([m.latitude_deg for m in m1]), np.radians([m.longitude_deg for m in m1]),
                     ref1["solution/lat_rad"].values, ref1["solution/lon_rad"].values)
    assert d1.max() < 1e-3, d1.max()


def test_a_cut_further_back_than_the_rows_kept_is_said_once(trial_file):
    trial = load(trial_file)
    t_cut = trial.start_ns + int(20e9)        # when the data reach 150 s: the rows before about 105 s are gone
    nav = None

    def monitor(block):
        if block.end_ns >= trial.start_ns + 150e9 and nav.cut_ns is None:
            nav.cut_gnss_from(t_cut, "integrity: test")

    nav = LiveNav("both", trial.info, CONFIG, keep_s=KEEP_S, checkpoint_s=2.0, retain_s=RETAIN_S, on_block=monitor)
    msgs = _feed(trial_file, nav, [])
    assert nav.cut_ns == t_cut and nav.rewinds == 1
    m2 = [n for n in nav.notes if n.startswith("live navigation: method2")]
    m1 = [n for n in nav.notes if n.startswith("live navigation: method1")]
    assert len(m2) == 1 and "let go" in m2[0] and len(m1) == 1 and "let go" in m1[0], nav.notes
    # no GNSS before the cut is kept: neither method can start again; said, and the recording's navigation goes on
    assert nav.runners["method2"].state is None and "method1" in nav.errors
    t = [m.time_ns for topic, m in msgs if topic == "/nav/method2/solution"]
    assert t and max(t) < trial.start_ns + 150e9
