"""Method 1 as a state and a step: blocks of any size give the batch result, and a block's outputs are causal.

On the short simulated tokyo-bay trial (seed 1: GNSS leg + 15 min of outage).
``run()`` is ``init`` + one ``step`` over the outage + ``finish``; here the
same trial is fed in blocks of 1 s, 60 s and at seeded random boundaries, and
cut short after a block to show that what a block gives out does not depend
on the data after it (beyond the stated latency).
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import dzupt, method1, replay, speed_kf
from nav.dataset import Trial

RTOL = 1e-9
KEYS = ("lat_rad", "lon_rad", "ned_m", "heading_rad", "course_rad", "speed_mps", "bias_rad_s", "slip_rad")


@pytest.fixture(scope="module")
def seen(sim_result):
    from tests.conftest import SHORT_TRIAL_S

    trial = sim_result("tokyo-bay", 1, SHORT_TRIAL_S).as_trial()
    out = replay.resolve_outage_start(trial, None)
    return replay.blind(trial, out), out


def _in_blocks(trial: Trial, outage_start_ns: int, edges_ns, config=None, finish=True):
    """init on the leg, one step per block [edges[i], edges[i+1]), finish; the outputs of every block."""
    state = method1.init(config, trial, outage_start_ns)
    outs = []
    for a, b in zip(edges_ns[:-1], edges_ns[1:]):
        state, out = method1.step(state, method1.after(trial, int(a), int(b)))
        outs.append((int(b), out))
    trace = None
    if finish:
        out, trace = method1.finish(state)
        outs.append((None, out))
    return state, outs, trace


def _edges(trial, outage_start_ns, every_s=None, rng=None):
    end = int(trial.imu.t_ns[-1]) + 1
    if every_s is not None:
        inner = np.arange(outage_start_ns, end, int(every_s * 1e9), dtype=np.int64)[1:]
    else:
        inner = np.sort(rng.integers(outage_start_ns + 1, end, size=300))
    return np.concatenate([[outage_start_ns], inner, [end]])


def _joined(outs):
    return {k: np.concatenate([o[k] for _, o in outs]) for k in ("t_ns",) + KEYS}


def _assert_same_trace(a, b):
    assert set(a.series) == set(b.series)
    for name in a.series:
        np.testing.assert_array_equal(a[name].t_ns, b[name].t_ns, err_msg=name)
        np.testing.assert_allclose(a[name].values, b[name].values, rtol=RTOL, atol=1e-12, err_msg=name)
    assert [(e.t_ns, e.kind, e.text) for e in sorted(a.events, key=lambda e: (e.t_ns, e.kind, e.text))] == \
           [(e.t_ns, e.kind, e.text) for e in sorted(b.events, key=lambda e: (e.t_ns, e.kind, e.text))]
    for k in ("initial_heading_deg", "initial_bias_deg_s", "slip_gain_s", "dzupt_updates", "dvl_rejected",
              "ship_model_applied"):
        assert a.summary[k] == pytest.approx(b.summary[k], rel=RTOL)


@pytest.fixture(scope="module")
def one_block(seen):
    trial, out = seen
    return _in_blocks(trial, out, _edges(trial, out, every_s=1e6))


def test_run_is_init_one_step_finish(seen, one_block):
    trial, out = seen
    _assert_same_trace(method1.run(trial, out), one_block[2])
    _, outs, trace = one_block
    o = _joined(outs)          # the outputs are the solution at the trace epochs, every one once
    np.testing.assert_array_equal(o["t_ns"], trace["solution/lat_rad"].t_ns)
    for k in ("lat_rad", "lon_rad", "heading_rad", "course_rad", "speed_mps"):
        np.testing.assert_array_equal(o[k], trace[f"solution/{k}"].values)
    np.testing.assert_array_equal(o["ned_m"], trace["position/ned_m"].values)
    t_out = trial.imu.t_ns[trial.imu.t_ns >= out]
    assert o["t_ns"][0] == t_out[0] and o["t_ns"][-1] == t_out[-1]
    assert np.all(np.diff(o["t_ns"])[:-1] == 100_000_000)      # 10 Hz (trace_rate_hz) from the 100 Hz IMU
    # the resumed loops are the batch functions' (DZUPT, the speed filter), to the bit
    st = one_block[0]
    h = dzupt.integrate_heading(st.t_out, st.wz[st.i0:], st.heading0, st.bias0, st.cfg)
    np.testing.assert_array_equal(st.psi_g.a, h.heading_unwrapped_rad)
    s = speed_kf.run_speed_kf_steps(st.kf_t, st.a_k.a - st.acc_offset, st.w_k.a[:, 2], st.dvl_t_g.a,
                                    st.v_ref_g.a[:, :2], st.cfg)
    np.testing.assert_array_equal(st.kf_xs.a, s.x)
    iu = np.triu_indices(4)                                  # the state keeps the upper triangle (symmetric P)
    np.testing.assert_array_equal(st.kf_Ps.a, s.P[:, iu[0], iu[1]])
    np.testing.assert_array_equal(st.kf_inno.a, s.dvl_innovation)


@pytest.mark.parametrize("blocks", ["1s", "60s", "random"])
def test_blocks_give_the_one_block_result(seen, one_block, blocks):
    trial, out = seen
    edges = _edges(trial, out, rng=np.random.default_rng(7)) if blocks == "random" else \
        _edges(trial, out, every_s=float(blocks[:-1]))
    _, outs, trace = _in_blocks(trial, out, edges)
    _assert_same_trace(trace, one_block[2])
    a, b = _joined(outs), _joined(one_block[1])
    np.testing.assert_array_equal(a["t_ns"], b["t_ns"])
    for k in KEYS:
        np.testing.assert_allclose(a[k], b[k], rtol=RTOL, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("config", [{"crab_update": True}, {"current": "crab"}, {"drift": "dvl"},
                                    {"dzupt_average": "window", "slip_lag_s": 0.0}])
def test_blocks_give_the_one_block_result_in_other_modes(seen, config):
    trial, out = seen
    one = _in_blocks(trial, out, _edges(trial, out, every_s=1e6), config)
    many = _in_blocks(trial, out, _edges(trial, out, rng=np.random.default_rng(11)), config)
    _assert_same_trace(many[2], one[2])


def _cut(trial: Trial, end_ns: int) -> Trial:
    """The trial as it stood at ``end_ns``: IMU and DVL rows after it not yet recorded."""
    streams = {n: (s.between(None, end_ns) if n in ("imu", "dvl") else s) for n, s in trial.streams.items()}
    return Trial(streams=streams, info=trial.info, annotations=trial.annotations, config_toml=trial.config_toml,
                 path=trial.path)


@pytest.mark.parametrize("after_s", [0.5, 3.0, 200.0, 437.3])
def test_a_block_does_not_look_past_its_end(seen, one_block, after_s):
    """What a block gives out is final, reaches its end less the latency, and is what the data up to its end give."""
    trial, out = seen
    full = _joined(one_block[1])
    end = out + int(after_s * 1e9)
    edges = np.concatenate([_edges(trial, out, every_s=1.0), [end]])
    edges = np.unique(edges[edges <= end])
    state, outs, _ = _in_blocks(trial, out, edges, finish=False)
    latency = method1.latency_ns(state)
    assert latency <= 5.25e9        # the 5 s interpolation gap + 50 ms, a 0.1 s step, a 0.1 s trace epoch
    got = _joined(outs)
    # final: the same numbers as the whole run gives for those samples
    n = len(got["t_ns"])
    np.testing.assert_array_equal(got["t_ns"], full["t_ns"][:n])
    for k in KEYS:
        np.testing.assert_allclose(got[k], full[k][:n], rtol=RTOL, atol=1e-12, err_msg=k)
    # and the outputs reach the end of the data less the latency (here the next 1 Hz ping: about 1 s)
    if after_s > 2.0:
        assert got["t_ns"][-1] >= end - latency
        assert got["t_ns"][-1] >= end - 1.25e9
    # the data after the block's end do not matter: the trial cut there, run to the end, agrees
    cut = _cut(trial, end)
    _, outs_cut, _ = _in_blocks(cut, out, [out, end], finish=True)
    c = _joined(outs_cut)
    m = int(np.sum(c["t_ns"] <= end - 1.25e9))    # within the latency bound: the 1 Hz ping, 50 ms, a step, an epoch
    if after_s > 2.0:
        assert m > 0
    np.testing.assert_array_equal(c["t_ns"][:m], full["t_ns"][:m])
    for k in KEYS:
        np.testing.assert_allclose(c[k][:m], full[k][:m], rtol=RTOL, atol=1e-12, err_msg=k)


def test_a_block_must_follow_the_last(seen):
    trial, out = seen
    state = method1.init(None, trial, out)
    state, _ = method1.step(state, method1.after(trial, out, out + 10_000_000_000))
    with pytest.raises(ValueError, match="must follow"):
        method1.step(state, method1.after(trial, out + 5_000_000_000, out + 20_000_000_000))


def test_bottom_lock_loss_in_blocks():
    """A minute without bottom lock: the blocks still give the one-block result, and the outputs do not stall
    for the minute (a step waits at most ``dvl_interp_max_gap_s`` for the next ping, then holds the last)."""
    from tests.test_method1_analytic import T0, make_trial

    trial = make_trial(duration_s=900.0, outage_s=600.0, dvl_noise=0.05, seed=2)
    lock = trial.dvl["bottom_lock"]
    t_s = (trial.dvl.t_ns - T0) * 1e-9
    lock[(t_s > 700) & (t_s < 760)] = False
    trial.dvl["v_d"][~lock] = 0.0
    out, cfg = trial.outage_start_ns, {"slip": False}
    end = int(trial.imu.t_ns[-1]) + 1
    one = _in_blocks(trial, out, [out, end], cfg)
    edges = np.concatenate([np.arange(out, end, 1_000_000_000), [end]])
    state, outs, trace = _in_blocks(trial, out, edges, cfg)
    _assert_same_trace(trace, one[2])
    latency = method1.latency_ns(state)
    last, lags = None, []
    for b, o in outs[:-1]:
        last = o["t_ns"][-1] if len(o["t_ns"]) else last
        if b > out + 2_000_000_000:      # the outputs trail the data by no more than the latency, in the gap too
            assert last >= b - latency
            lags.append(b - last)
    lags = np.array(lags) * 1e-9
    assert np.sum(lags > 4.0) >= 1 and np.max(lags) <= 5.25       # the wait for a ping that does not come
    assert np.median(lags) <= 1.25                                # else the next 1 Hz ping, a step, an epoch


def test_blocks_on_an_irregular_imu(seen):
    """IMU times with jitter (the smoothing windows then go by time, not by sample count): blocks = one block."""
    trial, out = seen
    rng = np.random.default_rng(3)
    imu = dict(trial.imu.items())
    imu["t_ns"] = imu["t_ns"] + rng.integers(-2_000_000, 2_000_000, len(imu["t_ns"]))    # +/- 2 ms on 10 ms
    streams = {**trial.streams, "imu": type(trial.imu)(imu)}
    jittered = Trial(streams=streams, info=trial.info, annotations=trial.annotations, config_toml=trial.config_toml,
                     path=trial.path)
    state = method1.init(None, jittered, out)
    assert state.smooth_w == 0                       # judged irregular: DZUPT smooths over 10 s of time
    one = _in_blocks(jittered, out, _edges(jittered, out, every_s=1e6))
    many = _in_blocks(jittered, out, _edges(jittered, out, rng=np.random.default_rng(5)))
    _assert_same_trace(many[2], one[2])
    assert one[2].summary["dzupt_updates"] > 0
    # the resumed DZUPT loop and its time-window smoothing are the batch integration's (dzupt.integrate_heading)
    st = one[0]
    h = dzupt.integrate_heading(st.t_out, st.wz[st.i0:], st.heading0, st.bias0, st.cfg)
    np.testing.assert_array_equal(st.psi_g.a, h.heading_unwrapped_rad)
    np.testing.assert_array_equal(st.out_hrate.a, h.rate_rad_s[st.out_sel.a])   # the rate kept: the trace epochs'
    assert len(st.out_hrate) < len(st.psi_g) // 5


def test_the_leg_is_the_last_gnss_leg_s_before_the_outage(seen, one_block):
    """``gnss_leg_s``: the calibrations read the last that many seconds of the GNSS leg, every stream cut there."""
    import dataclasses

    trial, out = seen
    leg_s = 300.0                       # half the short trial's 600 s leg
    t_from = out - int(leg_s * 1e9)
    cut = dataclasses.replace(trial, streams={n: s.between(t_from, None) for n, s in trial.streams.items()})
    windowed = method1.run(trial, out, {"gnss_leg_s": leg_s})
    _assert_same_trace(windowed, method1.run(cut, out, {"gnss_leg_s": 0.0}))
    assert windowed["direction_kf/direction_rad"].t_ns[0] >= t_from
    # a window longer than the leg, and 0, are the whole leg (the default 3600 s on this trial)
    _assert_same_trace(method1.run(trial, out, {"gnss_leg_s": 0.0}), one_block[2])
    _assert_same_trace(method1.run(trial, out, {"gnss_leg_s": 5000.0}), one_block[2])
    assert one_block[2]["direction_kf/direction_rad"].t_ns[0] < t_from
    with pytest.raises(ValueError, match="gnss_leg_s"):
        method1.run(trial, out, {"gnss_leg_s": -1.0})
