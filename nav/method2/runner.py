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

Causal in both modes, so that live navigation is what replay would do on
the file up to that moment: the alignment is taken on the data up to a whole
second (``INIT_GRID_S``) from the first IMU sample, the first at which it is
settled (a steady epoch at least ``INIT_SETTLE_S`` back, or the wait for one
over, :func:`_causal_alignment`); the sea-surface height, the nominal IMU
interval and the DVL reopening count (median ping interval) come from that
same prefix; the complementary filter holds the last valid DVL ping (it does
not interpolate to the next). The noise resolution reads the metadata only.
Live, the trace (:func:`finish`) is built from the trial the live runner
holds at the end (the state's ``trial``, replaced by the caller).
The caller of a live step brings the gyrocompass and complementary roll/pitch
rows as init would decimate them, or sets ``state.derive_attitude`` and the
step takes the roll/pitch rows from its own complementary filter
(:mod:`nav.live` does that, and brings the gyrocompass rows).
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
    live_closed: dict = field(default_factory=dict)  # live: per slot the rows placed in the event table
    live_last_i: dict = field(default_factory=dict)  # live: per slot the last closing sample
    live_last_t: float = 0.0                         # live: the time of the last sample stepped (s)
    cf_parts: list = field(default_factory=list)     # live: the complementary filter's rows, block by block
    cf_last_w: np.ndarray | None = None              # live: the last IMU sample (the filter continues from it)
    cf_last_f: np.ndarray | None = None
    derive_attitude: bool = False                    # live: the step takes its complementary roll/pitch rows itself
    live_grow: dict = field(default_factory=dict)    # live: the growing buffers behind the aids and kind times
    live_dvl_from: int = 0                           # live: a valid DVL row at or before the last sample stepped
    spill: object = None                             # the block replay's nav.spill.Spill (the trace's big arrays)


#: the alignment is tried on the data up to each whole second of this from the first IMU sample (s)
INIT_GRID_S = 1.0
#: ... and taken at the first prefix whose steady epoch lies this far back (s): what it looks ahead at is in
INIT_SETTLE_S = 10.0


def _trial_until(trial, end_ns: int):
    """The trial's rows at or before ``end_ns``, every stream."""
    import dataclasses

    return dataclasses.replace(trial, streams={n: s.between(None, end_ns + 1) for n, s in trial.streams.items()})


def _causal_alignment(config: Method2Config, trial, cut_ns, inp: Inputs, horizon_ns: int | None):
    """(inputs of the prefix, alignment) on the first settled prefix of the trial (module docstring).

    ``inp``: the inputs of all of ``trial``. ``horizon_ns``: the data are
    complete up to here (live); None when do not settle it (then None is
    returned); None: the trial is whole (replay), and when no prefix settles
    the alignment is taken on all of it.
    """
    t_first = max(inp.gp_t[0], inp.gv_t[0], inp.imu_t[0] + 1.0)
    k = int(np.ceil((t_first + INIT_SETTLE_S) / INIT_GRID_S - 1e-9))
    end_ns = int(trial.end_ns)
    heading_all = trial.streams.get("heading")
    while True:
        t_ns = inp.t0 + round(k * INIT_GRID_S * 1e9)
        if horizon_ns is not None and t_ns > horizon_ns:
            return None
        if t_ns >= end_ns:
            break
        part = _trial_until(trial, t_ns)
        try:
            inp_p = read_inputs(part, cut_ns, config)
            al = align(inp_p, part.streams.get("heading"), config.alignment_max_turn_rate_deg_s,
                       config.alignment_max_wait_s)
        except Method2Error:
            inp_p = al = None
        T = k * INIT_GRID_S
        if al is not None and ((al.steady and al.t_start + INIT_SETTLE_S <= T)
                               or T >= t_first + config.alignment_max_wait_s + INIT_SETTLE_S):
            return inp_p, al
        k += 1
    if horizon_ns is not None and horizon_ns < end_ns:
        return None
    return inp, align(inp, heading_all, config.alignment_max_turn_rate_deg_s, config.alignment_max_wait_s)


def _dvl_held_b(imu_t: np.ndarray, dv_t: np.ndarray, dv_v: np.ndarray, dv_ok: np.ndarray, mis_dvl) -> np.ndarray:
    """(n, 3) the last valid DVL ping's velocity in b at or before each IMU time, zero before the first (causal)."""
    out = np.zeros((len(imu_t), 3))
    if not (len(dv_t) and np.any(dv_ok)):
        return out
    C_bd, _ = misalignment_dcm(*mis_dvl)
    vb = np.nan_to_num(dv_v[dv_ok] @ C_bd.T)
    k = np.searchsorted(dv_t[dv_ok], imu_t, side="right") - 1
    has = k >= 0
    out[has] = vb[k[has]]
    return out


def _decimate(t_s: np.ndarray, rate_hz: float, rows: int = 1 << 20) -> np.ndarray:
    """Indices of the first sample in each 1/rate bin (over pieces of ``rows`` samples, each with the one before
    it: a day of 100 Hz times costs a piece's temporaries, the same indices)."""
    if t_s.size == 0:
        return np.zeros(0, dtype=np.int64)
    from nav.spill import release_mapped

    parts = []
    for a in range(0, t_s.size, rows):
        lo = max(a - 1, 0)
        bins = np.floor(t_s[lo:a + rows] * rate_hz + 1e-9).astype(np.int64)
        keep = np.ones(bins.size, dtype=bool)
        keep[1:] = bins[1:] != bins[:-1]
        parts.append(np.nonzero(keep[a - lo:])[0] + a)
        release_mapped()          # t_s on disk (the block replay's): the pages of this piece let go
    return np.concatenate(parts)


def _config(config) -> Method2Config:
    if config is None:
        config = Method2Config()
    elif isinstance(config, dict):
        config = Method2Config.from_dict(config)
    config.validate()
    return config


def init(config, trial, outage_start_ns: int | None = None, live: bool = False,
         horizon_ns: int | None = None) -> Method2State | None:
    """Align on the trial's GNSS and set the filter up; the state is at the alignment sample.

    ``live``: keep only the measurements up to the alignment sample; the rest
    comes with the blocks (:class:`Block` with :class:`Measurements`).
    ``horizon_ns`` (live): the trial so far is complete up to this time; None
    is returned while the alignment is not settled on it (try again later).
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
    found = _causal_alignment(config, trial, cut_ns, inp, horizon_ns if live else None)
    if found is None:
        return None
    inp_p, al = found
    inp.dt_nom = inp_p.dt_nom      # the nominal interval, as the prefix had it
    xe0 = np.zeros(N_STATES - 9)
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
    vb_imu = _dvl_held_b(inp.imu_t, inp.dv_t, inp.dv_v, inp.dv_ok, inp.mis_dvl)
    cf = complementary_roll_pitch(inp.imu_t, inp.imu_w, inp.imu_f, config.complementary_gain, v_b=vb_imu)
    if config.roll_pitch == "complementary":
        idx = _decimate(inp.imu_t, config.complementary_rate_hz)
        idx = idx[inp.imu_t[idx] > al.t_start]
        at_t, at_rp = inp.imu_t[idx], np.ascontiguousarray(cf[idx])
    else:
        at_t, at_rp = np.zeros(0), np.zeros((0, 2))

    reopen_n = 0
    if config.dvl_gate_reopen_s > 0 and len(inp_p.dv_t) > 1:   # the ping interval of the alignment's prefix
        reopen_n = max(1, int(round(config.dvl_gate_reopen_s / float(np.median(np.diff(inp_p.dv_t))))))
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
                gate, reopen, np.array([k.unusable_status for k in KINDS], np.int64), bool(config.dvl_skip_held))
    kinds = [(GNSS_POSITION, inp.gp_t), (GNSS_VELOCITY, inp.gv_t), (DVL, inp.dv_t), (HEADING, hd_t), (ATTITUDE, at_t)]
    if config.surface_constraint:
        kinds.append((SURFACE, inp.dv_t))
    ev = events_table.build(inp.imu_t, al.i0, kinds, SURFACE if config.surface_constraint else DVL)

    n_prop = max(1, round(1.0 / (config.propagation_hz * inp.dt_nom)))
    n_outstep = max(1, round(1.0 / (config.output_hz * inp.dt_nom)))
    filt = FilterState(np.concatenate([al.q0, al.v0, [al.lat0, al.lon0, al.h0]]).astype(float), xe0, P0.copy(),
                       np.eye(N_STATES), np.zeros((2, 3)), np.zeros(8), np.zeros((4, 3)), np.zeros(4),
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
    imu_t = np.asarray(inp.imu_t[:i0 + 1], float)
    state.events = _table(state, imu_t)
    # where the incremental table stands (:func:`_close`): per slot (a kind; the sea surface on the DVL's rows)
    # the rows placed (the leading rows before the alignment sample are skipped) and the last closing sample
    state.live_closed = {k: int(np.sum(np.logical_and.accumulate(state.kind_t[_ROWS_OF.get(k, k)] < t_al)))
                         for k in _slots(state)}
    state.live_last_i = {k: -1 for k in _slots(state)}
    state.live_last_t = t_al
    # the complementary filter up to the alignment sample, continued block by block
    state.cf_parts = [state.complementary[:i0 + 1]]
    state.cf_last_w, state.cf_last_f = inp.imu_w[i0:i0 + 1], inp.imu_f[i0:i0 + 1]
    state.complementary = None


#: a slot whose rows are another kind's (the sea-surface constraint goes with each DVL ping)
_ROWS_OF = {SURFACE: DVL}


def _slots(state: Method2State) -> tuple[int, ...]:
    base = (GNSS_POSITION, GNSS_VELOCITY, DVL, HEADING, ATTITUDE)
    return base + (SURFACE,) if state.config.surface_constraint else base


def _table(state: Method2State, imu_t: np.ndarray) -> events_table.Events:
    """Live: the event table of the rows held so far on the IMU samples ``imu_t`` (the rule of :mod:`.events`)."""
    kt, surface = state.kind_t, state.config.surface_constraint
    kinds = [(k, kt[k]) for k in (GNSS_POSITION, GNSS_VELOCITY, DVL, HEADING, ATTITUDE)]
    if surface:
        kinds.append((SURFACE, kt[DVL]))
    return events_table.build(imu_t, state.al.i0, kinds, SURFACE if surface else DVL)


def _close(state: Method2State, imu: ImuBlock) -> events_table.Events:
    """Live: the events the block's samples close, placed as :func:`events_table.build` on all would place them.

    A kind's rows are taken in order, each at the first sample the filter
    steps over (``dt > 0``) at or after its time, never before the row
    before it; only the rows not placed yet are looked at (a block's cost
    does not grow with the trial).
    """
    never = np.iinfo(np.int64).max
    stepped = np.nonzero(np.diff(np.concatenate([[state.live_last_t], imu.t])) > 0.0)[0]  # offsets in the block
    s_t = imu.t[stepped]
    cols = {"t": [], "i": [], "kind": [], "row": []}
    for kind in _slots(state):
        placed = state.live_closed[kind]
        t = state.kind_t[_ROWS_OF.get(kind, kind)][placed:]
        if not len(t) or not len(s_t):
            continue
        j = np.searchsorted(s_t, t, side="left")
        i = np.where(j < len(s_t), imu.i_first + stepped[np.minimum(j, len(s_t) - 1)], never)
        i = np.maximum.accumulate(np.maximum(i, state.live_last_i[kind]))
        n_new = int(np.sum(i < never))
        if not n_new:
            continue
        cols["t"].append(t[:n_new])
        cols["i"].append(i[:n_new])
        cols["kind"].append(np.full(n_new, kind, np.int64))
        cols["row"].append(np.arange(placed, placed + n_new, dtype=np.int64))
        state.live_closed[kind] = placed + n_new
        state.live_last_i[kind] = int(i[n_new - 1])
    state.live_last_t = float(imu.t[-1])
    if not cols["t"]:
        return events_table.Events(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                                   np.zeros(0, bool))
    t, i, kind, row = (np.concatenate(cols[c]) for c in ("t", "i", "kind", "row"))
    order = np.array([k.order for k in KINDS], np.int64)[kind]
    o = np.lexsort((kind, row, order, i))
    snap = SURFACE if state.config.surface_constraint else DVL
    return events_table.Events(np.ascontiguousarray(t[o]), i[o], kind[o], row[o], kind[o] == snap)


def _grown(state: Method2State, key, held: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``held`` (an aids field or kind times, rows so far) with ``rows`` appended: a view of a buffer whose capacity
    doubles, so that a block costs its own rows, not the trial's (``np.concatenate`` of the whole every block was
    quadratic in the trial's length). The buffer is written in place only past the rows any view of it shows and
    only by the state that grew it (a copied state, a rescaled field: a new buffer), so the arrays handed out
    are never changed."""
    rows = np.asarray(rows, held.dtype).reshape((-1,) + held.shape[1:])
    rec = state.live_grow.get(key)
    n, m = len(held), len(rows)
    if rec is None or rec[0] != id(state) or rec[2] is not held or n + m > len(rec[1]):
        buf = np.empty((max(2 * (n + m), 16),) + held.shape[1:], held.dtype)
        buf[:n] = held
    else:
        buf = rec[1]
    buf[n:n + m] = rows
    view = buf[:n + m]
    state.live_grow[key] = (id(state), buf, view)
    return view


def _dvl_from(state: Method2State, t_from: float) -> int:
    """A DVL row from which on :func:`_dvl_held_b` gives, at every time at or after ``t_from``, what it gives on
    all the rows: the last valid row at or before ``t_from`` (the rows in time order), else the cursor so far."""
    t, ok = state.kind_t[DVL], state.aids.dv_ok
    lo = state.live_dvl_from
    if len(t) > lo + 1 and np.any(np.diff(t[lo:]) < 0):
        return 0                                     # rows out of order: all of them
    n_le = lo + int(np.searchsorted(t[lo:], t_from, side="right"))
    valid = np.flatnonzero(ok[lo:n_le])
    if len(valid):
        state.live_dvl_from = lo + int(valid[-1])
    return state.live_dvl_from


def _take(state: Method2State, imu: ImuBlock, meas: Measurements) -> events_table.Events:
    """Live: append a block's measurements to the aids, run the complementary filter on; the events the block closes."""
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
    grown = {f: _grown(state, f, getattr(a, f), new[m]) for m, f in _APPEND}
    state.aids = a._replace(**grown)
    for kind, f in _TIMES:
        state.kind_t[kind] = _grown(state, ("t", kind), np.asarray(state.kind_t[kind], float),
                                    np.asarray(getattr(meas, f), float))
    # the complementary filter over the block (from the last sample), the DVL held as init holds it
    last = state.cf_parts[-1][-1]
    t_prev = state.live_last_t
    q = np.concatenate([[t_prev], imu.t])
    d0 = _dvl_from(state, float(np.min(q)))
    vb = _dvl_held_b(q, state.kind_t[DVL][d0:], state.aids.dv_v[d0:], state.aids.dv_ok[d0:], state.inp.mis_dvl)
    cf = complementary_roll_pitch(np.concatenate([[t_prev], imu.t]), np.vstack([state.cf_last_w, imu.w]),
                                  np.vstack([state.cf_last_f, imu.f]), state.config.complementary_gain, v_b=vb,
                                  start=last)
    state.cf_parts.append(cf[1:])
    state.cf_last_w, state.cf_last_f = imu.w[-1:], imu.f[-1:]
    if state.derive_attitude and state.config.roll_pitch == "complementary":
        # the rows init takes: the first sample of each 1/rate bin after the alignment epoch (a sample's fate
        # depends on the sample before it: the previous block's last decided it for itself)
        if n_t["at_t"]:
            raise ValueError("step: this state takes its roll/pitch rows itself (derive_attitude)")
        t_all = np.concatenate([[t_prev], imu.t])
        idx = _decimate(t_all, state.config.complementary_rate_hz)
        idx = idx[(idx > 0) & (t_all[idx] > state.al.t_start)]
        state.aids = state.aids._replace(at_rp=_grown(state, "at_rp", state.aids.at_rp, cf[idx]))
        state.kind_t[ATTITUDE] = _grown(state, ("t", ATTITUDE), state.kind_t[ATTITUDE], t_all[idx])
    return _close(state, imu)


def _allocate(n_samples: int, ev: events_table.Events, sched: Schedule) -> Outputs:
    n_out = n_samples // sched.n_outstep + 2
    n_ev = len(ev.t)
    n_snap = int(np.sum(ev.snap))
    n_s = n_ev + 2 if sched.smooth else 1
    n_xe = N_STATES - 9
    return Outputs(np.zeros(n_out), np.zeros((n_out, 9)), np.zeros((n_out, n_xe)), np.zeros((n_out, N_STATES)),
                   np.full((n_ev, 3), np.nan), np.full((n_ev, 3), np.nan), np.full(n_ev, np.nan),
                   np.full(n_ev, NOT_SEEN, np.int64), np.full((n_ev, 3), np.nan),
                   np.full((n_snap, 6 + n_xe), np.nan), np.full((n_snap, 4), np.nan), np.full((n_snap, N_STATES, N_STATES), np.nan),
                   np.zeros(n_s), np.zeros((n_s, N_STATES, N_STATES)), np.zeros((n_s, N_STATES, N_STATES)),
                   np.zeros((n_s, N_STATES, N_STATES)), np.zeros((n_s, N_STATES)), np.zeros((n_s, 4)),
                   np.zeros((n_s, 6)), np.zeros((n_s, n_xe)), np.zeros(3, np.int64))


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

    if state.live:
        # the trace's per-kind series and inputs from the trial the live runner holds (it replaced state.trial):
        # the same rows, in the same order, as were appended block by block
        cut = state.outage_start_ns
        if state.config.gnss_until_ns is not None:
            cut = state.config.gnss_until_ns if cut is None else min(cut, state.config.gnss_until_ns)
        dt_nom = state.inp.dt_nom
        state.inp = read_inputs(state.trial, cut, state.config)
        state.inp.dt_nom = dt_nom
        cf = np.concatenate(state.cf_parts)
        n = len(cf)
        if len(state.inp.imu_t) != n:
            raise Method2Error(f"finish: the live run stepped {n} IMU samples, the trial holds {len(state.inp.imu_t)}")
        state.complementary = cf
        state.hd_t, state.at_t = state.kind_t[HEADING], state.kind_t[ATTITUDE]   # the rows taken
    if len(state.outputs) == 1:
        return build(state, state.block_events[0], state.outputs[0])
    ev = events_table.Events(*(np.concatenate([getattr(e, f) for e in state.block_events])
                               for f in events_table.Events._fields))
    out = Outputs(*(np.concatenate([getattr(o, f) for o in state.outputs]) if f != "counts"
                    else sum(o.counts for o in state.outputs) for f in Outputs._fields))
    return build(state, ev, out)
