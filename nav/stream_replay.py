"""Replay a trial read in time blocks: both methods stepped block by block, evaluation on what it needs, flat memory.

Interface (used by :func:`nav.replay.replay` for a path, a set or a glob)::

    replay_blocks(path, methods, outage_start=None, config=None) -> (trial, traces, summary)

It gives what :func:`nav.replay.replay` gives for the same file (the same
summary keys; positions equal to well under a millimetre:
tests/test_stream_replay.py), without ever holding the whole trial:

* the file or set is read by :class:`nav.dataset.TrialBlocks` (consecutive
  spans of sensor time); each block gets the dataset's calibration
  (:func:`nav.calibration.apply`), loses its non-finite IMU samples (said
  once, with the trial's count: :func:`nav.replay.finite_inputs`), and is
  blinded as :func:`nav.replay.blind` blinds the whole trial (no truth, GNSS
  only before the outage start);
* Method 2 (:mod:`nav.method2.runner`) is initialised in live mode on the
  blocks up to its settled alignment (the prefix replay's init aligns on:
  the same state) and then stepped over each block with the measurements
  that arrived with it, as live navigation steps it (:mod:`nav.live`);
* Method 1 (:mod:`nav.method1`) is initialised on the GNSS leg (the blocks
  before the outage start) and stepped over each later block;
* the evaluation (:mod:`nav.evaluate`, Method 2's NEES) runs at the end on a
  *lean* trial: every stream but the IMU as loaded, and of the IMU only
  ``t_ns`` and ``omega_ib_b`` at the rows the evaluation reads (the body rate
  within 50 ms of each DVL ping and GNSS velocity epoch, for the lever arms:
  :func:`nav.dvl_mount.rate_at` gives on them what it gives on the whole
  stream). That trial is what is returned: its ``imu`` is that subset.

Memory: one block of the file's rows (``nav.dataset``), the methods' states
and outputs, and the non-IMU streams; what of these is kept to the end goes
to disk past a bounded memory (:mod:`nav.spill`: Method 2's outputs and
events, Method 1's result columns, ``method1.state.RESULT_COLUMNS``, and its
raw yaw rate and unwrapped heading, ``SPILLED_TAILS``, the non-IMU streams,
each method's trace after its finish and its evaluation), and the pages read
back from there, and the C heap's free pages, are let go before the finishes,
after each of these and after each NEES piece. What is returned (the lean
trial's streams, the traces' series) is then read-only arrays over those
files. Method 1's state at the IMU and step rates is held as a window
behind its stages' cursors (``method1.state.TAILS``, ``method1._forget_steps``),
Method 2's trace rows of the IMU and the evaluation's IMU rows go to spill
columns, and the finishes and the evaluation read the long arrays piece by
piece (``nav.spill.map_rows``, ``unwrap_rows``, ``interp_sorted``,
``release_mapped``; ``nav.evaluate.bracket_rows``), the evaluation putting its
error series on disk as it adds them (``evaluate(..., store=store)``).
Method 1's GNSS leg (the trial up to the outage start) is held whole until its
init. The evaluation goes by pieces of each series' epochs, the truth read
at the rows around each piece only (``nav.evaluate``); what still grows with
the trial is the stepping's heap (about 1 MB an hour) and the one column the
evaluation's sd and percentile copy (docs/nav.md).

Returns None (the caller loads the trial whole) when the trial cannot be
replayed this way: a method without init/step, a file whose rows come too
late to be streamed (:class:`nav.dataset.StreamOrderError`), no outage start
known when the first block is read, or metadata or annotations found after
the blocks they would have changed.
"""

from __future__ import annotations

import inspect
import queue
import threading
import time
import warnings

import numpy as np

from nav import calibration
from nav.dataset import STREAMS, Stream, StreamOrderError, Trial, TrialBlocks
from nav.replay import (FINITE_INPUTS, GNSS_STREAMS, ReplayError, _machine_code_time, load_method, method_names, parse_time,
                        wait_for_warm_up)
from nav.spill import SPILL_BYTES, Spill

#: message bytes a block holds (nav.dataset's batch; about 6 minutes of the 100 Hz simulated trial): a few blocks
#: are in memory at once (read ahead, being stepped, held back for the end); 16 MB held about 60 MB more at the
#: peak of the 24 h set for no gain in time
BLOCK_BYTES = 8 * 2**20
#: the error states whose covariance the NEES reads (nav.method2.consistency: 9 navigation, 15 INS)
NEES_STATES = 15
#: the methods that can be stepped over blocks
STEPPED = ("method1", "method2")
#: the IMU columns the evaluation reads (the body rate for the lever arms)
EVAL_IMU_COLUMNS = ("t_ns", "omega_ib_b")
#: the truth columns the evaluation reads (nav.evaluate, Method 2's NEES): the others are not kept
EVAL_TRUTH_COLUMNS = ("t_ns", "lat_rad", "lon_rad", "height_m", "q_nb_wxyz", "roll_rad", "pitch_rad", "yaw_rad", "v_n")
#: half the window of :func:`nav.dvl_mount.rate_at` (ns)
RATE_HALF_NS = 50_000_000


class _Fallback(Exception):
    """The trial cannot be replayed over blocks (the module docstring): the caller loads it whole."""


def _join(parts: list[Stream]) -> Stream:
    parts = [p for p in parts if len(p)] or parts[:1]
    if not parts:
        return Stream(t_ns=np.zeros(0, np.int64))
    if len(parts) == 1:
        return parts[0]
    return Stream({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def _join_trials(blocks: list[Trial], template: Trial) -> Trial:
    groups = list(blocks[0].streams)
    return Trial(streams={g: _join([b.streams[g] for b in blocks]) for g in groups}, info=template.info,
                 annotations=list(template.annotations), config_toml=template.config_toml, path=template.path)


def _first_t(trial: Trial) -> int | None:
    ts = [int(s.t_ns[0]) for s in trial.streams.values() if len(s)]
    return min(ts) if ts else None


def _last_t(trial: Trial) -> int | None:
    ts = [int(s.t_ns[-1]) for s in trial.streams.values() if len(s)]
    return max(ts) if ts else None


class _Kept:
    """The non-IMU streams the evaluation reads, appended block by block, column by column into columns of
    ``store`` (:class:`nav.spill.Spill`: on disk past its limit); :meth:`whole` gives each stream what
    :func:`_join` of its blocks gives."""

    def __init__(self, store):
        self.store = store
        self.cols: dict[str, dict] = {}
        self.empty: dict[str, Stream] = {}      # a stream with no rows yet: its first (empty) block

    def add(self, group: str, s: Stream) -> None:
        if not len(s):
            self.empty.setdefault(group, s)
            return
        cols = self.cols.get(group)
        if cols is None:
            cols = self.cols[group] = {c: self.store.column() for c in s}
        if set(cols) != set(s):
            raise ValueError(f"/{group}: a block with the columns {sorted(s)} after {sorted(cols)}")
        for c, col in cols.items():
            col.add(s[c])

    def whole(self) -> dict[str, Stream]:
        out = {g: s for g, s in self.empty.items() if g not in self.cols}
        for g, cols in self.cols.items():
            out[g] = Stream({c: col.whole() for c, col in cols.items()})
        self.cols = self.empty = None
        return out


def _spilled(trace, store):
    """``trace`` with its series' times and values moved to disk by ``store`` (each array once: series share
    their times), and the arrays of its consistency input; the same values, read-only."""
    done: dict[int, np.ndarray] = {}

    def put(a):
        if not isinstance(a, np.ndarray):
            return a
        got = done.get(id(a))
        if got is None:
            got = done[id(a)] = (a, store.put(a))
            store.release(trim=False)       # what writing it read of the arrays on disk
        return got[1]

    for s in trace.series.values():
        s.t_ns, s.values = put(s.t_ns), put(s.values)
    ci = getattr(trace, "consistency_input", None)
    if isinstance(ci, dict):
        trace.consistency_input = {k: put(v) for k, v in ci.items()}
    return trace


class _Finite:
    """:func:`nav.replay.finite_inputs` over blocks: the samples left out counted, said once at the end."""

    def __init__(self):
        self.bad = {g: 0 for g in FINITE_INPUTS}
        self.total = {g: 0 for g in FINITE_INPUTS}

    def __call__(self, trial: Trial) -> Trial:
        for group, columns in FINITE_INPUTS.items():
            s = trial.streams.get(group)
            if not s:
                continue
            ok = np.ones(len(s), dtype=bool)
            for c in columns:
                ok &= np.isfinite(s[c]).reshape(len(s), -1).all(axis=1)
            bad = int((~ok).sum())
            self.total[group] += len(s)
            if bad:
                self.bad[group] += bad
                trial.streams[group] = s.slice(ok)
        return trial

    def finish(self, path: str) -> None:
        from schemas.dataset import CorruptDatasetError, DatasetWarning

        for group, bad in self.bad.items():
            if not bad:
                continue
            if bad == self.total[group]:
                raise CorruptDatasetError(path or None, f"/{group}: every sample has NaN or infinite values")
            warnings.warn(DatasetWarning(f"{path}: /{group}: {bad} samples with NaN or infinite values left out"),
                          stacklevel=3)


def _blind(block: Trial, t_out: int) -> Trial:
    streams = {n: (s.between(None, t_out) if n in GNSS_STREAMS else s) for n, s in block.streams.items()
               if not n.startswith("truth")}
    return Trial(streams=streams, info=block.info, annotations=block.annotations, config_toml=block.config_toml,
                 path=block.path)


class _EvalImu:
    """The IMU rows the evaluation reads: ``t_ns`` and ``omega_ib_b`` within ``RATE_HALF_NS`` of a query time
    (a DVL ping, a GNSS velocity epoch), the first row at or after each query, and the trial's last row:
    on them :func:`nav.dvl_mount.rate_at` gives, at every query, what it gives on the whole stream.

    A block's rows are chosen when the next block's query times are known (a window reaches over a block's end).
    """

    def __init__(self, from_ns: int | None = None, store=None):
        self.from_ns = -2**63 if from_ns is None else int(from_ns)   # queries before this are never read
        self.truth = False
        self.prev = None          # (t_ns, omega) of the block waiting for the next block's queries
        self.prev_q = np.zeros(0, np.int64)
        self.older_q = np.zeros(0, np.int64)
        self.open_q = np.zeros(0, np.int64)   # queries whose first row at or after them is not found yet
        store = Spill(None) if store is None else store           # the rows kept: on disk past its limit
        self.kept_t, self.kept_w = store.column(), store.column()

    def add(self, block: Trial) -> None:
        q = [np.zeros(0, np.int64)]
        dvl = block.streams.get("dvl")
        if dvl is not None and len(dvl):      # the pings nav.evaluate.dvl_speed uses
            q.append(dvl.t_ns[np.asarray(dvl["bottom_lock"], bool) & np.isfinite(np.asarray(dvl["v_d"], float)).all(axis=1)])
        self.truth = self.truth or bool(block.streams.get("truth"))
        vel = block.streams.get("gnss_vel")
        if not self.truth and vel is not None:  # the GNSS velocities of an RTK reference (truth, when there is one)
            q.append(vel.t_ns)
        q = np.sort(np.concatenate(q))
        q = q[q >= self.from_ns]
        if self.prev is not None:
            self._emit(np.concatenate([self.older_q, self.prev_q, q]))
        self.open_q = np.concatenate([self.open_q, q])
        imu = block.streams.get("imu")
        self.older_q, self.prev_q = self.prev_q, q
        if imu is not None and len(imu):
            self.prev = (imu.t_ns, np.asarray(imu["omega_ib_b"], float))

    def _emit(self, q: np.ndarray) -> None:
        """Choose the waiting block's rows: ``q`` the queries whose windows may reach it (its own, its neighbours')."""
        t, w = self.prev
        self.prev = None
        keep = np.zeros(len(t), bool)
        if len(q):
            lo = np.searchsorted(t, q - RATE_HALF_NS, "left")
            hi = np.searchsorted(t, q + RATE_HALF_NS, "right")
            mark = np.zeros(len(t) + 1, np.int64)
            np.add.at(mark, lo, 1)
            np.add.at(mark, hi, -1)
            keep |= np.cumsum(mark[:-1]) > 0
        if len(self.open_q):      # the first row at or after each query not placed yet (its nearest sample)
            k = np.searchsorted(t, self.open_q, "left")
            found = k < len(t)
            keep[k[found]] = True
            self.open_q = self.open_q[~found]
        keep[-1] = True           # the trial's last row is the nearest sample of a query no row follows
        self.kept_t.add(t[keep])
        self.kept_w.add(w[keep])

    def stream(self) -> Stream:
        if self.prev is not None:
            self._emit(np.concatenate([self.older_q, self.prev_q]))
        t, w = self.kept_t.whole(), self.kept_w.whole()
        if t is None:
            return Stream(t_ns=np.zeros(0, np.int64), omega_ib_b=np.zeros((0, 3)))
        return Stream(t_ns=t, omega_ib_b=w)


class _Method2:
    """Method 2 over blocks: live init on the prefix up to its alignment, then a live step a block; its outputs
    and events into columns of ``store`` (:class:`nav.spill.Spill`: on disk past its limit)."""

    def __init__(self, config, store=None):
        from nav.method2.config import Method2Config

        self.config = Method2Config.from_dict(dict(config or {})) if not isinstance(config, Method2Config) else config
        self.config.validate()
        self.state = None
        self.prefix: list[Trial] = []
        self.pending: dict[str, list[Stream]] = {}
        self.hd_prev: Stream | None = None      # the last gyrocompass row taken (its decimation looks at it)
        # the IMU sample times (s from t0) the trace reads (:meth:`_trace_rows`) and the complementary filter's
        # roll/pitch there: columns of ``store`` (on disk past its limit); the state keeps the last row only
        cols = store if store is not None else Spill(None)
        self.imu_t, self.cf = cols.column(), cols.column()
        self.fog_ns: list[np.ndarray] = []      # the FOG's times (the trace compares the complementary filter there)
        self.store = store
        self.outputs = Columns(store)            # the steps' Outputs (10 Hz, per DVL ping) and Events, appended
        self.events = Columns(store)
        self.seconds = 0.0

    def _trace_rows(self, t: np.ndarray, cf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rows of (IMU times, complementary roll/pitch) the trace reads (nav.method2.trace._attitude): the
        first of each 0.1 s bin (its 10 Hz series), the two around each FOG time (its interpolation there), a
        segment's first and last; on them the trace's series and figures are those of every row."""
        if not len(t):
            return t, cf
        from nav.method2.trace import ATTITUDE_SERIES_HZ

        bins = np.floor(t * ATTITUDE_SERIES_HZ + 1e-9).astype(np.int64)
        keep = np.ones(len(t), bool)
        keep[1:] = bins[1:] != bins[:-1]
        keep[-1] = True
        fog_ns = np.concatenate(self.fog_ns) if self.fog_ns else np.zeros(0, np.int64)
        fog = fog_ns.astype(float)
        xp = t * 1e9 + self.state.inp.t0               # as the trace compares them: float ns
        x = fog[(fog >= xp[0]) & (fog <= xp[-1])]
        # the next block's samples come after this one's last: the FOG times before it are never read again
        # (held, they were all joined again every block: quadratic in the trial's length)
        self.fog_ns = [fog_ns[fog >= xp[-1]]]
        if len(x):
            i = np.searchsorted(xp, x, side="right") - 1
            keep[np.clip(i, 0, len(t) - 1)] = True
            keep[np.clip(i + 1, 0, len(t) - 1)] = True
        return t[keep], np.ascontiguousarray(cf[keep])

    def feed(self, block: Trial, cut_ns: int, final: bool = False) -> None:
        from nav.method2 import runner
        from nav.method2.alignment import _rel

        att = block.streams.get("attitude_ref")
        if att is not None and len(att):
            self.fog_ns.append(att.t_ns)
        if self.state is None:
            self.prefix.append(block)
            whole = _join_trials(self.prefix, block)
            if not len(whole.streams.get("imu", ())):
                return
            horizon = None if final else _last_t(whole)
            try:
                st = runner.init(self.config, whole, cut_ns, live=True, horizon_ns=horizon)
            except Exception as exc:
                from nav.method2.config import Method2Error

                last = _last_t(whole)
                if final or not isinstance(exc, Method2Error) or (cut_ns is not None and last >= cut_ns + 60 * 10**9):
                    raise                                # (past the GNSS cut more data cannot bring the missing GNSS)
                return                                   # too little data yet: tried again on the next block
            if st is None:
                return
            self.prefix = []
            st.derive_attitude = True
            self.state = st
            t0, t_al = st.inp.t0, float(st.inp.imu_t[st.al.i0])
            for g in ("gnss_fix", "gnss_vel", "dvl", "heading"):
                s = whole.streams.get(g)
                if s is None:
                    continue
                n = int(np.searchsorted(_rel(s.t_ns, t0), t_al, side="right"))
                if g == "heading" and n:
                    self.hd_prev = s.slice(slice(n - 1, n))
                self.pending[g] = [s.slice(slice(n, None))]
            imu = whole.streams["imu"]
            good = np.isfinite(imu["omega_ib_b"]).all(axis=1) & np.isfinite(imu["f_ib_b"]).all(axis=1)
            row = int(np.searchsorted(np.cumsum(good), st.al.i0 + 1)) + 1
            self._keep(*self._trace_rows(_rel(imu.t_ns[:row][good[:row]], t0), st.cf_parts[0]))
            self.pending["imu"] = [imu.slice(slice(row, None))]
        else:
            for g in ("imu", "gnss_fix", "gnss_vel", "dvl", "heading"):
                s = block.streams.get(g)
                if s is not None and len(s):
                    self.pending.setdefault(g, []).append(s)
        self._step(final)

    def _take(self, g: str, t0: int, t_end_s: float) -> Stream:
        """The pending rows of ``g`` at or before ``t_end_s`` (s from t0, compared as the runner compares)."""
        from nav.method2.alignment import _rel

        s = _join(self.pending.get(g, []))
        if not len(s):
            self.pending[g] = []
            return s
        n = int(np.searchsorted(_rel(s.t_ns, t0), t_end_s, side="right"))
        self.pending[g] = [s.slice(slice(n, None))] if n < len(s) else []
        return s.slice(slice(0, n))

    def _step(self, final: bool) -> None:
        from nav.method2 import runner
        from nav.method2.alignment import _rel, dvl_rows, gnss_fix_rows, gnss_velocity_rows
        from nav.method2.kernel import ImuBlock

        st, cfg = self.state, self.config
        imu = _join(self.pending.get("imu", []))
        end = len(imu) if final else len(imu) - 1    # the last sample is left for the final block
        if end <= 0:
            self.pending["imu"] = [imu] if len(imu) else []
            return
        self.pending["imu"] = [imu.slice(slice(end, None))] if end < len(imu) else []
        w = np.asarray(imu["omega_ib_b"][:end], float)
        f = np.asarray(imu["f_ib_b"][:end], float)
        good = np.isfinite(w).all(axis=1) & np.isfinite(f).all(axis=1)
        t0 = st.inp.t0
        t = _rel(imu.t_ns[:end], t0)[good]
        if not len(t):
            return
        t_end = float(t[-1])
        got = {g: self._take(g, t0, t_end) for g in ("gnss_fix", "gnss_vel", "dvl")}
        gp = gnss_fix_rows(got["gnss_fix"], t0, cfg)
        gv = gnss_velocity_rows(got["gnss_vel"], t0, cfg)
        dv = dvl_rows(got["dvl"], t0, cfg)
        hd = self._gyrocompass(t0, t_end)
        meas = runner.Measurements(*gp, *gv, *dv, *hd, np.zeros(0), np.zeros((0, 2)))
        block = ImuBlock(t, np.ascontiguousarray(w[good]), np.ascontiguousarray(f[good]), st.next_sample, final)
        self.state, _ = runner.step(st, runner.Block(block, meas))
        self._collect(st)
        # the step appended the complementary filter's rows at each of its samples: the trace keeps some of them
        self._keep(*self._trace_rows(t, st.cf_parts[-1]))

    def _keep(self, t_kept: np.ndarray, cf_kept: np.ndarray) -> None:
        """The trace's rows of a step into the columns; of the complementary filter's rows the state keeps the
        last (the next step continues from it: nav.method2.runner.step)."""
        self.imu_t.add(t_kept)
        self.cf.add(cf_kept)
        self.state.cf_parts = [cf_kept[-1:]]

    def _collect(self, st) -> None:
        """The step's outputs and events moved into the growing columns (the state's lists emptied)."""
        for o in st.outputs:
            # the covariance after each DVL epoch serves the NEES of the 15 INS states only (consistency.py): kept so
            self.outputs.add(o._replace(c_P=o.c_P[:, :NEES_STATES, :NEES_STATES]))
        for e in st.block_events:
            self.events.add(e)
        st.outputs, st.block_events = [], []

    def _gyrocompass(self, t0: int, t_end_s: float):
        """The gyrocompass rows as init decimates them (as nav.live takes them: the row before decides a row's bin)."""
        from nav.method2.alignment import _rel
        from nav.method2.runner import _decimate

        none = np.zeros(0), np.zeros(0)
        if self.config.heading_aid != "gyrocompass":
            self.pending["heading"] = []
            return none
        new = self._take("heading", t0, t_end_s)
        if not len(new):
            return none
        prev = self.hd_prev
        s = _join([prev, new]) if prev is not None and len(prev) else new
        self.hd_prev = new.slice(slice(len(new) - 1, len(new)))
        t = _rel(s.t_ns, t0)
        keep = np.zeros(len(t), bool)
        keep[_decimate(t, self.config.gyrocompass_rate_hz)] = True
        psi = np.asarray(s["heading_rad"], float)
        keep &= np.asarray(s["valid"], bool) & np.isfinite(psi)
        if prev is not None and len(prev):
            t, psi, keep = t[1:], psi[1:], keep[1:]
        return t[keep], psi[keep]

    def finish(self, seen: Trial, cut_ns: int):
        """The trace: the live state's outputs, its per-kind series from ``seen`` (the blinded lean trial)."""
        from nav.method2 import runner
        from nav.method2.alignment import Inputs, dvl_rows, gnss_fix_rows, gnss_velocity_rows
        from nav.method2.config import Method2Error
        from nav.method2.models import ATTITUDE, HEADING

        if self.state is None:
            raise Method2Error(f"{seen.path or 'trial'}: Method 2 found no alignment in the trial")
        st, cfg = self.state, self.config
        cut = cut_ns
        if cfg.gnss_until_ns is not None:
            cut = cfg.gnss_until_ns if cut is None else min(cut, cfg.gnss_until_ns)
        fix, vel = seen.gnss_fix, seen.gnss_vel
        if cut is not None:
            fix, vel = fix.between(None, cut), vel.between(None, cut)
        t0 = st.inp.t0
        imu_t = self.imu_t.whole()
        old = st.inp
        st.inp = Inputs(t0, imu_t, np.zeros((0, 3)), np.zeros((0, 3)), old.dt_nom, *gnss_fix_rows(fix, t0, cfg),
                        *gnss_velocity_rows(vel, t0, cfg), *dvl_rows(seen.dvl, t0, cfg), old.r_dvl, old.mis_dvl,
                        old.r_ant)
        cf = self.cf.whole()
        if len(cf) != len(imu_t):
            raise Method2Error(f"the block run kept {len(cf)} complementary rows for {len(imu_t)} IMU samples")
        st.complementary, st.cf_parts = cf, []
        st.hd_t, st.at_t = st.kind_t[HEADING], st.kind_t[ATTITUDE]
        st.trial = seen
        st.spill = self.store                         # the trace's big arrays computed onto its disk
        st.live = False                               # what finish's live branch re-reads is set above
        self._collect(st)
        whole = self.outputs.whole(), self.events.whole()
        if whole[0] is not None:                       # views of the columns: never joined a second time
            st.outputs, st.block_events = [whole[0]], [whole[1]]
        self.outputs = self.events = None
        self.state = None
        return runner.finish(st)


class Columns:
    """Namedtuples of arrays (a step's Outputs, Events) appended field by field, each field a
    :class:`nav.spill.Column` of ``store``: a block costs its own rows, and :meth:`whole` gives the whole run
    (no list of parts joined at the end, no second copy of the run's outputs, no unused capacity). ``counts``
    (a field of counters) is summed. :meth:`whole` gives what ``np.concatenate`` of the parts, field by field,
    gives, and ends the columns (an ``add`` after it is an error).

    ``store`` None: in memory (each field one buffer whose capacity grows by half when full, resized in place);
    a :class:`nav.spill.Spill` with a limit: each field holds at most its ``limit_bytes`` in memory, the rest
    on disk, and :meth:`whole` gives the fields that went there as read-only arrays over their files.
    """

    def __init__(self, store=None):
        from nav.spill import Spill

        self.store = Spill(None) if store is None else store
        self.kind = None
        self.cols: dict | None = {}
        self.counts = None

    def add(self, part) -> None:
        if self.cols is None:
            raise RuntimeError("Columns.add: the columns were given whole already")
        if self.kind is None:
            self.kind = type(part)
        elif type(part) is not self.kind:
            raise TypeError(f"Columns of {self.kind.__name__}: given a {type(part).__name__}")
        for f in self.kind._fields:
            a = np.asarray(getattr(part, f))
            if f == "counts":
                self.counts = a.copy() if self.counts is None else self.counts + a
                continue
            col = self.cols.get(f)
            if col is None:
                col = self.cols[f] = self.store.column()
            try:
                col.add(a)
            except ValueError:
                raise ValueError(f"Columns: {f} rows of shape {a.shape[1:]} after {col.tail}") from None

    def whole(self):
        """The rows added, a namedtuple of arrays (None when nothing was added); the columns end here."""
        if self.kind is None:
            return None
        if self.cols is None:
            raise RuntimeError("Columns.whole: already given")
        cols, self.cols = self.cols, None
        return self.kind(**{f: self.counts if f == "counts" else cols[f].whole() for f in self.kind._fields})


class _Method1:
    """Method 1 over blocks: init on the GNSS leg (the blocks before the outage start), a step a block after."""

    def __init__(self, config, store=None):
        from nav import method1

        method1._config(config)
        self.config = config
        self.store = store
        self.state = None
        self.prefix: list[Trial] = []
        self.seconds = 0.0

    def feed(self, block: Trial, t_out: int, final: bool = False) -> None:
        from nav import method1

        if self.state is None:
            self.prefix.append(block)
            end = _last_t(block)
            if not final and (end is None or end < t_out):
                return
            leg = _join_trials(self.prefix, block)
            self.prefix = []
            self.state = method1.init(self.config, leg, t_out)
            if self.store is not None:      # the results the trace reads at the end: on disk past a bounded memory
                from nav.method1.state import spill_results

                spill_results(self.state, self.store)
            block = leg
        rows = method1.after(block, t_out)
        if any(len(s) for s in rows.streams.values()):
            self.state, _ = method1.step(self.state, rows)

    def finish(self):
        from nav import method1
        from nav.method1.config import Method1Error

        if self.state is None:
            raise Method1Error("method1: the outage start is outside the IMU data")
        state, self.state = self.state, None
        return method1.finish(state)[1]


_STEPPERS = {"method1": _Method1, "method2": _Method2}

#: step the methods in threads of their own (Method 1 in the caller's, each other in one of its own), False: one
#: after the other in the caller's thread; the results are the same, bit for bit (tests/test_stream_replay.py):
#: each method's state is its own, and its steps run in the order the blocks come
THREADS = True
#: blocks a method's thread may be behind the reader (each waiting block is memory)
LANE_BLOCKS = 2


class _Lane:
    """One method's steps, each a callable, run in the order given: in the caller's thread (``threaded`` False:
    :meth:`submit` runs it) or in a thread of its own (the compiled loops release the GIL: the two methods and
    the reader use both cores).

    A step of a lane's thread that raises ends the lane (its later steps are skipped), the exception kept with
    the step's number (:meth:`failure`), so that the caller raises what one thread running every step in
    number order would have raised first (:meth:`Lanes.close`)."""

    def __init__(self, name: str, threaded: bool):
        self.name = name
        self.error: tuple[int, BaseException] | None = None
        self.cancel: float = float("inf")       # steps numbered above this are skipped
        self.queue: queue.Queue | None = None
        self.thread = None
        if threaded:
            self.queue = queue.Queue(maxsize=LANE_BLOCKS)
            self.thread = threading.Thread(target=self._work, name=f"seatrial-{name}", daemon=True)
            self.thread.start()

    def submit(self, seq: int, fn) -> None:
        if self.thread is None:
            fn()                                 # raises in the caller
        else:
            self.queue.put((seq, fn))

    def _work(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            seq, fn = item
            if self.error is not None or seq > self.cancel:
                continue
            try:
                fn()
            except BaseException as exc:  # noqa: BLE001 - raised by the caller (Lanes.close)
                self.error = (seq, exc)

    def close(self, cancel_after: float = float("inf"), wait: bool = True) -> None:
        """No more steps: the ones numbered up to ``cancel_after`` run, the thread ends (waited for if ``wait``)."""
        if self.thread is None:
            return
        self.cancel = cancel_after
        self.queue.put(None)
        if wait:
            self.thread.join()
        self.thread = None

    def failure(self, before: float) -> BaseException | None:
        """The exception of this lane's step numbered below ``before``, if one raised."""
        return self.error[1] if self.error is not None and self.error[0] < before else None


class Lanes:
    """The methods' lanes (:class:`_Lane`): Method 1's in the caller's thread, each other method's in a thread
    of its own when :data:`THREADS`. Steps are numbered as one thread would run them: ``seq`` (a block's
    number) times the number of methods plus the method's place in ``names``."""

    def __init__(self, names):
        self.names = list(names)
        self.lanes = {n: _Lane(n, THREADS and n != "method1") for n in self.names}
        self.failed_at: float = float("inf")    # the step of the caller's thread that raised

    def submit(self, seq: int, steps: dict) -> None:
        """``steps[name]()`` for each method, numbered ``seq``; a lane's earlier failure raised first."""
        self._raise_failed(seq * len(self.names))
        inline = []
        for i, n in enumerate(self.names):
            number = seq * len(self.names) + i
            if self.lanes[n].thread is None:
                inline.append((number, steps[n]))
            else:
                self.lanes[n].submit(number, steps[n])
        for number, fn in inline:
            try:
                fn()
            except BaseException:
                self.failed_at = number
                raise

    def _raise_failed(self, before: float) -> None:
        for lane in self.lanes.values():
            error = lane.failure(before)        # only a lane's thread keeps an error (an inline step raises)
            if error is not None:
                self.close()
                raise error

    def close(self, error: BaseException | None = None) -> None:
        """Every lane's thread ended, after its steps (numbered before a failed step of the caller's thread);
        the exception of the step numbered first among those that raised is raised (``error`` the caller's,
        if any: raised when no lane's step came before it)."""
        interrupted = error is not None and not isinstance(error, Exception)
        for lane in self.lanes.values():
            lane.close(cancel_after=self.failed_at, wait=not interrupted)   # Ctrl-C: not waited for
        if interrupted:
            return
        failed = [(lane.error[0], lane.error[1]) for lane in self.lanes.values()
                  if lane.failure(self.failed_at) is not None]
        if failed:
            first = min(failed, key=lambda f: f[0])[1]
            if first is not error:
                raise first


def _read_ahead(reader: TrialBlocks, prepare):
    """``(prepare(block), info, annotations)`` of each block of ``reader``, the next block read by a thread while
    the caller works on this one (decompressing and decoding mostly run outside the GIL); ``info`` and
    ``annotations`` as the reader knew them when it handed the block out. The reader's errors are raised here."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for raw in reader:
                if not put((prepare(raw), dict(reader.info), list(reader.annotations))):
                    return
            put((end, None, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller, raised there
            put((exc, None, None))

    thread = threading.Thread(target=work, name="seatrial-read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item[0] is end:
                return
            if isinstance(item[0], BaseException):
                raise item[0]
            yield item
    finally:
        stop.set()
        thread.join()


def _outage(info: dict, annotations: list, spec, start_ns: int) -> int:
    """The outage start as the reader knows it so far (the mark, else the metadata key), or from ``spec``."""
    if spec is not None:
        return parse_time(spec, start_ns)
    t = Trial(streams={}, info=info, annotations=list(annotations)).outage_start_ns
    if t is None:
        raise _Fallback("no outage start known at the first block")
    return int(t)


def replay_blocks(path, methods=("method1",), outage_start=None, config=None):
    """Replay ``path`` over blocks (module docstring); None when it cannot be (the caller loads it whole)."""
    names = method_names(methods)
    # the steppers step nav.method1 and nav.method2 themselves: a method name pointed at another module is run whole
    if any(n not in STEPPED or getattr(load_method(n), "__name__", None) != f"nav.{n}" for n in names):
        return None
    try:
        return _replay_blocks(path, names, outage_start, dict(config or {}))
    except (_Fallback, StreamOrderError):
        return None


def _replay_blocks(path, names, outage_start, config):
    modules = {n: load_method(n) for n in names}
    # a background compile (seatrial demo) is waited for first: compile time, as the warm-up
    compile_s = {n: wait_for_warm_up(modules[n]) for n in names}
    warm = dict(compile_s)
    store = Spill(SPILL_BYTES)
    runners = {n: _STEPPERS[n](config.get(n), store) for n in names}
    lanes = Lanes(names)
    try:
        out = _run_blocks(path, names, outage_start, modules, compile_s, warm, runners, store, lanes)
    except BaseException as exc:
        lanes.close(exc)        # a method's thread's earlier failure is raised instead, as one thread would have
        raise
    finally:
        store.close()           # the folder; the arrays on disk stay valid (their files unlinked, mapped)
    return out


def _run_blocks(path, names, outage_start, modules, compile_s, warm, runners, store, lanes):
    from nav.evaluate import evaluate

    def warm_up():              # Method 2's machine code loaded in its lane, while the first blocks are read
        w = modules["method2"].warm_up()
        compile_s["method2"] += w
        warm["method2"] += w

    def feed(n, seen, final):
        r = runners[n]
        with _machine_code_time() as numba_s:
            t0 = time.perf_counter()
            r.feed(seen, t_out, final)
            r.seconds += time.perf_counter() - t0
        compile_s[n] += numba_s()

    reader = TrialBlocks(path, batch_bytes=BLOCK_BYTES)
    finite = _Finite()
    eval_imu = None
    keep = _Kept(store)
    start_ns = end_ns = t_out = None
    info0 = None
    pending = None          # one block is held back: the methods must know which block is the last
    seq = 0

    def run(block, final):
        nonlocal seq
        seen = _blind(block, t_out)
        lanes.submit(seq, {n: (lambda n=n: feed(n, seen, final)) for n in names})
        seq += 1

    for block, info_now, annotations_now in _read_ahead(reader, lambda raw: finite(calibration.apply(raw))):
        if t_out is None:
            # Method 2's warm-up once the first block is read: numba's start-up (which the reader's decoder needs
            # first) done by then, so its own loads and its run overlap the next blocks' read, not the first's
            if "method2" in names:
                lanes.submit(-1, {n: (warm_up if n == "method2" else (lambda: None)) for n in names})
            info0 = info_now
            start_ns = _first_t(block)
            t_out = _outage(info_now, annotations_now, outage_start, start_ns)
            eval_imu = _EvalImu(t_out - 1_000_000_000, store)    # the evaluation reads from a second before the outage
        last = _last_t(block)
        end_ns = last if end_ns is None else max(end_ns, last)
        for g, s in block.streams.items():
            if g == "truth":
                s = Stream({c: s[c] for c in EVAL_TRUTH_COLUMNS if c in s})
            if g != "imu":
                keep.add(g, s)
        eval_imu.add(block)
        if pending is not None:
            run(pending, False)
        pending = block
    if pending is None:
        raise ReplayError(f"{reader.path}: the trial has no data")
    # metadata or marks read after the first block would have changed the run: the whole load decides
    if dict(reader.info) != info0 or (outage_start is None and
                                      _outage(reader.info, reader.annotations, None, start_ns) != t_out):
        raise _Fallback("metadata or outage mark after the first block")
    if not (start_ns < t_out < end_ns):
        from nav.replay import _iso

        what = "the trial's marked outage start" if outage_start is None else "outage start"
        hint = ": give --outage-start" if outage_start is None else ""
        raise ReplayError(f"{what} {_iso(t_out)} is outside the trial ({_iso(start_ns)} to {_iso(end_ns)}){hint}")
    run(pending, True)
    finite.finish(reader.path)
    del pending
    store.release()             # the heap the blocks freed given back before the finishes (nav.spill.trim_heap:
                                # after every block it cost 5 s of system time on the 24 h set for no lower peak)

    info = calibration.apply(Trial(streams={}, info=reader.info)).info
    streams = keep.whole()
    streams["imu"] = eval_imu.stream()
    for g in STREAMS:
        streams.setdefault(g, Stream(t_ns=np.zeros(0, np.int64)))
    trial = Trial(streams=streams, info=info, annotations=list(reader.annotations), config_toml=reader.config_toml,
                  path=reader.path, card=reader.card, members=reader.members)
    seen = _blind(trial, t_out)
    traces, metrics = {}, {}

    def finish(n):
        r = runners[n]
        with _machine_code_time() as numba_s:
            t0 = time.perf_counter()
            trace = r.finish(seen, t_out) if n == "method2" else r.finish()
            r.seconds += time.perf_counter() - t0
        compile_s[n] += numba_s()
        wall = r.seconds + warm[n]           # run() times its warm-up too
        c = max(float(trace.summary.get("compile_s", 0.0) or 0.0), compile_s[n])
        if n == "method2":                  # as nav.method2.run reports it: its init, steps and finish
            trace.summary["runtime_s"] = max(0.0, wall - compile_s[n])
        if "runtime_s" in trace.summary:
            trace.summary.setdefault("method_runtime_s", trace.summary["runtime_s"])
        trace.summary["runtime_s"] = max(0.0, wall - c)
        trace.summary["compile_s"] = c
        if "method2_runtime_s" in trace.summary:     # from its init on: here the reading between the steps is not its
            trace.summary["method2_runtime_s"] = wall
        trace = _spilled(trace, store)      # the method's series on disk (past the store's limit), and
        store.release()                     # what its finish read of the arrays there let go
        metrics[n] = evaluate(trace, trial, t_out, store=store)   # its series onto disk as they come
        metrics[n]["compile_s"] = c
        extra = getattr(modules[n], "evaluate_consistency", None)
        if callable(extra):
            piecewise = "after_piece" in inspect.signature(extra).parameters
            metrics[n].update(extra(trace, trial, t_out, after_piece=store.release) if piecewise else
                              extra(trace, trial, t_out))
        traces[n] = _spilled(trace, store)  # and the evaluation's
        del trace
        store.release()

    # the methods of the caller's thread are finished and evaluated while the others take their last steps
    # (a method's finish needs its own steps only; one evaluation at a time); a lane's failure is raised first
    later = [n for n in names if lanes.lanes[n].thread is not None]
    for n in names:
        if n not in later:
            finish(n)
    lanes.close()               # every method's last step done (a lane's failure raised here)
    for n in later:
        finish(n)
    metrics = {n: metrics[n] for n in names}
    traces = {n: traces[n] for n in names}
    reference = None
    for n in names:
        reference = metrics[n].get("reference", reference)
    outage_s = max((m.get("outage_s") or 0.0) for m in metrics.values()) if metrics else (end_ns - t_out) * 1e-9
    summary = {"dataset": str(trial.path), "outage_start_ns": int(t_out), "outage_s": outage_s, "reference": reference,
               "methods": metrics}
    return trial, traces, summary


__all__ = ["EVAL_IMU_COLUMNS", "EVAL_TRUTH_COLUMNS", "STEPPED", "replay_blocks"]
