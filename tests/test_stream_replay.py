"""nav.stream_replay: replay over time blocks gives the whole-trial replay's results (positions to 1 mm, metrics 1e-9)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nav import dataset as D
from nav import stream_replay as S
from nav.dvl_mount import rate_at
from nav.replay import replay

#: run-time figures, which differ between two runs of the same data
TIMINGS = {"runtime_s", "compile_s", "method_runtime_s", "method2_runtime_s", "filter_loop_s", "stage_times_s"}


@pytest.fixture(scope="module")
def rotated_set(sim_result, tmp_path_factory):
    """tokyo-bay-clean seed 1, the GNSS leg and 5 minutes of outage, as a set of three 5-minute files."""
    import sim

    folder = tmp_path_factory.mktemp("stream_replay")
    result = sim_result("tokyo-bay-clean", seed=1, duration_s=900.0)
    files, _ = sim.writer.write_trial_set(result, lambda k: folder / f"trial-{k:03d}.mcap", 300.0)
    assert len(files) == 3
    return folder


def _same_metrics(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        if k in TIMINGS:
            continue
        va, vb = a[k], b[k]
        if isinstance(va, float) and isinstance(vb, float):
            assert vb == pytest.approx(va, rel=1e-9, abs=1e-12), k
        else:
            assert json.dumps(va, sort_keys=True, default=str) == json.dumps(vb, sort_keys=True, default=str), k


def test_blocks_give_the_whole_replay(rotated_set, monkeypatch):
    _, whole_traces, whole = replay(rotated_set, "both")
    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)               # many blocks a file: ~20 over the trial
    fed = []
    feed = S._Method2.feed
    monkeypatch.setattr(S._Method2, "feed", lambda self, *a, **k: (fed.append(1), feed(self, *a, **k))[1])
    trial, traces, streamed = replay(rotated_set, "both", stream=True)
    assert len(fed) > 10                                              # it did run over blocks
    assert len(trial.imu) < len(D.load(rotated_set).imu) / 3         # and never held the whole IMU
    assert streamed["outage_start_ns"] == whole["outage_start_ns"] and streamed["reference"] == whole["reference"]
    for name in ("method1", "method2"):
        _same_metrics(whole["methods"][name], streamed["methods"][name])
        a, b = whole_traces[name], traces[name]
        assert set(a.series) == set(b.series), name
        for key in a.series:                                           # every intermediate, not only the solution
            assert np.array_equal(a[key].t_ns, b[key].t_ns), (name, key)
            if key.endswith(("lat_rad", "lon_rad")):
                assert np.max(np.abs(a[key].values - b[key].values), initial=0.0) * 6.4e6 < 1e-3, (name, key)   # 1 mm
            else:
                np.testing.assert_allclose(b[key].values, a[key].values, rtol=1e-9, atol=1e-12, err_msg=f"{name} {key}")
        # the same events (Method 1 says them as its stages reach them: in block order, not time order)
        assert sorted((e.t_ns, e.kind, e.text) for e in a.events) == sorted((e.t_ns, e.kind, e.text) for e in b.events)
    assert whole["methods"]["method2"]["nees_mean"] > 0                  # NEES was evaluated on both


def test_an_unmarked_trial_without_outage_start_is_the_same_one_line_error(tmp_path):
    import sim
    from nav.replay import ReplayError

    result = sim.simulate("tokyo-bay-clean", 1, 120.0)
    path = tmp_path / "unmarked.mcap"
    result.annotations = [a for a in result.annotations if a.label != "gnss-outage-start"]
    result.info.pop("outage_start_ns", None)
    result.outage_start_ns = None
    sim.write_trial(result, path)
    with pytest.raises(ReplayError, match="no outage start is marked"):
        replay(path, "1", stream=True)                                  # streamed: falls back to the whole load's check


def test_the_evaluation_rows_give_rate_at_exactly():
    """The IMU subset _EvalImu keeps gives rate_at's values at every query, blocks and gaps included."""
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.choice([10_000_000, 10_000_000, 10_000_000, 400_000_000], size=5000)).astype(np.int64)
    w = rng.normal(size=(len(t), 3))
    q_dvl = np.sort(rng.integers(t[0] - 10**9, t[-1] + 10**9, 300))
    q_vel = np.sort(rng.integers(t[0], t[-1], 200))
    keep = S._EvalImu()
    cuts = np.sort(rng.integers(t[0], t[-1], 12))
    edges = np.concatenate([[t[0] - 2 * 10**9], cuts, [t[-1] + 2 * 10**9]])
    for lo, hi in zip(edges[:-1], edges[1:]):
        def rows(x):
            return x[(x >= lo) & (x < hi)] if hi != edges[-1] else x[x >= lo]
        m = (t >= lo) & ((t < hi) if hi != edges[-1] else True)
        d = rows(q_dvl)
        keep.add(D.Trial(streams={"imu": D.Stream(t_ns=t[m], omega_ib_b=w[m]),
                                  "dvl": D.Stream(t_ns=d, bottom_lock=np.ones(len(d), bool), v_d=np.ones((len(d), 3))),
                                  "gnss_vel": D.Stream(t_ns=rows(q_vel))}))
    sub = keep.stream()
    assert len(sub) < len(t) / 2
    for q in (q_dvl, q_vel):
        np.testing.assert_array_equal(rate_at(sub.t_ns, sub["omega_ib_b"], q), rate_at(t, w, q))


def _exactly_equal(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        if k not in TIMINGS:
            assert json.dumps(a[k], sort_keys=True, default=str) == json.dumps(b[k], sort_keys=True, default=str), k


def test_results_on_disk_are_the_results_in_memory(rotated_set, monkeypatch):
    """Every column, stream and series moved to disk (nav.spill with a limit of 0 bytes) gives, bit for bit, the
    results of the replay over blocks that holds everything in memory (no limit)."""
    from nav.spill import _on_disk

    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)
    monkeypatch.setattr(S, "SPILL_BYTES", None)
    trial_m, traces_m, mem = replay(rotated_set, "both", stream=True)
    monkeypatch.setattr(S, "SPILL_BYTES", 0)
    trial_d, traces_d, disk = replay(rotated_set, "both", stream=True)
    assert disk["outage_start_ns"] == mem["outage_start_ns"] and disk["reference"] == mem["reference"]
    for name in ("method1", "method2"):
        _exactly_equal(mem["methods"][name], disk["methods"][name])
        a, b = traces_m[name], traces_d[name]
        assert set(a.series) == set(b.series), name
        for key in a.series:
            assert np.array_equal(a[key].t_ns, b[key].t_ns), (name, key)
            assert a[key].values.dtype == b[key].values.dtype, (name, key)
            assert np.array_equal(a[key].values, b[key].values, equal_nan=a[key].values.dtype.kind == "f"), (name, key)
        assert [(e.t_ns, e.kind, e.text) for e in a.events] == [(e.t_ns, e.kind, e.text) for e in b.events]
    # it did run on disk: the series and the streams the evaluation read are arrays over files, not in memory
    big = [s for t in traces_d.values() for s in t.series.values() if s.values.size > 1000]
    assert big and all(_on_disk(s.values) for s in big)
    assert not any(_on_disk(s.values) for t in traces_m.values() for s in t.series.values())
    assert _on_disk(trial_d.truth["lat_rad"]) and not _on_disk(trial_m.truth["lat_rad"])
    for g in trial_m.streams:
        assert set(trial_m.streams[g]) == set(trial_d.streams[g]), g
        for c in trial_m.streams[g]:
            assert np.array_equal(trial_m.streams[g][c], trial_d.streams[g][c]), (g, c)


def test_methods_in_threads_give_the_one_thread_results(rotated_set, monkeypatch):
    """The methods stepped in threads of their own (nav.stream_replay.THREADS) give, bit for bit, what stepping
    them one after the other in one thread gives: every metric, series and event."""
    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)                 # many blocks: the threads overlap often
    threads = []
    feed = S._Method2.feed
    monkeypatch.setattr(S._Method2, "feed", lambda self, *a, **k: (threads.append(__import__("threading").current_thread().name),
                                                                   feed(self, *a, **k))[1])
    monkeypatch.setattr(S, "THREADS", False)
    _, traces_1, one = replay(rotated_set, "both", stream=True)
    assert set(threads) == {"MainThread"}
    threads.clear()
    monkeypatch.setattr(S, "THREADS", True)
    _, traces_2, two = replay(rotated_set, "both", stream=True)
    assert len(threads) > 10 and set(threads) == {"seatrial-method2"}   # Method 2 did step in its own thread
    assert two["outage_start_ns"] == one["outage_start_ns"] and two["reference"] == one["reference"]
    for name in ("method1", "method2"):
        _exactly_equal(one["methods"][name], two["methods"][name])
        a, b = traces_1[name], traces_2[name]
        assert set(a.series) == set(b.series), name
        for key in a.series:
            assert np.array_equal(a[key].t_ns, b[key].t_ns), (name, key)
            assert a[key].values.dtype == b[key].values.dtype, (name, key)
            assert np.array_equal(a[key].values, b[key].values, equal_nan=a[key].values.dtype.kind == "f"), (name, key)
        assert [(e.t_ns, e.kind, e.text, e.level) for e in a.events] == [(e.t_ns, e.kind, e.text, e.level) for e in b.events]


@pytest.mark.parametrize("first", ["method1", "method2"])
def test_a_failing_method_in_threads_raises_what_one_thread_raises(rotated_set, monkeypatch, first):
    """Both methods failing on later blocks: the error of the step one thread would have run first is raised
    (Method 1's on the block where it fails first, Method 2's when it failed on an earlier block), threads or not."""
    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)
    fails_at = {"method1": 6, "method2": 6}
    fails_at["method2" if first == "method1" else "method1"] = 9

    feeds = {"method1": S._Method1.feed, "method2": S._Method2.feed}

    def failing(name):
        feed = feeds[name]
        count = {"n": 0}

        def f(self, *a, **k):
            count["n"] += 1
            if count["n"] == fails_at[name]:
                raise RuntimeError(f"{name} failed at block {count['n']}")
            return feed(self, *a, **k)
        return f, count

    got = {}
    for threads in (False, True):
        monkeypatch.setattr(S, "THREADS", threads)
        f1, c1 = failing("method1")
        f2, c2 = failing("method2")
        monkeypatch.setattr(S._Method1, "feed", f1)
        monkeypatch.setattr(S._Method2, "feed", f2)
        with pytest.raises(RuntimeError) as err:
            replay(rotated_set, "both", stream=True)
        got[threads] = str(err.value)
        assert c1["n"] >= fails_at["method1"] or c2["n"] >= fails_at["method2"]
    assert got[False] == got[True] == f"{first} failed at block 6"
