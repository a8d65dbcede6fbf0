"""Method 1's state: what the GNSS leg taught, each stage's carried loop state, the data and outputs so far. See :mod:`nav.method1`."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from nav import direction_kf, dzupt, speed_kf
from nav.dataset import Trial
from nav.trace import Trace


#: the speed filter's covariance (4 x 4, symmetric) kept as its upper triangle, in this order (np.triu_indices):
#: what the trace reads (its sd and covariance series), 10 numbers a step instead of 16
P_PACKED = np.triu_indices(4)
#: the diagonal's columns in the packed rows
P_DIAGONAL = tuple(int(np.flatnonzero((P_PACKED[0] == i) & (P_PACKED[1] == i))[0]) for i in range(4))


def _step_fill(t_ns: np.ndarray, values: np.ndarray, at_ns: np.ndarray, before=np.nan) -> np.ndarray:
    """Value of a step series (held from each t_ns on) at the times at_ns."""
    i = np.searchsorted(t_ns, at_ns, "right") - 1
    out = np.where(i >= 0, values[np.clip(i, 0, len(values) - 1)] if len(values) else before, before)
    return out


class _Grow:
    """A numpy array that grows at its end (capacity x ``GROWTH``): the state's record of the data and outputs so far."""

    #: the capacity's growth when full: at most half as much again as the rows held (doubling left up to as much
    #: again unused: 70 MB a day of 100 Hz samples per array), each row copied about twice
    GROWTH = 1.5

    def __init__(self, tail: tuple = (), dtype=float):
        self._a = np.empty((0,) + tuple(tail), dtype)
        self.n = 0

    def extend(self, rows, fresh: bool = False) -> None:
        """Append ``rows``; ``fresh``: an array just computed, nobody else's, taken without a copy if it is the first."""
        rows = np.asarray(rows, self._a.dtype).reshape((-1,) + self._a.shape[1:])
        m = len(rows)
        if fresh and self.n == 0 and m > len(self._a) and rows.flags.c_contiguous and rows.flags.writeable:
            self._a, self.n = rows, m
            return
        if self.n + m > len(self._a):
            grown = np.empty((max(int(self.GROWTH * len(self._a)), self.n + m),) + self._a.shape[1:], self._a.dtype)
            grown[: self.n] = self._a[: self.n]
            self._a = grown
        self._a[self.n: self.n + m] = rows
        self.n += m

    def claim(self, m: int) -> np.ndarray:
        """The next ``m`` rows, appended uninitialized, for a kernel to write in place."""
        if self.n + m > len(self._a):
            grown = np.empty((max(int(self.GROWTH * len(self._a)), self.n + m),) + self._a.shape[1:], self._a.dtype)
            grown[: self.n] = self._a[: self.n]
            self._a = grown
        self.n += m
        return self._a[self.n - m: self.n]

    def reserve(self, n: int) -> None:
        """Room for ``n`` rows in all (a run that knows its length copies each row once)."""
        if n > len(self._a):
            grown = np.empty((n,) + self._a.shape[1:], self._a.dtype)
            grown[: self.n] = self._a[: self.n]
            self._a = grown

    def extend_cumsum(self, rows) -> None:
        """Append the running sum of ``rows`` continued from the last row (the same numbers as one np.cumsum)."""
        n = self.n
        self.extend(rows)
        self.cumsum_from(n)

    def cumsum_from(self, n: int) -> None:
        """Rows n on (just appended) become the running sum continued from row n - 1, in place."""
        lo = max(n - 1, 0)
        np.cumsum(self._a[lo: self.n], axis=0, out=self._a[lo: self.n])

    @property
    def a(self) -> np.ndarray:
        return self._a[: self.n]

    def view(self):
        """The rows by their index in the whole run: :attr:`a` here; a :class:`_Tail` whose head was let go gives
        a :class:`_Window` (the rows it holds, indexed as the whole run's)."""
        return self._a[: self.n]

    def rows(self, lo: int) -> np.ndarray:
        """Rows lo to the end (a view; :class:`_Tail` reads them by their index in the whole run too)."""
        return self._a[lo: self.n]

    def last(self):
        """The last row appended (the run's)."""
        if not self.n:
            raise IndexError("no row appended yet")
        return self._a[self.n - 1]

    def __len__(self) -> int:
        return self.n


class _Window:
    """The rows a :class:`_Tail` holds, indexed by their index in the whole run (from ``lo`` on: row ``i`` of the
    window is row ``lo + i`` of the run): what the stages read of an array whose head was let go.

    Indexing (an int, a slice with a positive step, an int array; a tuple whose first item is one of these)
    gives the rows as an ndarray, as indexing the whole run's array would; a row let go raises IndexError
    (but the rows :meth:`_Tail.pin` kept: ints only). :meth:`searchsorted` searches the rows held (a 1-D,
    sorted array) and gives the index in the window. Numpy cannot take it whole (``np.asarray`` raises):
    a stage that reads the whole run fails loudly instead of reading what was let go.
    """

    __slots__ = ("g", "lo")

    def __init__(self, g: "_Tail", lo: int = 0):
        self.g, self.lo = g, int(lo)

    def __len__(self) -> int:
        return self.g.n - self.lo

    @property
    def shape(self) -> tuple:
        return (len(self),) + self.g._a.shape[1:]

    @property
    def dtype(self):
        return self.g._a.dtype

    def __array__(self, *args, **kwargs):
        raise IndexError(f"rows before {self.g.base} were let go: index the window, do not take it whole")

    def from_(self, lo: int) -> "_Window":
        """The window from its row ``lo`` on (``a[lo:]`` of the whole run, still indexed as a window)."""
        return _Window(self.g, self.lo + int(lo))

    def _held(self) -> np.ndarray:
        return self.g._a[: self.g._held()]

    def _let_go(self, i) -> IndexError:
        return IndexError(f"row {i} was let go (rows from {self.g.base} are held)")

    def _index(self, k):
        n, off = len(self), self.lo - self.g.base
        if isinstance(k, slice):
            start, stop, step = k.indices(n)
            if step < 1:
                raise IndexError("a window is sliced with a positive step")
            if stop > start and start + off < 0:
                raise self._let_go(start + self.lo)
            return slice(max(start + off, 0), max(stop + off, 0), step)
        if isinstance(k, (int, np.integer)):
            k = int(k) + (n if int(k) < 0 else 0)
            if not 0 <= k < n:
                raise IndexError(f"index {k} out of {n} rows")
            return k + off
        a = np.asarray(k)
        if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
            raise IndexError("a window is indexed by ints, slices or int arrays")
        a = np.where(a < 0, a + n, a)
        if a.size and int(a.min()) + off < 0:
            raise self._let_go(int(a.min()) + self.lo)
        return a + off

    def __getitem__(self, key):
        first, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        if isinstance(first, (int, np.integer)):
            i = int(first) + (len(self) if int(first) < 0 else 0)
            got = self.g.pinned.get(i + self.lo)
            if got is not None and i + self.lo < self.g.base:
                return got[rest] if rest else got
        return self._held()[(self._index(first),) + rest]

    def searchsorted(self, v, side: str = "left"):
        """``np.searchsorted`` of the window's rows (1-D, sorted), as an index in the window; raises IndexError
        when the answer lies among the rows let go."""
        g = self.g
        first = max(self.lo, g.base)
        i = np.searchsorted(self._held()[first - g.base:], v, side) + first
        if first > self.lo:          # a result at the first row held is right only if the row before is lower
            at = np.asarray(i) == first
            if np.any(at):
                prev = g.prev
                ok = (prev < np.asarray(v)) if side == "left" else (prev <= np.asarray(v))
                if prev is None or not np.all(np.asarray(ok)[at] if np.ndim(ok) else ok):
                    raise self._let_go(first - 1)
        return i - self.lo


def _column_whole(col, dtype, tail: tuple) -> np.ndarray:
    """The rows of ``col`` (:meth:`nav.spill.Column.whole`, which ends it), an empty array when none were added."""
    w = col.whole()
    return np.empty((0,) + tuple(tail), dtype) if w is None else w


class _Spilled(_Grow):
    """A :class:`_Grow` of results no stage reads before the run is over (the trace's: ``RESULT_COLUMNS``), its
    rows in a :class:`nav.spill.Column` of ``store`` (on disk past the store's limit, :mod:`nav.spill`).

    Rows are appended as to a :class:`_Grow` (``extend``); :attr:`a` ends the column: the rows, read-only,
    the same array every time after; nothing can be appended then. Made from a :class:`_Grow` (its rows so far).
    """

    def __init__(self, grow: _Grow, store):
        self._dtype, self._tail = grow._a.dtype, grow._a.shape[1:]
        self._col = store.column()
        self._whole: np.ndarray | None = None
        self.n = 0
        if grow.n:
            self.extend(grow.a)

    def extend(self, rows, fresh: bool = False) -> None:
        if self._whole is not None:
            raise RuntimeError("a result column was read whole: nothing can be appended after")
        rows = np.asarray(rows, self._dtype).reshape((-1,) + self._tail)
        if len(rows):
            self._col.add(rows)
            self.n += len(rows)
            self._last = rows[-1].copy()

    def last(self):
        if not self.n:
            raise IndexError("no row appended yet")
        return self._last

    def claim(self, m: int) -> np.ndarray:
        raise NotImplementedError("a result column is appended with extend()")

    def reserve(self, n: int) -> None:      # the column's memory is bounded by its store: nothing to reserve
        return None

    def cumsum_from(self, n: int) -> None:
        raise NotImplementedError("a result column holds no running sums")

    @property
    def a(self) -> np.ndarray:
        if self._whole is None:
            self._whole = _column_whole(self._col, self._dtype, self._tail)
        return self._whole


#: the State's growing arrays no stage reads before finish (the speed filter's covariance, innovations and
#: flags at its steps and pings, the results at the trace epochs): what :func:`spill_results` hands to a store
RESULT_COLUMNS = ("kf_Ps", "kf_dvl_t", "kf_inno", "kf_S", "kf_used", "out_sel", "out_t", "out_lat", "out_lon",
                  "out_heading", "out_speed", "out_bias", "out_beta", "out_rate_lp", "out_hrate", "out_v_ne",
                  "out_ned", "out_ned_plain")


#: the State's growing arrays at the IMU rate the stages read from a cursor on once the leg is calibrated (the raw
#: yaw rate, the unwrapped heading), whole only at finish: what :func:`spill_results` makes :class:`_SpilledTail`
SPILLED_TAILS = ("wz_g", "psi_g", "step_t_g", "kf_xs")
#: the State's growing arrays the stages read from a cursor on and the trace never reads (the IMU times, the speed
#: filter's steps and their inputs): what :func:`spill_results` makes plain :class:`_Tail` (``_forget`` lets their
#: head go once the leg is calibrated; the trace reads the steps' times, ``step_t_g``, and the epochs', ``out_t``)
TAILS = ("imu_t_g", "step_idx", "w_k", "f_k", "v_k", "measured_k", "a_k")


def spill_results(state, store) -> None:
    """The state's ``RESULT_COLUMNS`` made :class:`_Spilled` columns and its ``SPILLED_TAILS``
    :class:`_SpilledTail` columns of ``store`` (:class:`nav.spill.Spill`): their rows held in bounded memory,
    on disk past it, until finish reads them (the block replay's)."""
    for name in RESULT_COLUMNS:
        g = getattr(state, name)
        if not isinstance(g, _Spilled):
            setattr(state, name, _Spilled(g, store))
    for name in SPILLED_TAILS:
        g = getattr(state, name)
        if not isinstance(g, _SpilledTail):
            setattr(state, name, _SpilledTail(g, store))
    for name in TAILS:
        g = getattr(state, name)
        if not isinstance(g, _Tail):
            setattr(state, name, _Tail.of(g))
    state.store = store
    # the rows read by their index once their neighbours are let go: the first IMU sample and the first second's
    # last (the temperature's 1 s means), the first step; the outage's first sample is pinned when it is found
    for i in (0, state.temp_m - 1, state.i0):
        if i is not None and i < len(state.imu_t_g):
            state.imu_t_g.pin(i)
    if len(state.step_t_g):
        state.step_t_g.pin(0)


class _Tail(_Grow):
    """A :class:`_Grow` of running sums whose rows before ``base`` can be let go (:meth:`forget`).

    Rows keep their index in the whole run: :meth:`at` and :meth:`rows` take
    it; the storage holds rows ``base`` to ``n - 1``. Only the stages' next
    reads need the rows after their cursors, so a run stepped block by block
    holds the last block and a window, not the whole trial (``.a``, the whole
    run's rows, exists only while nothing has been let go).
    """

    def __init__(self, tail: tuple = (), dtype=float):
        super().__init__(tail, dtype)
        self.base = 0
        self.pinned: dict[int, np.ndarray] = {}   # rows kept when let go (:meth:`pin`), by their index
        self.prev = None                          # the last row let go (:meth:`_Window.searchsorted` reads it)

    @classmethod
    def of(cls, grow: _Grow) -> "_Tail":
        """A :class:`_Tail` of the rows of ``grow`` (its storage taken over)."""
        t = cls(grow._a.shape[1:], grow._a.dtype)
        t._a, t.n = grow._a, grow.n
        return t

    def pin(self, i: int) -> None:
        """Keep row ``i`` (read by an int index) when the rows around it are let go."""
        i = int(i)
        if i < self.base:
            raise IndexError(f"row {i} was let go (rows from {self.base} are held)")
        if i < self.n:
            self.pinned[i] = self._a[i - self.base].copy()

    def view(self):
        return self._a[: self.n] if not self.base else _Window(self)

    def _held(self) -> int:
        return self.n - self.base

    def last(self):
        if not self.n:
            raise IndexError("no row appended yet")
        return self._a[self._held() - 1]

    def extend(self, rows, fresh: bool = False) -> None:
        n, self.n = self.n, self._held()
        try:
            super().extend(rows, fresh)
        finally:
            self.n = n + (self.n - (n - self.base))

    def claim(self, m: int) -> np.ndarray:
        self.n = self._held()
        try:
            return super().claim(m)
        finally:
            self.n += self.base

    def reserve(self, n: int) -> None:
        held, self.n = self.n, self._held()
        try:
            super().reserve(n - self.base)
        finally:
            self.n = held

    def cumsum_from(self, n: int) -> None:
        lo = max(n - 1, 0)
        if lo < self.base:
            raise IndexError(f"row {lo} was let go (rows from {self.base} are held)")
        h = self._a[lo - self.base: self._held()]
        np.cumsum(h, axis=0, out=h)

    def at(self, idx) -> np.ndarray:
        """Rows by their index in the whole run (an int array, or an int)."""
        idx = np.asarray(idx)
        if idx.size and int(idx.min()) < self.base:
            raise IndexError(f"row {int(idx.min())} was let go (rows from {self.base} are held)")
        return self._a[: self._held()][idx - self.base]

    def rows(self, lo: int) -> np.ndarray:
        """Rows lo to the end (a view)."""
        if lo < self.base:
            raise IndexError(f"row {lo} was let go (rows from {self.base} are held)")
        return self._a[lo - self.base: self._held()]

    def forget(self, before: int) -> None:
        """Let the rows before ``before`` go (the storage shrinks to the rows held)."""
        before = min(int(before), self.n)
        if before <= self.base:
            return
        self.prev = self._a[before - self.base - 1].copy()
        self._a = self._a[before - self.base: self._held()].copy()
        self.base = before

    @property
    def a(self) -> np.ndarray:
        if self.base:
            raise IndexError(f"rows before {self.base} were let go: use at() or rows()")
        return self._a[: self.n]


class _SpilledTail(_Tail):
    """A :class:`_Tail` whose rows also go, as they are appended, into a :class:`nav.spill.Column` of ``store``
    (on disk past the store's limit): the stages read the rows they still need from memory (:meth:`rows`,
    :meth:`at`), the rows before them are let go (:meth:`forget`), and :attr:`a` gives the whole run's rows
    once it is over, from the column (the same values; nothing can be appended after). Made from a
    :class:`_Grow` (its rows so far). Only ``extend`` appends (no rows written in place after).
    """

    def __init__(self, grow: _Grow, store):
        super().__init__(grow._a.shape[1:], grow._a.dtype)
        self._col = store.column()
        self._whole: np.ndarray | None = None
        if grow.n:
            self.extend(grow.a)

    def extend(self, rows, fresh: bool = False) -> None:
        if self._whole is not None:
            raise RuntimeError("a spilled column was read whole: nothing can be appended after")
        rows = np.asarray(rows, self._a.dtype).reshape((-1,) + self._a.shape[1:])
        self._col.add(rows)
        super().extend(rows, fresh)

    def claim(self, m: int) -> np.ndarray:
        raise NotImplementedError("a spilled column is appended with extend()")

    def cumsum_from(self, n: int) -> None:
        raise NotImplementedError("a spilled column holds no running sums")

    @property
    def a(self) -> np.ndarray:
        if self._whole is None:
            if not self.base:               # nothing let go yet: the rows in memory
                return self._a[: self.n]
            self._whole = _column_whole(self._col, self._a.dtype, self._a.shape[1:])
            self._a, self.base = self._a[:0], self.n
        return self._whole

    def view(self):
        """While rows are appended: the rows held (a :class:`_Window` once the head was let go); after
        :meth:`close`: the whole run's rows, from the column."""
        if self._whole is not None:
            return self._whole
        return super().view()

    def close(self) -> np.ndarray:
        """The run is over: every row let go from memory, the whole run's rows (:attr:`a`) from the column."""
        self.forget(self.n)
        return self.a


@dataclass
class State:
    """Method 1 so far: what :func:`init` learnt on the GNSS leg, each stage's carried state, the data and outputs.

    Made by :func:`init`, advanced by :func:`step`, closed by :func:`finish`.
    The data seen are kept in growing arrays (IMU samples ``imu_*``, DVL
    pings ``dvl_*``); each stage below has a cursor into them and carries its
    own loop state, so a block is processed once, whatever the block size.
    The running sums of the data (``cs_omega``, ``cs_f``, ``cs_wz``) and the
    outage's results at each sample (heading, bias, slip, low-passed yaw rate,
    speed, velocity, position: :class:`_Tail`) hold only the rows the stages
    will still read: each step lets go the rest (:func:`nav.method1._forget`),
    finish all of them; the results at the trace epochs are kept (``out_*``).
    """

    cfg: dict
    trial: Trial                 # the GNSS leg (its metadata: mountings)
    trace: Trace
    outage_start_ns: int
    gvel: object
    gfix: object
    imu_rate: float = 0.0        # Hz, mean over the GNSS leg
    per_step: int = 1            # IMU samples per speed-filter step
    step_rate: float = 0.0       # Hz
    finished: bool = False
    calibrated: bool = False     # the leg's speed filter, alignment and ship-model verdict are done
    # the data so far
    imu_t_g: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    wz_g: _Grow = field(default_factory=lambda: _Grow(()))               # the raw yaw rate (heading._yaw_rate)
    yr_t0: int = 0                             # the yaw rate's levelling: time origin, ns; last roll, pitch; last time, s
    yr_rp: np.ndarray | None = None
    yr_t_prev: float = 0.0
    temp_part: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the temperatures of the second begun
    cs_omega: _Tail = field(default_factory=lambda: _Tail((3,)))         # running sums (z less the leg's bias)
    cs_f: _Tail = field(default_factory=lambda: _Tail((3,)))
    dvl_raw_t: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    dvl_raw_lock: _Grow = field(default_factory=lambda: _Grow((), bool))
    dvl_raw_v: _Grow = field(default_factory=lambda: _Grow((3,)))
    dvl_raw_wv: _Grow = field(default_factory=lambda: _Grow((3,)))
    dvl_raw_wlock: _Grow = field(default_factory=lambda: _Grow((), bool))
    has_water: bool = False
    i0: int | None = None        # the first IMU sample at or after the outage start
    n_pre: int = 0               # IMU samples before the outage start
    # 1. direction filter
    d: direction_kf.DirectionResult | None = None
    bias0: float = 0.0
    bias_imu_pre: np.ndarray | None = None
    g_course: np.ndarray | None = None         # course and speed over ground of the reference point at the GNSS epochs
    g_speed: np.ndarray | None = None
    # 2. speed filter: the DVL at the reference point, the steps and their inputs, the filter
    C_bd: np.ndarray | None = None
    r_dvl: np.ndarray | None = None
    lock_prev: bool | None = None
    n_dvl_raw_done: int = 0
    dvl_pending: list = field(default_factory=list)      # raw indices of valid pings waiting for their IMU rate
    dvl_t_g: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    v_ref_g: _Grow = field(default_factory=lambda: _Grow((3,)))
    step_idx: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    step_t_g: _Grow = field(default_factory=lambda: _Grow((), np.int64))    # the steps' times (imu_t[step_idx]), ns
    w_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    f_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    v_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    measured_k: _Grow = field(default_factory=lambda: _Grow((), bool))   # the DVL measures the velocity at the step
    a_k: _Grow = field(default_factory=lambda: _Grow((2,)))
    w_level_bias: np.ndarray | None = None
    f_level_bias: np.ndarray | None = None     # the x, y accelerometer bias the levelling takes out (the leg's mean)
    roll_pitch: np.ndarray | None = None       # the complementary filter's [roll, pitch] after the last step
    lag: int = 0
    lag_s: float = 1.0
    gain: float = 0.0
    g: float = 9.8
    acc_offset: np.ndarray | None = None
    kf_x: np.ndarray | None = None             # the speed filter's state and covariance after its last step
    kf_P: np.ndarray | None = None
    kf_xs: _Grow = field(default_factory=lambda: _Grow((4,)))
    kf_Ps: _Grow = field(default_factory=lambda: _Grow((len(P_PACKED[0]),)))  # P's upper triangle (P_PACKED)
    n_dvl_kf: int = 0                          # pings the filter has seen
    kf_dvl_t: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    kf_inno: _Grow = field(default_factory=lambda: _Grow((2,)))
    kf_S: _Grow = field(default_factory=lambda: _Grow((2, 2)))
    kf_used: _Grow = field(default_factory=lambda: _Grow((), bool))
    velocity_model: str = "kf"                 # the velocity the dead reckoning uses (vel_xy)
    velocity_fit: dict | None = None           # the GNSS leg's verdict on it
    # 3. alignment, rad
    direction0: float = 0.0
    drift0: float = 0.0
    heading0: float = 0.0
    # 4. heading over the outage (DZUPT)
    smooth_w: int = 0                          # the yaw-rate smoothing window in samples (0: by time)
    cs_wz: _Tail = field(default_factory=lambda: _Tail(()))           # indexed by outage sample
    dz_st: np.ndarray | None = None
    dz_sti: np.ndarray | None = None
    psi_g: _Grow = field(default_factory=lambda: _Grow(()))
    heading_g: _Tail = field(default_factory=lambda: _Tail(()))       # psi wrapped to [-pi, pi)
    hbias_g: _Tail = field(default_factory=lambda: _Tail(()))
    hrate_g: _Tail = field(default_factory=lambda: _Tail(()))        # the DZUPT-judged yaw rate
    windows: list = field(default_factory=list)          # (start ns, end ns, bias, previous bias)
    # 5. slip
    rate_lp_g: _Tail = field(default_factory=lambda: _Tail(()))          # by IMU sample (the leg's too)
    slip_gain: float = 0.0
    full_rate: float | None = None
    ship: bool = False
    use_slip: bool = False
    beta_g: _Tail = field(default_factory=lambda: _Tail(()))
    # 6. current, crab, position
    cur_t: _Grow = field(default_factory=lambda: _Grow((), np.int64))     # pings of the current's mean
    cur_cs: _Grow = field(default_factory=lambda: _Grow((2,)))
    cur_mean: _Grow = field(default_factory=lambda: _Grow((2,)))
    n_dvl_cur: int = 0
    current_g: _Grow | None = None            # at the speed filter's steps; None: no current vector
    n_windows_crab: int = 0
    fit: dict | None = None
    mode: int = 2
    ship_applied: bool = False
    crab_t: list = field(default_factory=list)
    crab_v: list = field(default_factory=list)
    dr_st: np.ndarray | None = None
    dr_sti: np.ndarray | None = None
    dr_plain_st: np.ndarray | None = None
    dr_plain_sti: np.ndarray | None = None
    speed_g: _Tail = field(default_factory=lambda: _Tail(()))
    v_ne_g: _Tail = field(default_factory=lambda: _Tail((2,)))
    ned_g: _Tail = field(default_factory=lambda: _Tail((2,)))          # north, east
    ned_plain_g: _Tail = field(default_factory=lambda: _Tail((2,)))
    origin: tuple[float, float, float] | None = None
    # 7. temperature: 1 s means, the reference, the change over the outage
    temp_m: int = 1
    temp_t_g: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    temp_1s_g: _Grow = field(default_factory=lambda: _Grow(()))
    temp_ref: float | None = None
    temp_ready: bool = False
    temp_change_g: _Grow = field(default_factory=lambda: _Grow(()))
    temp_out: bool = False
    stages: dict = field(default_factory=dict)
    runtime_s: float = 0.0
    store: object = None                       # the block replay's nav.spill.Spill (spill_results), else None
    # filled by finish() for the trace (heading, bias, speed, velocity, position, slip, low-passed rate at the
    # trace epochs ``out_sel``, what _outputs kept of them: the rows at each outage sample are let go)
    h: dzupt.HeadingResult | None = None
    s: speed_kf.SpeedResult | None = None
    current_n: np.ndarray | None = None
    beta: np.ndarray | None = None
    rate_lp: np.ndarray | None = None
    speed: np.ndarray | None = None
    v_ne: np.ndarray | None = None
    ned: np.ndarray | None = None
    ned_plain: np.ndarray | None = None
    temp_t: np.ndarray | None = None
    temp_1s: np.ndarray | None = None
    temp_change: np.ndarray | None = None
    dvl_t: np.ndarray | None = None
    v_ref_b: np.ndarray | None = None
    out_sel: _Grow = field(default_factory=lambda: _Grow((), np.int64))   # the outputs' outage samples, lat, lon
    out_t: _Grow = field(default_factory=lambda: _Grow((), np.int64))     # their times (t_out[out_sel]), ns
    out_lat: _Grow = field(default_factory=lambda: _Grow(()))
    out_lon: _Grow = field(default_factory=lambda: _Grow(()))
    out_heading: _Grow = field(default_factory=lambda: _Grow(()))
    out_speed: _Grow = field(default_factory=lambda: _Grow(()))
    out_bias: _Grow = field(default_factory=lambda: _Grow(()))
    out_beta: _Grow = field(default_factory=lambda: _Grow(()))
    out_rate_lp: _Grow = field(default_factory=lambda: _Grow(()))
    out_hrate: _Grow = field(default_factory=lambda: _Grow(()))
    out_v_ne: _Grow = field(default_factory=lambda: _Grow((2,)))
    out_ned: _Grow = field(default_factory=lambda: _Grow((2,)))
    out_ned_plain: _Grow = field(default_factory=lambda: _Grow((2,)))

    @property
    def imu_t(self) -> np.ndarray:
        """The IMU times, ns (a :class:`_Window` once their head was let go: indexed as the whole run's)."""
        return self.imu_t_g.view()

    @property
    def wz(self) -> np.ndarray:
        return self.wz_g.a

    @property
    def t_out(self) -> np.ndarray:
        t = self.imu_t_g.view()
        return t.from_(self.i0) if isinstance(t, _Window) else t[self.i0:]

    @property
    def vel_xy(self) -> np.ndarray:
        """The velocity the dead reckoning uses at the speed filter's steps so far, (K, >=2), m/s in b (columns 0, 1):
        the speed filter's (``velocity_model`` "kf") or the DVL's at the reference point, interpolated ("dvl");
        a :class:`_Window` (rows past the filter's for "dvl") once their head was let go."""
        if self.velocity_model == "kf":
            return self.kf_xs.view()
        v = self.v_k.view()
        return v if isinstance(v, _Window) else v[: len(self.kf_xs)]

    @property
    def kf_t(self) -> np.ndarray:
        """The speed filter's step times so far, ns (whole: the leg's calibrations, the trace)."""
        return self.step_t_g.view()[: len(self.kf_xs)]


def _stage(stages: dict, stage: tuple, name):
    """Close the running stage's wall time into ``stages`` and start ``name``."""
    now = time.perf_counter()
    stages[stage[0]] = stages.get(stage[0], 0.0) + (now - stage[1])
    return (name, now)
