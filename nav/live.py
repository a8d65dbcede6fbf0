"""Live navigation: Method 1 and Method 2 run on the messages as they arrive, the steps replay runs.

The recorder hands every parsed message to :meth:`LiveNav.add` and calls
:meth:`LiveNav.poll` from its writer loop; ``poll`` steps the methods up to
the **horizon** (the newest IMU sample less ``holdback_s``: the data of every
stream are taken as complete up to there, a message that arrives later than
that is counted in ``late`` and breaks the equality with replay) and returns
the new solution rows as ``(topic, NavSolution)``.

What the live run is, stated so that ``replay`` of the recorded file gives
the same positions:

* the messages become the same arrays ``nav.dataset.load`` makes of the file
  (each message serialized and decoded by the contract's layout, the stream
  sorted by time of validity the same way), ``info`` the dataset metadata;
* GNSS is used until the **live outage start**: ``gnss_until_ns`` (the trial
  config's ``[nav] gnss_until``) or the time given to :meth:`cut_gnss_from`,
  the earlier; none of either: GNSS throughout. The start is written as the
  ``gnss-outage-start`` annotation (:attr:`annotations`), so that ``replay``
  of the file cuts GNSS at the same moment;
* Method 2 (``nav.method2.runner``) aligns on the first settled whole-second
  prefix of the data (as replay does), then runs as INS/GNSS/DVL and from the
  outage start as INS/DVL; its solution is the forward filter at
  ``output_hz`` (the smoother, if configured, only in the final trace);
* Method 1 (``nav.method1``) is an outage method: it has no solution before
  the outage start. When the horizon passes the start it is initialised on
  the GNSS leg (all the data before it) and stepped from there; its rows come
  out with the method's latency (:func:`nav.method1.latency_ns`, the wait for
  the next DVL ping). The start's work is that of the leg's last hour
  (Method 1's ``gnss_leg_s``: 0.05 s for 15 min, 0.2-0.3 s for 1 h to 24 h here);
  with ``background_start`` (``record --nav``) it runs in a worker thread
  while the polls go on, Method 1 giving no rows until it is done.

Method 1's **provisional** position (``/nav/method1/provisional``, the
crew's current position: :data:`PROVISIONAL`, :meth:`LiveNav.live_topic`):
after each poll, its last final row carried on to the last trace epoch at or
before the horizon (:func:`nav.method1.provisional`: the heading, slip and
crab as final, the last speed-filter velocity held), one row a poll, never at
a time already given as final. It is not what replay gives (replay gives
the final rows, ``/nav/method1/solution``), it is at most ``holdback_s`` +
one trace epoch (0.1 s) behind the newest IMU sample in data time, and it is
within a few decimetres of the final row of its time (tests/test_live_nav.py).
Method 2's solution is final when given (its forward filter): it has none.

For the integrity monitor (issue 17): ``on_block(block)`` is called at each
poll with a :class:`LiveBlock` (the rows that became complete, every stream,
and the live states); the monitor may call :meth:`cut_gnss_from` with a time
up to ``keep_s`` in the past. A monitor with a ``tap(topic, message, log_time_ns)``
method is also handed, as they come, what the arrays leave out: the recorder's ``/raw/<device>``
messages (the GSV cycles the contract does not carry) and the fixes the receiver marks lost. Method 2 keeps a checkpoint of its state every
``checkpoint_s`` of data, rewinds to the last one before the cut and re-runs
the kept data with GNSS removed from the cut (further back than the kept
checkpoints: from its initialisation), in pieces of ``CATCH_UP_NS`` of data,
as many a poll as fit in ``CATCH_UP_S`` of wall time (a piece of 10 s costs
about 5 ms here: a cut 60 s back is caught up within the poll that takes it);
Method 1 is initialised at the cut (in its worker, with ``background_start``).
Solution rows already given out are not given again: the corrected past is in
:meth:`finish`'s traces (and in replay).

A method that fails is said once (:attr:`errors`, :attr:`failures`) and
stopped; the other goes on, and so does the recording.

Memory stays flat over a recording of days (issue 19): the store lets go the
rows more than ``retain_s`` behind the horizon (by default ``keep_s`` + Method
1's ``gnss_leg_s``, at least an hour, + a minute) that no runner still reads,
its row numbers counted from the recording's first row (:meth:`_Store.row0`);
once it has, Method 2 keeps no outputs (they were given out) and builds no
final trace (replay's, on the recorded files), and Method 1's results go to
disk past a bounded memory (:func:`nav.method1.state.spill_results`). What
cannot then be done as replay does it (a cut further back than the rows
kept) is said once in :attr:`notes`.
"""

from __future__ import annotations

import copy
import math
import time
from collections import namedtuple

import numpy as np

from nav.dataset import Stream, Trial
from schemas.messages import OUTAGE_START_LABEL, Annotation, NavSolution
from schemas.streams import BY_TOPIC, STREAMS as STREAM_TABLE, columns_of

#: what a monitor is given at each poll: the rows that became complete in (start_ns, end_ns] (start None: from
#: the first), every stream, GNSS after a cut included (a Trial of them), and the live Method 2 state (None before
#: it aligned) and Method 1 state (None before the outage) as they stand before stepping over these rows
LiveBlock = namedtuple("LiveBlock", "start_ns end_ns rows method2 method1")

#: the stream groups live navigation takes (no truth: a live run never sees it)
GROUPS = tuple(s.group for s in STREAM_TABLE if not s.group.startswith("truth"))
#: the piece of data Method 2 steps over at once (ns): a re-run after a rewind goes in pieces of it
CATCH_UP_NS = 10 * 10**9
#: the wall time a poll gives a re-run's pieces (s): a longer re-run (from the initialisation) is spread over polls,
#: the writer loop going on between
CATCH_UP_S = 0.05
#: Method 2's per-step outputs and events are joined in runs of this many steps (about 13 s of data at a poll
#: every 50 ms): a recording then holds a few Python objects per minute of data, not two per step, so that a full
#: garbage collection, which walks every object held and stops the navigation while it does, stays short however
#: long the recording (two a step: 3.5 million over 24 h, a pause of seconds)
JOIN_STEPS = 256
#: the channel of a method's provisional rows (methods whose final rows lag: Method 1's wait for the next DVL ping)
PROVISIONAL = {"method1": "/nav/method1/provisional"}
#: the default ``retain_s`` is ``keep_s`` + Method 1's ``gnss_leg_s`` (at least RETAIN_LEG_S) + RETAIN_MARGIN_S:
#: Method 1 calibrates on the leg replay reads after a cut up to a minute further back than ``keep_s``, and a
#: recording shorter than about an hour keeps every row (its final traces, :meth:`LiveNav.finish`, are whole)
RETAIN_LEG_S = 3600.0
RETAIN_MARGIN_S = 60.0
_TOPIC_GROUP = {s.topic: s.group for s in STREAM_TABLE if s.group in GROUPS}


class LiveNavError(Exception):
    """Live navigation cannot be set up as asked (unknown method, a bad setting)."""


class _Column:
    """A growing array (capacity doubling): ``a`` is the filled part."""

    def __init__(self, first: np.ndarray):
        self.buf = np.empty((max(1024, 2 * len(first)),) + first.shape[1:], first.dtype)
        self.n = 0
        self.extend(first)

    def extend(self, rows: np.ndarray) -> None:
        m = self.n + len(rows)
        if m > len(self.buf):
            buf = np.empty((max(m, 2 * len(self.buf)),) + self.buf.shape[1:], self.buf.dtype)
            buf[:self.n] = self.buf[:self.n]
            self.buf = buf
        self.buf[self.n:m] = rows
        self.n = m

    @property
    def a(self) -> np.ndarray:
        return self.buf[:self.n]


class _Store:
    """The streams received so far as the arrays ``nav.dataset.load`` makes of the file, less the rows let go.

    :meth:`forget_before` lets go a stream's first rows (the live run's bounded memory, :class:`LiveNav`'s
    ``retain_s``): :attr:`base` counts them, so that a row number counted from the recording's first row
    (a runner's row counters) is ``base + `` its index in :meth:`stream`.
    """

    def __init__(self):
        self.pending: dict[str, list] = {}           # topic -> [(bytes, publish_ns, log_ns)]
        self.cols: dict[str, dict[str, _Column]] = {}
        self.late = 0                                # rows that arrived before rows already processed
        self.base: dict[str, int] = {}               # group -> rows let go from its start
        self.forgot_before_ns: int | None = None     # rows before this time were let go (the kept are whole from it)

    def row0(self, group: str) -> int:
        """The row number (from the recording's first row) of the first row kept of ``group``."""
        return self.base.get(group, 0)

    def forget_before(self, t_ns: int, need: dict | None = None, least: float = 0.25) -> None:
        """Let go the rows before ``t_ns`` of every stream, but none from a row number ``need`` gives for its stream
        on (group -> the first row a runner still reads), and of a stream only once they are at least ``least`` of
        its rows kept (the arrays are copied: a few times per ``retain_s``, not at each poll). The kept rows go to
        new arrays: the views handed out before (a worker thread's snapshot) keep the old ones, unchanged."""
        need = need or {}
        for group, have in self.cols.items():
            c_t = have["t_ns"]
            rows = int(np.searchsorted(c_t.a, t_ns, side="left"))
            if group in need:
                rows = min(rows, max(0, int(need[group]) - self.row0(group)))
            if rows <= 0 or rows < least * c_t.n:
                continue
            kept = c_t.n - rows
            for c in have.values():
                buf = np.empty((max(1024, kept + kept // 2),) + c.buf.shape[1:], c.buf.dtype)
                buf[:kept] = c.buf[rows:c.n]
                c.buf, c.n = buf, kept
            self.base[group] = self.row0(group) + rows
            self.forgot_before_ns = int(t_ns) if self.forgot_before_ns is None else max(self.forgot_before_ns, int(t_ns))

    def add(self, topic: str, message, log_time_ns: int) -> None:
        publish = int(getattr(message, "time_ns", 0) or log_time_ns)
        self.pending.setdefault(topic, []).append((message.SerializeToString(), publish, int(log_time_ns)))

    def take(self, done_ns: int) -> None:
        """Decode what is pending into the columns; ``done_ns``: rows at or before it were processed."""
        for topic, items in self.pending.items():
            if not items:
                continue
            spec = BY_TOPIC[topic]
            lay = spec.layout
            data = b"".join(d for d, _, _ in items)
            lengths = np.array([len(d) for d, _, _ in items], np.int64)
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
            buf = np.frombuffer(data, np.uint8) if data else np.zeros(1, np.uint8)
            F, I, P, unusual = lay.decode(buf, starts, lengths)
            for i in np.flatnonzero(unusual).tolist():
                msg = spec.message()
                msg.ParseFromString(data[starts[i]:starts[i] + lengths[i]])
                lay.fill_from(i, msg, F, I, P)
            publish = np.array([p for _, p, _ in items], np.int64)
            log = np.array([g for _, _, g in items], np.int64)
            cols = columns_of(spec, lay, F, I, P, publish, log)
            items.clear()
            self._append(spec.group, cols, done_ns)

    def _append(self, group: str, cols: dict, done_ns: int) -> None:
        if not len(cols["t_ns"]):
            return
        self.late += int(np.sum(cols["t_ns"] <= done_ns))   # the horizon already passed them
        have = self.cols.get(group)
        if have is None:
            t = cols["t_ns"]
            if np.any(np.diff(t) < 0):
                o = np.argsort(t, kind="stable")
                cols = {k: v[o] for k, v in cols.items()}
            self.cols[group] = {k: _Column(np.asarray(v)) for k, v in cols.items()}
            return
        t_have = have["t_ns"].a
        t_new = cols["t_ns"]
        for k, v in cols.items():
            have[k].extend(np.asarray(v))
        if t_new[0] < t_have[-1] or np.any(np.diff(t_new) < 0):
            # out of order: a stable sort of the tail from the first row the new ones precede (as load sorts)
            n_all = have["t_ns"].n
            a = int(np.searchsorted(have["t_ns"].a[:n_all - len(t_new)], t_new.min(), side="right"))
            o = a + np.argsort(have["t_ns"].a[a:], kind="stable")
            for c in have.values():
                c.buf[a:c.n] = c.buf[o]

    def stream(self, group: str) -> Stream:
        have = self.cols.get(group)
        if have is None:
            return Stream(t_ns=np.zeros(0, np.int64))
        return Stream({k: c.a for k, c in have.items()})

    def trial(self, info: dict, annotations: list, gnss_before_ns: int | None = None) -> Trial:
        streams = {g: self.stream(g) for g in GROUPS if g in self.cols}
        if gnss_before_ns is not None:
            for g in ("gnss_fix", "gnss_vel"):
                if g in streams:
                    streams[g] = streams[g].between(None, gnss_before_ns)
        return Trial(streams=streams, info=info, annotations=list(annotations), path="live")


def _ns_after(t_ns: np.ndarray, t0: int, t_end_s: float) -> int:
    """How many rows of sorted ``t_ns`` are at or before ``t_end_s`` s from ``t0`` (compared as the runner compares)."""
    return int(np.searchsorted((t_ns - t0).astype(float) * 1e-9, t_end_s, side="right"))


class _Method2:
    """Method 2 fed block by block (``nav.method2.runner`` live mode), with checkpoints for a rewind."""

    NAME = "method2"

    def __init__(self, config: dict | None, *, checkpoint_ns: int, keep_ns: int, **_):
        from nav.method2.config import Method2Config

        cfg = Method2Config.from_dict(dict(config or {})) if not isinstance(config, Method2Config) else config
        cfg.validate()
        self.config = cfg
        self.state = None
        self.fed: dict[str, int] = {}       # group -> store rows fed (row numbers from the recording's first: _Store.row0)
        self.imu_row = 0                    # store IMU rows fed (the same)
        self.checkpoints: list = []         # (data time ns of the last sample, state copy, fed, imu_row, joined)
        self.joined: dict = {}              # state list -> how many of its first entries are joined runs
        self.checkpoint_ns = int(checkpoint_ns)   # data time between checkpoints
        self.keep_ns = int(keep_ns)               # how far back a cut may reach through them
        self.next_checkpoint_ns = None
        self.last_try_ns = None
        self.waiting = "no data yet"        # why there is no state yet
        self.notes: list[str] = []          # what could not be done as replay does it (LiveNav.notes)
        self.noted_init = False             # the (re)initialisation on the rows kept said (once)

    # ---- state copies

    @staticmethod
    def _copy(state):
        from nav.method2.kernel import FilterState

        c = copy.copy(state)
        # the kernel writes the filter state in place: copied; the aids and the kind times are never written
        # in place (a step appends by making new arrays, the monitor scales into new arrays): shared
        c.filt = FilterState(*(np.array(a, copy=True) for a in state.filt))
        c.monitor = copy.deepcopy(state.monitor)
        for f in ("kind_t", "live_closed", "live_last_i"):
            setattr(c, f, dict(getattr(state, f)))
        c.live_grow = {}                    # the growing buffers stay the original's (the copy grows its own)
        for f in ("cf_parts", "outputs", "block_events"):
            setattr(c, f, list(getattr(state, f)))
        return c

    def checkpoint(self, t_ns: int, keep_ns: int) -> None:
        self.checkpoints.append((t_ns, self._copy(self.state), dict(self.fed), self.imu_row, dict(self.joined)))
        while len(self.checkpoints) > 2 and self.checkpoints[1][0] < t_ns - keep_ns:
            self.checkpoints.pop(0)

    def _checkpoint_due(self) -> None:
        """A checkpoint when the data stepped have reached the next ``checkpoint_ns`` boundary."""
        t_ns = self.taken_ns()
        if self.next_checkpoint_ns is None or t_ns >= self.next_checkpoint_ns:
            self.checkpoint(t_ns, self.keep_ns)
            self.next_checkpoint_ns = (t_ns // self.checkpoint_ns + 1) * self.checkpoint_ns

    def taken_ns(self) -> int | None:
        """The data time stepped to (ns), None before the filter starts."""
        st = self.state
        return None if st is None else int(st.inp.t0 + round(float(st.live_last_t) * 1e9))

    def rewind(self, cut_ns: int) -> bool:
        """Back to the last checkpoint strictly before ``cut_ns`` (True), or to nothing: re-initialise (False)."""
        for t_ns, st, fed, row, joined in reversed(self.checkpoints):
            if t_ns < cut_ns:
                self.state, self.fed, self.imu_row, self.joined = self._copy(st), dict(fed), row, dict(joined)
                self.checkpoints = [c for c in self.checkpoints if c[0] <= t_ns]
                self.state.outage_start_ns = cut_ns
                self.next_checkpoint_ns = None
                return True
        self.state, self.fed, self.imu_row, self.checkpoints, self.joined = None, {}, 0, [], {}
        self.last_try_ns = None
        self.next_checkpoint_ns = None
        return False

    # ---- running

    def run(self, store: _Store, info, annotations, horizon_ns: int, cut_ns, final: bool = False) -> list:
        """One poll's steps: :meth:`advance`, then (a re-run after a rewind) more pieces while ``CATCH_UP_S`` of wall
        time allows, with a checkpoint at each ``checkpoint_ns`` of data; the Outputs (a list)."""
        outs = self.advance(store, info, annotations, horizon_ns, cut_ns, final)
        if self.state is None:
            return outs
        self._checkpoint_due()
        budget = time.perf_counter() + CATCH_UP_S
        while self.behind(store, horizon_ns) and time.perf_counter() < budget:
            outs += self.advance(store, info, annotations, horizon_ns, cut_ns, final)
            self._checkpoint_due()
        return outs

    def provisional(self, cut_ns) -> list:
        """Method 2 has no provisional rows (its rows are final as they come)."""
        return []

    def behind(self, store: _Store, horizon_ns: int) -> bool:
        """Whether a (non-final) :meth:`advance` to the horizon has IMU rows left to step (a re-run in pieces)."""
        if self.state is None:
            return False
        return self.imu_row < store.row0("imu") + _horizon_end(store.stream("imu"), horizon_ns)

    def keep_from_ns(self) -> int | None:
        """Method 2 reads by row number (:meth:`need`), not by time: None."""
        return None

    def need(self) -> dict:
        """Per stream the first store row (from the recording's first) this runner may still read: its rows fed and
        its checkpoints' (a rewind re-reads from there), less the one before (the gyrocompass's decimation)."""
        if self.state is None:
            return {}
        marks = [(self.fed, self.imu_row)] + [(fed, row) for _, _, fed, row, _ in self.checkpoints]
        need = {"imu": min(row for _, row in marks)}
        for g in ("gnss_fix", "gnss_vel", "dvl") + (("heading",) if self.config.heading_aid == "gyrocompass" else ()):
            need[g] = max(0, min(fed.get(g, 0) for fed, _ in marks) - 1)
        return need

    def advance(self, store: _Store, info, annotations, horizon_ns: int, cut_ns, final: bool = False):
        """Step up to the horizon, at most ``CATCH_UP_NS`` of data (unless final); returns the Outputs of the steps
        (a list)."""
        from nav.method2 import runner
        from nav.method2.kernel import ImuBlock

        if self.state is None:
            grid = int(runner.INIT_GRID_S * 1e9)
            if not final and self.last_try_ns is not None and horizon_ns // grid == self.last_try_ns // grid:
                return []     # the alignment is tried once a new grid second is complete
            self.last_try_ns = horizon_ns
            from nav.method2.config import Method2Error

            trial = store.trial(info, annotations)
            if store.forgot_before_ns is not None and not self.noted_init:
                self.noted_init = True
                self.notes.append(f"live navigation: method2 (re)initialised on the rows kept from "
                                  f"{_utc(store.forgot_before_ns)} (the earlier rows were let go: retain_s); replay "
                                  f"of the files, which initialises from their start, differs from here")
            try:
                st = runner.init(self.config, trial, cut_ns, live=True, horizon_ns=None if final else horizon_ns)
            except Method2Error as exc:
                if final:
                    raise
                self.waiting = str(exc)     # too little data yet (no GNSS, too few samples): tried again later
                return []
            if st is None:
                self.waiting = "aligning"
                return []
            self.waiting = ""
            st.derive_attitude = True    # the complementary roll/pitch rows from the step's own filter
            self.state = st
            t0, t_al = st.inp.t0, float(st.inp.imu_t[st.al.i0])
            # what init holds: the rows at or before the alignment sample; the IMU up to it
            self.fed = {g: store.row0(g) + _ns_after(store.stream(g).t_ns, t0, t_al)
                        for g in ("gnss_fix", "gnss_vel", "dvl", "heading")}
            imu = store.stream("imu")
            good = np.isfinite(imu["omega_ib_b"]).all(axis=1) & np.isfinite(imu["f_ib_b"]).all(axis=1)
            self.imu_row = store.row0("imu") + int(np.searchsorted(np.cumsum(good), st.al.i0 + 1)) + 1
        st = self.state
        st.outage_start_ns = cut_ns
        imu = store.stream("imu")
        t0 = st.inp.t0
        r0 = store.row0("imu")
        row = self.imu_row - r0                 # the first row to step, in the kept rows
        if row < 0:
            raise RuntimeError(f"method2: IMU rows it has not stepped were let go ({-row} rows)")
        end = len(imu) if final else _horizon_end(imu, horizon_ns)
        if not final and end > row:    # a catch-up (after a rewind) in pieces (LiveNav._poll: CATCH_UP_S)
            end = min(end, int(np.searchsorted(imu.t_ns, imu.t_ns[row] + CATCH_UP_NS, side="left")) + 1)
        if end <= row:
            return []
        rows = slice(row, end)
        w, f = np.asarray(imu["omega_ib_b"][rows], float), np.asarray(imu["f_ib_b"][rows], float)
        good = np.isfinite(w).all(axis=1) & np.isfinite(f).all(axis=1)
        t = ((imu.t_ns[rows] - t0).astype(float) * 1e-9)[good]
        self.imu_row = r0 + end
        if not len(t):
            return []
        block = ImuBlock(t, np.ascontiguousarray(w[good]), np.ascontiguousarray(f[good]), st.next_sample, final)
        meas = self._measurements(store, t0, float(t[-1]), cut_ns)
        st, out = runner.step(st, runner.Block(block, meas))
        self.state = st
        if store.forgot_before_ns is not None:
            # rows were let go: the final trace (which reads the whole trial) is replay's; the outputs, given out
            # as the solution rows, are not kept (the last complementary row stays: the next step starts from it)
            st.outputs, st.block_events, st.cf_parts = [], [], [st.cf_parts[-1][-1:].copy()]
            self.joined = {}
        else:
            self._join(st)
        return [out]

    def _join(self, st) -> None:
        """The steps' outputs, events and complementary rows after the joined runs made one run each, once there are
        JOIN_STEPS of them (what ``runner.finish`` gives is the same: it joins them all, field by field, in order;
        a checkpoint's copies of the lists keep the parts they hold)."""
        from nav.method2.events import Events
        from nav.method2.kernel import Outputs

        a = self.joined.get("outputs", 0)
        if len(st.outputs) - a >= JOIN_STEPS and len(st.block_events) == len(st.outputs):
            outs, evs = st.outputs[a:], st.block_events[a:]
            st.outputs = st.outputs[:a] + [Outputs(*(np.concatenate([getattr(o, f) for o in outs]) if f != "counts"
                                                     else sum(o.counts for o in outs) for f in Outputs._fields))]
            st.block_events = st.block_events[:a] + [Events(*(np.concatenate([getattr(e, f) for e in evs])
                                                              for f in Events._fields))]
            self.joined["outputs"] = a + 1
        # the complementary rows: the last part stays as it is (the next step continues from its last row)
        b = self.joined.get("cf_parts", 1)     # init's rows up to the alignment stay the first part
        if len(st.cf_parts) - 1 - b >= JOIN_STEPS:
            st.cf_parts = st.cf_parts[:b] + [np.concatenate(st.cf_parts[b:-1]), st.cf_parts[-1]]
            self.joined["cf_parts"] = b + 1

    def _measurements(self, store: _Store, t0: int, t_end_s: float, cut_ns):
        from nav.method2.alignment import dvl_rows, gnss_fix_rows, gnss_velocity_rows
        from nav.method2.runner import Measurements

        cfg = self.config
        got = {}
        for g in ("gnss_fix", "gnss_vel", "dvl"):
            s, r0 = store.stream(g), store.row0(g)
            a = max(0, self.fed.get(g, 0) - r0)
            b = max(a, _ns_after(s.t_ns, t0, t_end_s))
            part = s.slice(slice(a, b))
            self.fed[g] = r0 + b
            if g != "dvl" and cut_ns is not None and len(part):
                part = part.between(None, cut_ns)
            got[g] = part
        gp_t, gp_llh, gp_sd = gnss_fix_rows(got["gnss_fix"], t0, cfg)
        gv_t, gv_v, gv_sd = gnss_velocity_rows(got["gnss_vel"], t0, cfg)
        dv_t, dv_v, dv_ok = dvl_rows(got["dvl"], t0, cfg)
        hd_t, hd_psi = self._gyrocompass(store, t0, t_end_s)
        return Measurements(gp_t, gp_llh, gp_sd, gv_t, gv_v, gv_sd, dv_t, dv_v, dv_ok,
                            hd_t, hd_psi, np.zeros(0), np.zeros((0, 2)))

    def _gyrocompass(self, store: _Store, t0: int, t_end_s: float):
        """The gyrocompass rows as init decimates them (the first sample of each 1/rate bin, then the valid ones):
        a sample's fate depends on the one before it only, so the rows of a block are those of the whole."""
        from nav.method2.runner import _decimate

        none = np.zeros(0), np.zeros(0)
        if self.config.heading_aid != "gyrocompass":
            return none
        s, r0 = store.stream("heading"), store.row0("heading")
        a = max(0, self.fed.get("heading", 0) - r0)
        b = max(a, _ns_after(s.t_ns, t0, t_end_s))
        self.fed["heading"] = r0 + b
        if b == a:
            return none
        lo = max(0, a - 1)
        t = (s.t_ns[lo:b] - t0).astype(float) * 1e-9
        keep = np.zeros(len(t), bool)
        keep[_decimate(t, self.config.gyrocompass_rate_hz)] = True
        psi = np.asarray(s["heading_rad"][lo:b], float)
        keep &= np.asarray(s["valid"][lo:b], bool) & np.isfinite(psi)
        if a > 0:
            t, psi, keep = t[1:], psi[1:], keep[1:]
        return t[keep], psi[keep]

    def solutions(self, outs, cut_ns) -> list[NavSolution]:
        if not outs:
            return []
        t0 = self.state.inp.t0
        msgs = []
        for out in outs:
            for k in range(len(out.t)):
                nav = out.nav[k]
                t_ns = int(t0 + round(float(out.t[k]) * 1e9))
                msgs.append(NavSolution(
                    time_ns=t_ns, method=self.NAME, latitude_deg=float(np.degrees(nav[0])),
                    longitude_deg=float(np.degrees(nav[1])), height_m=float(nav[2]),
                    roll_rad=float(nav[6]), pitch_rad=float(nav[7]), yaw_rad=float(np.mod(nav[8], 2 * np.pi)),
                    sd_north_m=float(np.sqrt(max(out.pd[k, 6], 0.0))), sd_east_m=float(np.sqrt(max(out.pd[k, 7], 0.0))),
                    gnss_denied=cut_ns is not None and t_ns >= cut_ns))
                msgs[-1].v_n.x, msgs[-1].v_n.y, msgs[-1].v_n.z = (float(v) for v in nav[3:6])
        return msgs

    def finish(self, store: _Store, info, annotations, cut_ns):
        from nav.method2 import runner

        if self.state is None:
            return None
        if store.forgot_before_ns is not None:
            return None          # the trial is no longer whole (LiveNav's retain_s): its trace is replay's
        self.state.trial = store.trial(info, annotations)
        return runner.finish(self.state)


def _horizon_end(imu: Stream, horizon_ns: int) -> int:
    """The end of the IMU rows a non-final step of Method 2 takes: those at or before the horizon, less the last
    sample, which is left for the final block (the kernel closes the run on it, as replay's last block)."""
    return min(len(imu) - 1, int(np.searchsorted(imu.t_ns, horizon_ns, side="right")))


class _Method1:
    """Method 1 from the outage start: init on the GNSS leg, then a step per poll.

    The start (``init`` on the GNSS leg and the steps until the method is
    calibrated: the speed filter over the leg, the alignment, the ship model's
    verdict) costs time in proportion to the leg it reads, at most the last ``gnss_leg_s`` (an hour: 0.2-0.3 s
    here, after 1 h or 24 h of recording: ``bench/bench_method1_start.py``). With
    ``background`` it runs in a worker thread, on the data up to the horizon
    of the poll that started it, while the polls go on (the writer loop and
    Method 2 do not wait; the numba loops it calls release the GIL): Method 1
    has no state and gives no rows until the poll that finds the worker done,
    which then steps it over the data that came meanwhile. The same calls on
    the same rows: the same result as in line.
    """

    NAME = "method1"

    def __init__(self, config: dict | None, *, background: bool = False, **_):
        from nav import method1

        cfg = method1._config(config)     # a bad key is said now, not at the outage
        self.config = config
        self.background = background
        self.state = None
        self.fed_ns = None          # the IMU and DVL rows before this were stepped
        self.t_out = None
        self.job = None             # the start running in a worker thread: a _Start
        self.starts_in_thread = 0   # workers started
        self.start_wall_s = 0.0     # the workers' wall time, in all (s)
        self.notes: list[str] = []  # what could not be done as replay does it (LiveNav.notes)
        self.leg_s = float(cfg["gnss_leg_s"])

    def starting(self) -> bool:
        """Whether the start is running in its worker thread."""
        return self.job is not None

    def rewind(self, cut_ns: int) -> None:
        if self.t_out is None or cut_ns < self.t_out:
            self.state, self.fed_ns, self.t_out, self.job = None, None, None, None   # a worker's result: dropped

    def taken_ns(self) -> int | None:
        """The data time stepped to (ns), None before it runs."""
        return None if self.fed_ns is None else int(self.fed_ns - 1)

    def keep_from_ns(self) -> int | None:
        """The earliest data time it still reads (it reads by time): the rows it has stepped to, or its worker's
        start will have; None when neither."""
        marks = [t for t in (self.fed_ns, None if self.job is None else self.job.end_ns) if t is not None]
        return min(marks) if marks else None

    def need(self) -> dict:
        """Method 1 reads by time (:meth:`keep_from_ns`), not by row number: {}."""
        return {}

    def run(self, store: _Store, info, annotations, horizon_ns: int, cut_ns, final: bool = False) -> list:
        """One poll's steps (:meth:`advance`; its start may be in a worker thread)."""
        return self.advance(store, info, annotations, horizon_ns, cut_ns, final)

    def advance(self, store: _Store, info, annotations, horizon_ns: int, cut_ns, final: bool = False):
        from nav import method1

        if cut_ns is None:
            return []
        imu = store.stream("imu")
        if not len(imu):
            return []
        outs = []
        if self.job is not None:
            if not final and self.job.thread.is_alive():
                return []
            outs += self._collect()
        end = int(imu.t_ns[-1]) + 1 if final else horizon_ns + 1
        if self.state is None:
            if not final and horizon_ns < cut_ns:
                return []
            leg = store.trial(info, annotations, gnss_before_ns=cut_ns)
            lost = store.forgot_before_ns
            if lost is not None and (self.leg_s <= 0 or lost > cut_ns - int(self.leg_s * 1e9)):
                self.notes.append(f"live navigation: method1 calibrates on the GNSS leg kept, from {_utc(lost)}, not "
                                  f"on its last gnss_leg_s before the outage start at {_utc(cut_ns)} (the earlier rows "
                                  f"were let go: retain_s); replay of the files differs")
            if self.background and not final:
                self.t_out = cut_ns
                self._submit(_snapshot(leg, end), cut_ns, end, first=True)
                return outs
            self.state = _method1_init(self.config, leg, cut_ns)
            self.fed_ns, self.t_out = cut_ns, cut_ns
        if self.fed_ns is None:
            return outs
        trial = store.trial(info, annotations)
        if end > self.fed_ns:
            if self.background and not final and not self.state.calibrated:
                # the first steps calibrate on the whole leg: in the worker too
                self._submit(_snapshot(trial, end), self.fed_ns, end, first=False)
                return outs
            self.state, out = method1.step(self.state, method1.after(trial, self.fed_ns, end))
            self.fed_ns = end
            outs.append(out)
        if final:
            out, self.trace = method1.finish(self.state)
            outs.append(out)
        return outs

    def _submit(self, trial: Trial, start_ns: int, end_ns: int, first: bool) -> None:
        """Start a worker on ``trial`` (rows before ``end_ns``): ``init`` (``first``) and a step over
        [start_ns, end_ns); the state is the worker's until :meth:`_collect`."""
        import threading

        from nav import method1

        job = _Start(None, self.state, None, None, end_ns)
        self.state = None           # the worker's now: no provisional row, no monitor view of it meanwhile

        def work():
            t = time.perf_counter()
            try:
                st = _method1_init(self.config, trial, start_ns) if first else job.state
                st, out = method1.step(st, method1.after(trial, start_ns, end_ns))
                job.state, job.out = st, out
            except Exception as exc:  # noqa: BLE001 - said by the poll that collects it
                job.error = exc
            job.wall_s = time.perf_counter() - t

        job.thread = threading.Thread(target=work, name="method1-start", daemon=True)
        self.job = job
        self.starts_in_thread += 1
        job.thread.start()

    def _collect(self) -> list:
        job, self.job = self.job, None
        job.thread.join()
        self.start_wall_s += job.wall_s
        if job.error is not None:
            raise job.error
        self.state, self.fed_ns = job.state, job.end_ns
        return [job.out]

    def solutions(self, outs, cut_ns) -> list[NavSolution]:
        msgs = []
        for out in outs:
            for k in range(len(out["t_ns"])):
                course, speed = float(out["course_rad"][k]), float(out["speed_mps"][k])
                m = NavSolution(time_ns=int(out["t_ns"][k]), method=self.NAME,
                                latitude_deg=float(np.degrees(out["lat_rad"][k])),
                                longitude_deg=float(np.degrees(out["lon_rad"][k])), height_m=float("nan"),
                                roll_rad=float("nan"), pitch_rad=float("nan"),
                                yaw_rad=float(np.mod(out["heading_rad"][k], 2 * np.pi)),
                                sd_north_m=float("nan"), sd_east_m=float("nan"), gnss_denied=True)
                m.v_n.x, m.v_n.y, m.v_n.z = speed * np.cos(course), speed * np.sin(course), 0.0
                msgs.append(m)
        return msgs

    def provisional(self, cut_ns) -> list[NavSolution]:
        """The provisional row after the last advance (:func:`nav.method1.provisional`): [] or [a NavSolution]."""
        from nav import method1

        if self.state is None:
            return []
        p = method1.provisional(self.state)
        return [] if p is None else self.solutions([p], cut_ns)

    def finish(self, store, info, annotations, cut_ns):
        """The trace (after the final advance); None without an outage."""
        return getattr(self, "trace", None)


def _method1_init(config, leg: Trial, cut_ns: int):
    """:func:`nav.method1.init`, its state's results (the trace's rows) then on disk past a bounded memory and its
    running sums' heads let go as the block replay holds them (:func:`nav.method1.state.spill_results`,
    :class:`nav.spill.Spill`: ``$TMPDIR``): an outage of days does not grow the process (issue 19)."""
    from nav import method1
    from nav.method1.state import spill_results
    from nav.spill import Spill

    state = method1.init(config, leg, cut_ns)
    spill_results(state, Spill())
    return state


class _Start:
    """Method 1's start in a worker thread (:meth:`_Method1._submit`)."""

    def __init__(self, thread, state, out, error, end_ns):
        self.thread, self.state, self.out, self.error, self.end_ns = thread, state, out, error, end_ns
        self.wall_s = 0.0


def _snapshot(trial: Trial, end_ns: int) -> Trial:
    """The rows of ``trial`` before ``end_ns``, as views: rows already at or before the horizon are not written
    again by the store (a later row that precedes them is counted late), so a worker may read them while the
    store grows."""
    streams = {g: s.between(None, end_ns) for g, s in trial.streams.items()}
    return Trial(streams=streams, info=trial.info, annotations=list(trial.annotations), path=trial.path)


_RUNNERS = {"method1": _Method1, "method2": _Method2}


class LiveNav:
    """Navigate live on the messages of a recording (module docstring).

    Parameters
    ----------
    methods : "1", "2", "both", or a list of method names
    info : the dataset metadata (``seatrial.dataset``), as the file will hold it
    config : mapping method name -> that method's config dict
    gnss_until : the live outage start: int ns since the epoch, or a spec as ``replay --outage-start``
        reads it (seconds or a duration from the first IMU sample, "15min"; or a UTC time); None: GNSS
        throughout unless cut
    holdback_s : data time the horizon stays behind the newest IMU sample (s)
    checkpoint_s : data time between Method 2's checkpoints (s)
    keep_s : how far back a cut may reach through the checkpoints (s); further back Method 2 re-runs from its start
    on_block : callable(LiveBlock) for a monitor, or None
    retain_s : data time the store keeps behind the horizon (s), the rows before let go (memory stays flat over a
        recording of days, issue 19); None: ``keep_s`` + Method 1's ``gnss_leg_s`` (at least
        :data:`RETAIN_LEG_S`, an hour) + :data:`RETAIN_MARGIN_S`: what the methods can still need (everything
        when Method 1 runs with ``gnss_leg_s`` 0: the whole leg); ``math.inf``: everything. Rows a runner has
        not stepped, or a kept checkpoint re-reads, are kept whatever the setting. Once rows were let go, Method 2's final trace is not built (:meth:`finish`: it reads
        the whole trial; it is replay's) and what cannot be done as replay does it is said in :attr:`notes`
    background_start : Method 1's start (its initialisation on the GNSS leg, whose cost grows with the leg) in a
        worker thread while the polls go on (``record --nav`` sets it; :class:`_Method1`); False: within the poll
        that reaches the outage start (a feed faster than real time then sees the same rows at the same polls)
    """

    def __init__(self, methods, info: dict | None = None, config: dict | None = None, *,
                 gnss_until=None, holdback_s: float = 0.2, checkpoint_s: float = 10.0,
                 keep_s: float = 300.0, on_block=None, background_start: bool = False,
                 retain_s: float | None = None):
        from nav.replay import ReplayError, method_names

        try:
            names = method_names(methods)
        except ReplayError as exc:
            raise LiveNavError(f"--nav: {exc}") from None
        config = dict(config or {})
        for k in config:
            if k not in _RUNNERS:
                raise LiveNavError(f"nav config for unknown method {k!r}")
        if holdback_s < 0 or checkpoint_s <= 0 or keep_s < 0:
            raise LiveNavError("holdback_s and keep_s must be >= 0, checkpoint_s > 0")
        self.info = _as_read(dict(info or {}))
        self.holdback_ns = int(holdback_s * 1e9)
        self.runners = {n: _RUNNERS[n](config.get(n), background=background_start,
                                       checkpoint_ns=int(checkpoint_s * 1e9), keep_ns=int(keep_s * 1e9))
                        for n in names}
        if retain_s is None:
            leg_s = self.runners["method1"].leg_s if "method1" in self.runners else 0.0
            retain_s = (math.inf if "method1" in self.runners and leg_s <= 0
                        else keep_s + max(leg_s, RETAIN_LEG_S) + RETAIN_MARGIN_S)
        if not retain_s >= 0:
            raise LiveNavError("retain_s must be >= 0")
        self.retain_ns = None if math.isinf(retain_s) else int(retain_s * 1e9)
        self.notes: list[str] = []         # what could not be done as replay does it (rows let go), each said once
        self.cut_ns = None
        self._until = gnss_until
        if gnss_until is not None and not isinstance(gnss_until, (int, np.integer)):
            from nav.replay import ReplayError, parse_time

            try:
                parse_time(gnss_until, 0, "[nav] gnss_until")
            except ReplayError as exc:
                raise LiveNavError(str(exc)) from None
        self.on_block = on_block
        self.guard = None                           # the GNSS integrity monitor feeding on on_block (nav.integrity.live), if any
        self.store = _Store()
        self.annotations: list = []        # the outage-start annotations given out (also returned by poll)
        self._new_annotations: list = []
        self.horizon_ns: int | None = None
        self.newest_imu_ns: int | None = None
        self.errors: dict[str, str] = {}   # method -> the error that stopped it
        self.failures = 0                  # errors caught (navigation or monitor), each said once
        self.monitor_error = ""
        self._pending_cut: int | None = None
        self.solutions = 0
        self.cpu_s = 0.0
        self.rewinds = 0
        self._last_given: dict[str, int] = {}
        self._last_provisional: dict[str, int] = {}
        self.provisionals = 0              # provisional rows given out (PROVISIONAL)
        self.current: dict[str, NavSolution] = {}   # method -> its newest row given out, provisional or final
        self.traces: dict = {}             # method -> its Trace, after finish (None: it has none)
        if isinstance(gnss_until, (int, np.integer)):
            self._set_until(int(gnss_until))

    def _set_until(self, t_ns: int) -> None:
        self._until = None
        self.cut_ns = t_ns
        self._annotate(t_ns, "live navigation: GNSS not used from here ([nav] gnss_until)")

    # ---- input

    def add(self, topic: str, message, log_time_ns: int) -> None:
        """One parsed message (the recorder's on_message); streams live navigation does not use are ignored."""
        tap = getattr(self.on_block, "tap", None)   # the monitor's tap: what the arrays do not carry
        if tap is not None and (topic.startswith("/raw/") or (topic == "/gnss/fix" and message.invalid)):
            try:
                tap(topic, message, log_time_ns)
            except Exception as exc:  # noqa: BLE001 - the monitor never stops the navigation
                self.monitor_error = self.monitor_error or f"{type(exc).__name__}: {exc}"
        if topic not in _TOPIC_GROUP:
            return
        self.store.add(topic, message, log_time_ns)
        if topic == "/imu":
            t = int(getattr(message, "time_ns", 0) or log_time_ns)
            if self.newest_imu_ns is None:
                if self._until is not None:   # a time from the first IMU sample
                    from nav.replay import parse_time

                    self._set_until(parse_time(self._until, t, "[nav] gnss_until"))
            if self.newest_imu_ns is None or t > self.newest_imu_ns:
                self.newest_imu_ns = t

    __call__ = add

    def cut_gnss_from(self, t_ns: int, text: str = "") -> None:
        """Stop using GNSS from ``t_ns`` (it may be in the past); taken at the next poll. The earliest cut holds."""
        t_ns = int(t_ns)
        if self.cut_ns is not None and t_ns >= self.cut_ns:
            return
        if self._pending_cut is None or t_ns < self._pending_cut:
            self._pending_cut = t_ns
            self._cut_text = text or "live navigation: GNSS not used from here (cut)"

    # ---- running

    def poll(self, final: bool = False) -> list[tuple[str, object]]:
        """Step the methods up to the horizon; the new messages to write: ``(topic, NavSolution | Annotation)``
        (final rows on ``/nav/<method>/solution``, Method 1's provisional row on :data:`PROVISIONAL`'s channel)."""
        c0 = time.process_time()
        try:
            return self._poll(final)
        finally:
            self.cpu_s += time.process_time() - c0

    def _poll(self, final: bool) -> list:
        done = self.horizon_ns if self.horizon_ns is not None else -(2**62)
        self.store.take(done)
        out: list = []
        if self.newest_imu_ns is None:
            return out
        horizon = self.newest_imu_ns - self.holdback_ns
        start = self.horizon_ns
        if self.horizon_ns is not None and horizon < self.horizon_ns:
            horizon = self.horizon_ns
        self.horizon_ns = horizon
        if self._pending_cut is not None:
            self._apply_cut()
        if self.on_block is not None and (start is None or horizon > start):
            self._monitor(start, horizon)
            if self._pending_cut is not None:
                self._apply_cut()
        for name, r in self.runners.items():
            if name in self.errors:
                continue
            try:
                outs = r.run(self.store, self.info, self.annotations, horizon, self.cut_ns, final)
                msgs = r.solutions(outs, self.cut_ns)
                prov = [] if final else r.provisional(self.cut_ns)
            except Exception as exc:  # noqa: BLE001 - navigation never stops the recording
                self.errors[name] = f"{type(exc).__name__}: {exc}"
                self.failures += 1
                continue
            out += self._given(name, msgs)
            out += self._given_provisional(name, prov)
        self._let_go(horizon)
        out = [("/annotations", a) for a in self._new_annotations] + out
        self._new_annotations = []
        return out

    def _let_go(self, horizon_ns: int) -> None:
        """Let go the store's rows older than ``retain_s`` behind the horizon that no runner still reads; gather
        the runners' notes."""
        for r in self.runners.values():
            while r.notes:
                self.notes.append(r.notes.pop(0))
        if self.retain_ns is None:
            return
        t_from = horizon_ns - self.retain_ns
        need: dict = {}
        for name, r in self.runners.items():
            if name in self.errors:
                continue
            t = r.keep_from_ns()
            if t is not None:
                t_from = min(t_from, int(t))
            for g, row in r.need().items():
                need[g] = min(need.get(g, row), row)
        self.store.forget_before(t_from, need)

    def _given(self, name: str, msgs: list) -> list:
        """The rows after the last one given out (a rewind re-runs rows already given: not given again)."""
        last = self._last_given.get(name)
        if last is not None:
            msgs = [m for m in msgs if m.time_ns > last]
        if msgs:
            self._last_given[name] = msgs[-1].time_ns
            self._set_current(name, msgs[-1])
        self.solutions += len(msgs)
        return [(f"/nav/{name}/solution", m) for m in msgs]

    def _given_provisional(self, name: str, msgs: list) -> list:
        """The provisional rows later than every row of the method given out (final or provisional)."""
        last = max(self._last_given.get(name, -(2**62)), self._last_provisional.get(name, -(2**62)))
        msgs = [m for m in msgs if m.time_ns > last]
        if msgs:
            self._last_provisional[name] = msgs[-1].time_ns
            self._set_current(name, msgs[-1])
        self.provisionals += len(msgs)
        return [(PROVISIONAL[name], m) for m in msgs]

    def live_topic(self, name: str) -> str:
        """The channel of a method's current position, for the crew (NMEA out, the status line): its provisional
        rows where it has them (:data:`PROVISIONAL`), else its solution."""
        return PROVISIONAL.get(name, f"/nav/{name}/solution")

    def _set_current(self, name: str, m: NavSolution) -> None:
        c = self.current.get(name)
        if c is None or m.time_ns > c.time_ns:
            self.current[name] = m

    def current_ns(self, name: str) -> int | None:
        """The time of the newest row of a method given out, provisional or final (ns); None before its first."""
        c = self.current.get(name)
        return None if c is None else int(c.time_ns)

    def final_ns(self, name: str) -> int | None:
        """The time of the newest final row of a method given out (ns); None before its first."""
        return self._last_given.get(name)

    def _monitor(self, start, end) -> None:
        rows = {}
        for g in GROUPS:
            s = self.store.stream(g)
            if len(s):
                rows[g] = s.between(None if start is None else start + 1, end + 1)
        m2, m1 = self.runners.get("method2"), self.runners.get("method1")
        block = LiveBlock(start, end, Trial(streams=rows, info=self.info, path="live"),
                          None if m2 is None else m2.state, None if m1 is None else m1.state)
        try:
            self.on_block(block)
        except Exception as exc:  # noqa: BLE001 - a monitor never stops the navigation nor the recording
            self.monitor_error = f"{type(exc).__name__}: {exc}"
            self.failures += 1
            self.on_block = None

    def _apply_cut(self) -> None:
        t_ns, self._pending_cut = self._pending_cut, None
        if self.cut_ns is not None and t_ns >= self.cut_ns:
            return
        self.cut_ns = t_ns
        self.rewinds += 1
        self._annotate(t_ns, self._cut_text)
        for r in self.runners.values():
            r.rewind(t_ns)

    def _annotate(self, t_ns: int, text: str) -> None:
        a = Annotation(start_ns=int(t_ns), end_ns=int(t_ns), label=OUTAGE_START_LABEL, text=text,
                       author="seatrial live navigation")
        self.annotations = [x for x in self.annotations if x.start_ns <= t_ns] + [_annotation(a)]
        self._new_annotations.append(a)

    def finish(self) -> list[tuple[str, object]]:
        """The data have ended: step every method to the end; the last messages. The traces go to :attr:`traces`."""
        c0 = time.process_time()
        out = self._poll(False) if self.newest_imu_ns is not None else []
        self.store.take(self.horizon_ns or 0)
        if self._pending_cut is not None:
            self._apply_cut()
        for name, r in self.runners.items():
            self.traces[name] = None
            if name in self.errors:
                continue
            try:
                outs = r.advance(self.store, self.info, self.annotations, self.newest_imu_ns or 0, self.cut_ns,
                                 final=True)
                msgs = r.solutions(outs, self.cut_ns) if r.state is not None else []
                self.traces[name] = r.finish(self.store, self.info, self.annotations, self.cut_ns)
            except Exception as exc:  # noqa: BLE001 - navigation never stops the recording
                self.errors[name] = f"{type(exc).__name__}: {exc}"
                self.failures += 1
                continue
            out += self._given(name, msgs)
        out += [("/annotations", a) for a in self._new_annotations]
        self._new_annotations = []
        self.cpu_s += time.process_time() - c0
        return out

    def taken_ns(self, name: str) -> int | None:
        """The data time a method has stepped to (ns), None before it runs."""
        return self.runners[name].taken_ns()

    @property
    def lag_ns(self) -> int | None:
        """How far the data Method 2 (else Method 1) has stepped stand behind the newest IMU sample, ns."""
        if self.newest_imu_ns is None:
            return None
        for name in ("method2", "method1"):
            if name in self.runners:
                t = self.taken_ns(name)
                if t is not None:
                    return int(self.newest_imu_ns - t)
        return None


def warm_up(methods) -> float:
    """Load (or compile) the methods' machine code before the data come, so that the first steps do not lag.

    Method 2: :func:`nav.method2.warm_up`. Method 1: :func:`nav.method1.warm_up`,
    a run over a short simulated trial (2.5 minutes, outage at 90 s; the first
    call of its direction filter costs 2 s otherwise, at the outage start).
    Returns the seconds it took.
    """
    from nav.replay import method_names

    t = time.perf_counter()
    names = method_names(methods)
    if "method2" in names:
        from nav import method2

        method2.warm_up()
    if "method1" in names:
        from nav import method1

        method1.warm_up()
    return time.perf_counter() - t


def freeze_setup() -> int:
    """Take the objects alive now out of the garbage collector's full collections (``gc.collect()``, ``gc.freeze()``).

    Called once the set-up is done (the modules, numba's machine code, the
    config: what the process keeps to its end). A full collection walks every
    object tracked, and the navigation waits while it does: about 0.1 s for the
    160 000 objects of the set-up on this machine, at every full collection of
    the recording. Frozen, they are never walked again (nor freed: they were
    kept to the end anyway); the collections walk what was made after. Returns
    how many objects were frozen.
    """
    import gc

    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def _annotation(a: Annotation):
    from nav.dataset import Annotation as Ann

    return Ann(a.start_ns, a.end_ns, a.label, a.text)


def _utc(t_ns: int) -> str:
    from schemas.annotations import utc

    return utc(int(t_ns))


def _as_read(info: dict) -> dict:
    """The metadata as the reader gives it back (values JSON-encoded by the writer, decoded by the reader)."""
    from schemas.dataset import _meta_value, decode_metadata_values

    return decode_metadata_values({k: _meta_value(v) for k, v in info.items()})


__all__ = ["CATCH_UP_NS", "CATCH_UP_S", "GROUPS", "JOIN_STEPS", "PROVISIONAL", "RETAIN_LEG_S", "RETAIN_MARGIN_S", "LiveBlock", "LiveNav", "LiveNavError", "freeze_setup", "warm_up"]
