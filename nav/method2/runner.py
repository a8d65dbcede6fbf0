"""Method 2 as a state and a step: :func:`init`, :func:`step`, :func:`finish` (and :func:`blocks` to feed it).

``init(config, trial) -> state`` aligns and builds the noise, the aids and
the event table; ``step(state, block) -> (state, outputs)`` runs the
compiled kernel over a :class:`Block` of IMU samples and the events they
close; ``finish(state) -> Trace``. Replay runs one step over the whole
trial; live navigation runs the same step block by block, and blocks of any
length give the same numbers (tests/test_method2_package.py).

Two ways to feed it:

* replay (``init(..., live=False)``): init builds the aids and the event
  table from the whole trial; :func:`blocks` yields ``Block(imu, None)``.
* live (``init(..., live=True)``): the aids and the per-kind times hold only
  the measurements up to the alignment sample; each ``Block(imu, meas)``
  carries the :class:`Measurements` that arrived with its IMU samples, which
  :func:`step` appends to the aids and to the event table (the rule of
  :mod:`.events`, on the IMU samples seen so far). A measurement whose
  closing sample is not in the block yet waits for a later one.

Still taken from the whole trial in both modes (init reads it): the IMU and
DVL noise resolution, the alignment (it may wait for a steady epoch), the
sea-surface height, the DVL reopening count (median ping interval), the
complementary filter (its DVL velocity is interpolated, i.e. looks ahead)
and the trace (:func:`finish`: the smoother and the per-kind series).
"""

from __future__ import annotations

import time
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from nav.complementary import complementary_roll_pitch
from nav.error_model import N_STATES
from nav.kalman import chi2_gate
from nav.measurements.dvl import misalignment_dcm
from nav.method2 import events as events_table
from nav.method2.alignment import Alignment, Inputs, _rel, align, read_inputs
from nav.method2.config import Method2Config, Method2Error, resolve_dvl_noise, resolve_imu_noise, resolve_platform
from nav.method2.kernel import FilterState, ImuBlock, Noise, Outputs, Schedule, run_block
from nav.method2.models import (
    ATTITUDE,
    DVL,
    GNSS_POSITION,
    GNSS_VELOCITY,
    HEADING,
    KINDS,
    N_KINDS,
    NOT_SEEN,
    SURFACE,
    Aids,
)
from nav.method2.monitor import Monitor
from nav.method2.noise import DEG, initial_covariance, process_noise


#: the measurements that arrived in a block (times s from the trial's t0, the fields of
#: :class:`nav.method2.alignment.Inputs`; heading and attitude as the aids hold them), rows in time order
Measurements = namedtuple("Measurements", "gp_t gp_llh gp_sd gv_t gv_v gv_sd dv_t dv_v dv_ok hd_t hd_psi at_t at_rp")
#: a step's input: the IMU samples and the measurements that arrived with them (None: replay, the table init built)
Block = namedtuple("Block", "imu meas")
#: (Measurements field, Aids field) of the arrays a live step appends; the times go to the state's kind_t
_APPEND = (("gp_llh", "gp_llh"), ("gp_sd", "gp_sd"), ("gv_v", "gv_v"), ("gv_sd", "gv_sd"), ("dv_v", "dv_v"),
           ("dv_ok", "dv_ok"), ("hd_psi", "hd_psi"), ("at_rp", "at_rp"))
_TIMES = ((GNSS_POSITION, "gp_t"), (GNSS_VELOCITY, "gv_t"), (DVL, "dv_t"), (HEADING, "hd_t"), (ATTITUDE, "at_t"))


@dataclass
class Method2State:
    """Everything between :func:`init` and :func:`finish`: the set-up, the filter, the outputs so far."""

    config: Method2Config
    trial: object
    outage_start_ns: int | None
    inp: Inputs
    al: Alignment
    noise: Noise
    P0: np.ndarray
    aids: Aids
    events: events_table.Events
    sched: Schedule
    filt: FilterState
    complementary: np.ndarray     # (n, 2) roll, pitch of the complementary filter at every IMU sample
    hd_t: np.ndarray              # gyrocompass times used (s)
    at_t: np.ndarray              # roll/pitch measurement times used (s)
    dvl_reopen_n: int
    next_sample: int              # the next IMU sample a step takes
    outputs: list = field(default_factory=list)
    block_events: list = field(default_factory=list)
    loop_s: float = 0.0
    t_wall: float = 0.0
    imu_noise: dict = field(default_factory=dict)   # the IMU noise used and where it came from
    monitor: Monitor | None = None                  # the innovation consistency monitor (None: off)
    window_open_until: float | None = None          # a monitor window boundary the last block ended before
    live: bool = False                              # measurements come with the blocks (see the module docstring)
    kind_t: dict = field(default_factory=dict)      # live: kind -> the times of the rows the aids hold so far
    imu_t_seen: np.ndarray | None = None            # live: the IMU times up to the last block's end


def _decimate(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample in each 1/rate bin."""
    if t_s.size == 0:
        return np.zeros(0, dtype=np.int64)
    bins = np.floor(t_s * rate_hz + 1e-9).astype(np.int64)
    keep = np.ones(t_s.size, dtype=bool)
    keep[1:] = bins[1:] != bins[:-1]
    return np.nonzero(keep)[0]


def _config(config) -> Method2Config:
    if config is None:
        config = Method2Config()
    elif isinstance(config, dict):
        config = Method2Config.from_dict(config)
    config.validate()
    return config


def init(config, trial, outage_start_ns: int | None = None, live: bool = False) -> Method2State:
    """Align on the trial's GNSS and set the filter up; the state is at the alignment sample.

    ``live``: keep only the measurements up to the alignment sample; the rest
    comes with the blocks (:class:`Block` with :class:`Measurements`).
    """
    t_wall = time.perf_counter()
    config, imu_noise = resolve_imu_noise(_config(config), trial)
    config, dvl_noise = resolve_dvl_noise(config, trial)
    config, platform = resolve_platform(config, trial)
    imu_noise = {**imu_noise, "dvl_sd_mps": dvl_noise["sd_mps"], "dvl_sd_source": dvl_noise["source"], "platform": platform}
    if outage_start_ns is None:
        outage_start_ns = trial.outage_start_ns
    cut_ns = outage_start_ns
    if config.gnss_until_ns is not None:
        cut_ns = config.gnss_until_ns if cut_ns is None else min(cut_ns, config.gnss_until_ns)
    inp = read_inputs(trial, cut_ns, config)
    heading = trial.streams.get("heading")
    al = align(inp, heading, config.alignment_max_turn_rate_deg_s, config.alignment_max_wait_s)
    xe0 = np.zeros(9)
    xe0[8] = inp.mis_dvl[2]
    P0 = initial_covariance(config, inp.gp_sd[al.kp0])

    # gyrocompass heading (decimated) and roll/pitch of the complementary filter as measurements
    if config.heading_aid == "gyrocompass":
        if not heading:
            raise Method2Error("--heading-aid gyrocompass: the trial has no /heading stream")
        ht = _rel(heading.t_ns, inp.t0)
        hv = np.asarray(heading["valid"], bool) & np.isfinite(heading["heading_rad"])
        idx = _decimate(ht, config.gyrocompass_rate_hz)
        idx = idx[hv[idx]]
        hd_t, hd_psi = ht[idx], np.asarray(heading["heading_rad"], float)[idx]
    else:
        hd_t, hd_psi = np.zeros(0), np.zeros(0)
    vb_imu = np.zeros((len(inp.imu_t), 3))
    if inp.dv_t.size and inp.dv_ok.any():
        C_bd, _ = misalignment_dcm(*inp.mis_dvl)
        vb_d = inp.dv_v[inp.dv_ok] @ C_bd.T
        for j in range(3):
            vb_imu[:, j] = np.interp(inp.imu_t, inp.dv_t[inp.dv_ok], np.nan_to_num(vb_d[:, j]))
    cf = complementary_roll_pitch(inp.imu_t, inp.imu_w, inp.imu_f, config.complementary_gain, v_b=vb_imu)
    if config.roll_pitch == "complementary":
        idx = _decimate(inp.imu_t, config.complementary_rate_hz)
        idx = idx[inp.imu_t[idx] > al.t_start]
        at_t, at_rp = inp.imu_t[idx], np.ascontiguousarray(cf[idx])
    else:
        at_t, at_rp = np.zeros(0), np.zeros((0, 2))

    reopen_n = 0
    if config.dvl_gate_reopen_s > 0 and len(inp.dv_t) > 1:
        reopen_n = max(1, int(round(config.dvl_gate_reopen_s / float(np.median(np.diff(inp.dv_t))))))
    gate = np.full(N_KINDS, np.inf)
    gate[GNSS_POSITION] = gate[GNSS_VELOCITY] = chi2_gate(3, config.gnss_gate_probability)
    gate[DVL] = chi2_gate(config.dvl_axes, config.dvl_gate_probability)
    gate[HEADING] = chi2_gate(1, config.gyrocompass_gate_probability)
    reopen = np.zeros(N_KINDS, np.int64)
    reopen[DVL] = reopen_n
    aids = Aids(inp.gp_llh, inp.gp_sd, inp.r_ant, inp.gv_v, inp.gv_sd,
                inp.dv_v, inp.dv_ok, inp.r_dvl, inp.mis_dvl, np.asarray(config.dvl_sd_mps, float), int(config.dvl_axes),
                al.h_ref, float(config.surface_height_sd_m), float(config.surface_vertical_velocity_sd_mps),
                hd_psi, config.gyrocompass_sd_deg * DEG, at_rp, config.complementary_sd_deg * DEG,
                gate, reopen, np.array([k.unusable_status for k in KINDS], np.int64))
    kinds = [(GNSS_POSITION, inp.gp_t), (GNSS_VELOCITY, inp.gv_t), (DVL, inp.dv_t), (HEADING, hd_t), (ATTITUDE, at_t)]
    if config.surface_constraint:
        kinds.append((SURFACE, inp.dv_t))
    ev = events_table.build(inp.imu_t, al.i0, kinds, SURFACE if config.surface_constraint else DVL)

    n_prop = max(1, round(1.0 / (config.propagation_hz * inp.dt_nom)))
    n_outstep = max(1, round(1.0 / (config.output_hz * inp.dt_nom)))
    filt = FilterState(np.concatenate([al.q0, al.v0, [al.lat0, al.lon0, al.h0]]).astype(float), xe0, P0.copy(),
                       np.eye(N_STATES), np.zeros((2, 3)), np.zeros(3), np.zeros((4, 3)), np.zeros(4),
                       np.array([0.0, inp.imu_t[al.i0]]), np.array([0, 1], np.int64), np.zeros(N_KINDS, np.int64))
    state = Method2State(config, trial, outage_start_ns, inp, al, process_noise(config), P0, aids, ev,
                        Schedule(al.i0, n_prop, n_outstep, bool(config.smooth)), filt, cf, hd_t, at_t, reopen_n,
                        al.i0 + 1, t_wall=t_wall, imu_noise=imu_noise,
                        monitor=Monitor(config.nis_window_s, config.nis_probability, config.nis_max_inflation,
                                        config.nis_act_ratio, gate)
                        if config.nis_monitor else None)
    if live:
        state.live = True
        _keep_up_to_alignment(state)
    return state


def _prefix(t: np.ndarray, t_end: float) -> int:
    """How many leading rows of ``t`` are at or before ``t_end``."""
    return int(np.sum(np.logical_and.accumulate(np.asarray(t) <= t_end))) if len(t) else 0


def _keep_up_to_alignment(state: Method2State) -> None:
    """Live: the aids, kind times and event table cut to the measurements at or before the alignment sample."""
    inp, i0 = state.inp, state.al.i0
    t_al = float(inp.imu_t[i0])
    times = {GNSS_POSITION: inp.gp_t, GNSS_VELOCITY: inp.gv_t, DVL: inp.dv_t, HEADING: state.hd_t,
             ATTITUDE: state.at_t}
    n = {k: _prefix(t, t_al) for k, t in times.items()}
    rows = {"gp_llh": GNSS_POSITION, "gp_sd": GNSS_POSITION, "gv_v": GNSS_VELOCITY, "gv_sd": GNSS_VELOCITY,
            "dv_v": DVL, "dv_ok": DVL, "hd_psi": HEADING, "at_rp": ATTITUDE}
    cut = {f: np.ascontiguousarray(getattr(state.aids, f)[:n[k]]) for f, k in rows.items()}
    state.aids = state.aids._replace(**cut)
    state.kind_t = {k: np.asarray(t[:n[k]], float) for k, t in times.items()}
    state.imu_t_seen = np.asarray(inp.imu_t[:i0 + 1], float)
    state.events = _table(state)


def _table(state: Method2State) -> events_table.Events:
    """Live: the event table of the rows held so far on the IMU samples seen so far (the rule of :mod:`.events`)."""
    kt, surface = state.kind_t, state.config.surface_constraint
    kinds = [(k, kt[k]) for k in (GNSS_POSITION, GNSS_VELOCITY, DVL, HEADING, ATTITUDE)]
    if surface:
        kinds.append((SURFACE, kt[DVL]))
    return events_table.build(state.imu_t_seen, state.al.i0, kinds, SURFACE if surface else DVL)


def _take(state: Method2State, imu: ImuBlock, meas: Measurements) -> events_table.Events:
    """Live: append a block's measurements to the aids and its IMU times; the events the block's samples close."""
    a = state.aids
    new = {m: np.asarray(getattr(meas, m)).reshape((-1,) + getattr(a, f).shape[1:]) for m, f in _APPEND}
    n_t = {f: len(np.asarray(getattr(meas, f))) for _, f in _TIMES}
    for m, rows in new.items():
        t_field = {"g": "gp_t" if m.startswith("gp") else "gv_t", "d": "dv_t", "h": "hd_t", "a": "at_t"}[m[0]]
        if len(rows) != n_t[t_field]:
            raise ValueError(f"step: Measurements.{m} has {len(rows)} rows, {t_field} {n_t[t_field]}")
    # a kind's sd scaled by the consistency monitor so far: the rows arriving now get the same scalings, in order
    for kind, s in (state.monitor.sd_scales if state.monitor is not None else []):
        if kind == GNSS_POSITION:
            new["gp_sd"] = new["gp_sd"] * s
        elif kind == GNSS_VELOCITY:
            new["gv_sd"] = new["gv_sd"] * s
    grown = {f: np.ascontiguousarray(np.concatenate([getattr(a, f), new[m].astype(getattr(a, f).dtype)]))
             for m, f in _APPEND}
    state.aids = a._replace(**grown)
    for kind, f in _TIMES:
        state.kind_t[kind] = np.concatenate([state.kind_t[kind], np.asarray(getattr(meas, f), float)])
    state.imu_t_seen = np.concatenate([state.imu_t_seen, imu.t])
    state.events = _table(state)
    return events_table.between(state.events, imu.i_first, imu.i_first + len(imu.t) - 1)


def _allocate(n_samples: int, ev: events_table.Events, sched: Schedule) -> Outputs:
    n_out = n_samples // sched.n_outstep + 2
    n_ev = len(ev.t)
    n_snap = int(np.sum(ev.snap))
    n_s = n_ev + 2 if sched.smooth else 1
    return Outputs(np.zeros(n_out), np.zeros((n_out, 9)), np.zeros((n_out, 9)), np.zeros((n_out, N_STATES)),
                   np.full((n_ev, 3), np.nan), np.full((n_ev, 3), np.nan), np.full(n_ev, np.nan),
                   np.full(n_ev, NOT_SEEN, np.int64), np.full((n_ev, 3), np.nan),
                   np.full((n_snap, 15), np.nan), np.full((n_snap, 4), np.nan), np.full((n_snap, N_STATES, N_STATES), np.nan),
                   np.zeros(n_s), np.zeros((n_s, N_STATES, N_STATES)), np.zeros((n_s, N_STATES, N_STATES)),
                   np.zeros((n_s, N_STATES, N_STATES)), np.zeros((n_s, N_STATES)), np.zeros((n_s, 4)),
                   np.zeros((n_s, 6)), np.zeros((n_s, 9)), np.zeros(3, np.int64))


def _run_kernel(state: Method2State, imu: ImuBlock, ev: events_table.Events) -> Outputs:
    out = _allocate(len(imu.t), ev, state.sched)
    t = time.perf_counter()
    run_block(imu, state.filt, state.sched, state.noise, state.aids, ev, out)
    state.loop_s += time.perf_counter() - t
    n_out, n_snap, n_s = (int(c) for c in out.counts)
    return out._replace(t=out.t[:n_out], nav=out.nav[:n_out], xe=out.xe[:n_out], pd=out.pd[:n_out],
                        c_nav=out.c_nav[:n_snap], c_q=out.c_q[:n_snap], c_P=out.c_P[:n_snap],
                        **{f: getattr(out, f)[:n_s] for f in ("s_t", "s_Pm", "s_Pp", "s_Phi", "s_dx", "s_q", "s_nav", "s_xe")})


def _window_cuts(state: Method2State, imu: ImuBlock) -> list[int]:
    """Offsets in ``imu`` after which a monitor window closes (the last sample before each multiple of window_s)."""
    mon = state.monitor
    if mon is None or len(imu.t) == 0:
        return []
    w = mon.window_s
    k = np.floor(imu.t / w).astype(np.int64)
    return [int(j) for j in np.nonzero(k[1:] != k[:-1])[0]]


def step(state: Method2State, block: Block) -> tuple[Method2State, Outputs]:
    """Run the filter over ``block.imu`` (the samples after the last step's) and the events they close.

    Replay (``block.meas`` None): the events are those of init's table.
    Live: ``block.meas`` (:class:`Measurements`) are appended first; the
    events are those the block's samples close, of the measurements so far.

    With the consistency monitor on (:mod:`.monitor`) the block is run in
    pieces ending at the monitor's window boundaries, where the window's NIS
    is checked (and the covariance inflated on an alarm): the same pieces
    whatever the block length.
    """
    imu = block.imu
    if imu.i_first != state.next_sample:
        raise ValueError(f"step: the block starts at IMU sample {imu.i_first}, the filter is at {state.next_sample}")
    if block.meas is None:
        if state.live:
            raise ValueError("step: a live state needs the block's measurements (Block(imu, Measurements))")
        ev = events_table.between(state.events, imu.i_first, imu.i_first + len(imu.t) - 1)
    else:
        if not state.live:
            raise ValueError("step: measurements given to a replay state (init(..., live=True) takes them)")
        ev = _take(state, imu, block.meas)
    cuts = _window_cuts(state, imu)
    # the first window closes only at a boundary the previous step left open: a cut at the end of the
    # previous block is taken at the start of this one (the sample before imu.t[0])
    pending = state.window_open_until is not None and imu.t[0] >= state.window_open_until
    if pending:
        state.aids = state.monitor.close_window(state.window_open_until, state.filt.P, state.aids)
        state.window_open_until = None
    outs, evs = [], []
    a = 0
    for c in cuts + [len(imu.t) - 1]:
        b = c + 1
        if b <= a:
            continue
        sub = ImuBlock(imu.t[a:b], imu.w[a:b], imu.f[a:b], imu.i_first + a, imu.final and b == len(imu.t))
        sev = events_table.between(ev, sub.i_first, sub.i_first + b - a - 1)
        out = _run_kernel(state, sub, sev)
        outs.append(out)
        evs.append(sev)
        if state.monitor is not None:
            state.monitor.add(sev, out, state.aids)
            if c in cuts:
                t_end = float((np.floor(imu.t[c] / state.monitor.window_s) + 1) * state.monitor.window_s)
                state.aids = state.monitor.close_window(t_end, state.filt.P, state.aids)
        a = b
    if state.monitor is not None and not imu.final:
        # a window boundary between this block's last sample and the next block's first closes there
        state.window_open_until = float((np.floor(imu.t[-1] / state.monitor.window_s) + 1) * state.monitor.window_s)
    state.next_sample = imu.i_first + len(imu.t)
    state.outputs.extend(outs)
    state.block_events.extend(evs)
    if len(outs) == 1:
        return state, outs[0]
    return state, Outputs(*(np.concatenate([getattr(o, f) for o in outs]) if f != "counts" else sum(o.counts for o in outs)
                            for f in Outputs._fields))


def blocks(state: Method2State, block_s: float | None = None):
    """Replay: ``Block(imu, None)`` over the rest of the trial in blocks of ``block_s`` seconds (None: one block)."""
    inp, n = state.inp, len(state.inp.imu_t)
    size = n if block_s is None else max(1, round(block_s / inp.dt_nom))
    a = state.next_sample
    while a < n:
        b = min(n, a + size)
        imu = ImuBlock(inp.imu_t[a:b], inp.imu_w[a:b], inp.imu_f[a:b], a, b == n)
        yield Block(imu, None)
        a = b


def finish(state: Method2State):
    """The :class:`nav.trace.Trace` of the run so far (after the last step)."""
    from nav.method2.trace import build

    if len(state.outputs) == 1:
        return build(state, state.block_events[0], state.outputs[0])
    ev = events_table.Events(*(np.concatenate([getattr(e, f) for e in state.block_events])
                               for f in events_table.Events._fields))
    out = Outputs(*(np.concatenate([getattr(o, f) for o in state.outputs]) if f != "counts"
                    else sum(o.counts for o in state.outputs) for f in Outputs._fields))
    return build(state, ev, out)
