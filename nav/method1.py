"""Method 1 of the paper: yaw-rate gyro and DVL dead reckoning (paper section 2).

Interface (used by :mod:`nav.replay`; keep it stable)::

    run(trial: nav.dataset.Trial, outage_start_ns: int, config: dict | None = None) -> nav.trace.Trace

A state and a step (``run`` is ``init`` + one ``step`` over the outage + ``finish``)::

    state = init(config, leg, outage_start_ns)    # leg: a Trial; its rows before the outage start are used
    state, out = step(state, block)               # block: a Trial of the IMU and DVL rows after the last ones
    out, trace = finish(state)                    # the data have ended: the last outputs and the whole trace

``after(trial, start_ns, end_ns)`` cuts such a block. ``out`` is a dict of
arrays, one row per trace epoch (``trace_rate_hz``) of the outage whose value
became final with this block: ``t_ns``, ``lat_rad``, ``lon_rad``, ``ned_m``,
``heading_rad``, ``course_rad``, ``speed_mps``, ``bias_rad_s``, ``slip_rad``.
Every stage keeps its loop state in ``state`` and resumes from it, so the
blocks' outputs do not depend on where the blocks begin and end, and no
output looks further ahead than the **latency** (:func:`latency_ns`): the DVL
velocity at a speed-filter step is interpolated to the next valid ping (held
when none comes within ``dvl_interp_max_gap_s``, 5 s), the body rate at a ping
is the mean over +/- 50 ms, a sample's speed is interpolated to the next
speed-filter step (0.1 s), and the outputs are at the trace epochs (0.1 s).
With a 1 Hz DVL the outputs lag the data by at most 1.25 s (5.25 s while
bottom lock is lost). What the method takes from
the GNSS leg as a whole (the yaw-rate bias, the x, y gyro biases and the
accelerometer offset as leg means, the slip model's scale, the ship model's
verdict, the alignment) ``init`` and the first step compute on the leg alone,
as the paper does: they are applied causally to the outage. Against the batch
code before the step (same figures to 8 um on the seed-1 hour): the levelling
lag is ``levelling_accel_s`` at the GNSS leg's step rate (the batch counted
the rate over the whole file), the DVL interpolation holds over gaps longer
than ``dvl_interp_max_gap_s`` (the batch interpolated over any gap), and the
rates and grids (IMU rate, smoothing windows) are read on the GNSS leg.

``trial`` holds GNSS only before ``outage_start_ns`` (the runner cuts it).
Method 1 uses the IMU (z gyro for the heading; x, y accelerometers and the
x, y gyros for the speed filter's accelerations; temperature), the DVL
(bottom and, when present, water track), and GNSS velocity and position up
to the outage. ``config`` overrides :data:`DEFAULTS` (flat keys; an unknown
key is a ValueError).

The chain, with the paper's equation numbers:

1. Direction Kalman filter on the GNSS leg (Eq. 1-11, :mod:`nav.direction_kf`):
   the direction (course over ground of the reference point: the GNSS
   velocity less the mast's sway, ``omega x r``) and the z-gyro bias at the
   outage, the bias estimated on gated straight, steady minutes.
2. Speed Kalman filter over the whole trial (Eq. 16-17, :mod:`nav.speed_kf`)
   on the DVL velocity moved to the reference point (misalignment and lever
   arm from the mounting metadata, :mod:`nav.mounting`, :mod:`nav.dvl_mount`) and the body-frame
   accelerations. On a rolling ship the x, y accelerometers read
   ``g sin(roll)`` (0.3 m/s^2 for 1.8 deg), five times the paper's 0.06 m/s^2:
   gravity is taken out with roll and pitch from the IMU's own complementary
   filter (:mod:`nav.complementary`, run at the speed filter's 10 Hz on the
   averaged IMU samples; gain ``complementary_gain``, 0.001 per 100 Hz
   sample, a 10 s time constant), whose levelling is fed the specific force
   less the ship's own acceleration (the DVL velocity change over the last
   ``levelling_accel_s``, causal), so that the speed loss in a turn does not
   tilt it. The x, y gyro biases are their mean over the GNSS leg.
   ``gravity_compensation=False`` gives the bare accelerometers.
3. Heading alignment at the outage. The GNSS "direction" is course over
   ground: on the straight leg it differs from the heading by the drift angle
   (current crab, residual sideslip). The heading is set to
   ``COG - atan2(Vy, Vx)``, the drift angle measured by the speed filter
   (mean over the last ``align_window_s``).
4. Heading integration at 100 Hz with DZUPT bias updates on straight legs
   (Eq. 12-14, :mod:`nav.dzupt`; ``dzupt_average="leg"``, the default, takes
   the mean over all the leg's straight minutes, ``"window"`` each 60 s
   window's own mean, Eq. 13 read literally).
5. Slip angle from the yaw rate (:mod:`nav.slip`), switchable (``slip``).
6. Position by Eq. 18-19 in the local plane at the outage position:

       N_k = N_k-1 + v_N,k dt,   E_k = E_k-1 + v_E,k dt

   with the velocity over ground v built from the speed filter's speed
   ``V = |(Vx, Vy)|`` and a direction of motion. ``drift="model"`` (the
   paper's slip model): the ship moves through the water along
   ``heading + beta`` (beta the slip angle), and the sea current c is added:
   ``v = u d(heading + beta) + c`` with u such that ``|v| = V``. The paper
   does not say how it handled the current; a navigator allows for set and
   drift, so ``current="vector"`` (default) takes c from the DVL's bottom
   track minus its water track (the ship's own motion, lever arm and slip
   cancel in the difference), rotated to n and averaged over the trailing
   ``current_window_s`` (``current_track=False``: frozen at the outage start).
   Without water track, or with ``current="crab"``, the current is the crab
   angle at the outage held constant (optionally re-read from the DVL on each
   DZUPT straight minute, ``crab_update``): ``chi = heading + crab + beta``.
   ``drift="dvl"``: ``chi = heading + atan2(Vy, Vx)``, the drift angle the
   DVL's lateral velocity measures (no slip model: the DVL holds the slip).
   ``drift="auto"`` (default): the ship model where the GNSS leg supports it
   (:func:`_ship_model_fit`: the leg dead-reckoned with the model, without
   its slip, and with the DVL's drift angle, each held against the GNSS
   fixes over ``ship_model_window_s`` windows), else ``"dvl"``; said in the
   events and the summary.
   The plane is converted back to latitude and longitude (exact inverse of
   :func:`nav.earth.lla_to_ned`).
7. The IMU temperature is watched (:mod:`nav.temperature`,
   ``temperature_range_c``).

The start position is the last GNSS fix before the outage, moved from the
antenna to the reference point with the mounting lever arm (level ship
assumed: 2 deg of roll moves the top of a 9 m mast by 0.3 m, negligible
against the dead-reckoning drift), then carried to the outage start.

Trace series: ``solution/*`` (lat, lon, heading, course, speed at
``trace_rate_hz``), ``position/ned_m``, ``direction_kf/*`` (state,
covariance, sd, innovations, gate, bias), ``dzupt/*`` (each window and the
bias it set), ``heading/*``, ``slip/*`` (slip angle, low-passed yaw rate,
crab), ``current/current_n_mps``, ``speed_kf/*`` (state, covariance, sd,
speed), ``dvl/*`` (velocity at the reference point, innovations and their
sd, used flags), ``temperature/*``; events for the outage start, the
direction filter's last gated minute, every DZUPT update, bottom-lock
changes, temperature excursions, the current and the GNSS leg's verdict on the
ship model (``ship-model``). ``baseline/lat_rad``, ``baseline/lon_rad``: the
plain gyro + DVL track (no ship model) beside the solution. Every series
declares its role (:mod:`nav.trace`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from nav import direction_kf, dzupt, slip, speed_kf
from nav.complementary import _run as _complementary_run
from nav.complementary import complementary_roll_pitch
from nav.dataset import Trial
from nav.dvl_mount import dvl_velocity_at_reference, rate_at
from nav.earth import gravity, lla_to_ned, ned_to_lla, wrap_pi
from nav.mounting import device_mounting
from nav.trace import Trace

DEG = np.pi / 180.0
NAME = "method1"


class Method1Error(Exception):
    """The trial cannot be navigated by Method 1 (missing streams, no GNSS before the outage)."""


DEFAULTS: dict = {
    **direction_kf.DEFAULTS,
    **dzupt.DEFAULTS,
    **speed_kf.DEFAULTS,
    **slip.DEFAULTS,
    "drift": "auto",
    "crab_update": False,
    "current": "vector",
    "current_window_s": 300.0,
    "current_track": True,
    "ship_model_window_s": 120.0,
    "gravity_compensation": True,
    "complementary_gain": 0.001,
    "levelling_accel_s": 3.0,
    "align_window_s": 10.0,
    "dvl_interp_max_gap_s": 5.0,
    "initial_bias_rad_s": None,
    "temperature_range_c": 3.0,
    "trace_rate_hz": 10.0,
    "dvl_device": "dvl",
    "gnss_device": "gnss",
}


def _config(config: dict | None) -> dict:
    cfg = dict(DEFAULTS)
    for k, v in (config or {}).items():
        if k not in DEFAULTS:
            raise ValueError(f"method1: unknown config key {k!r}")
        cfg[k] = _checked(k, v, DEFAULTS[k])
    if cfg["dzupt_average"] not in ("leg", "window"):
        raise ValueError(f"method1: dzupt_average must be 'leg' or 'window', not {cfg['dzupt_average']!r}")
    if cfg["current"] not in ("vector", "crab"):
        raise ValueError(f"method1: current must be 'vector' or 'crab', not {cfg['current']!r}")
    if cfg["drift"] not in ("auto", "model", "dvl"):
        raise ValueError(f"method1: drift must be 'auto', 'model' or 'dvl', not {cfg['drift']!r}")
    return cfg


def _checked(key: str, value, default):
    """A config value of the default's kind (a typo like slip=maybe must not read as true)."""
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"method1: {key} must be true or false, not {value!r}")
        return bool(value)
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if isinstance(default, (int, float)) or default is None:
        if value is None and default is None:
            return None
        if not number or not np.isfinite(value):
            raise ValueError(f"method1: {key} must be a number, not {value!r}")
        return float(value) if isinstance(default, float) or default is None else value
    if isinstance(default, str) and not isinstance(value, str):
        raise ValueError(f"method1: {key} must be a string, not {value!r}")
    return value


def _step_fill(t_ns: np.ndarray, values: np.ndarray, at_ns: np.ndarray, before=np.nan) -> np.ndarray:
    """Value of a step series (held from each t_ns on) at the times at_ns."""
    i = np.searchsorted(t_ns, at_ns, "right") - 1
    out = np.where(i >= 0, values[np.clip(i, 0, len(values) - 1)] if len(values) else before, before)
    return out


class _Grow:
    """A numpy array that grows at its end (capacity doubles): the state's record of the data and outputs so far."""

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
            grown = np.empty((max(2 * len(self._a), self.n + m),) + self._a.shape[1:], self._a.dtype)
            grown[: self.n] = self._a[: self.n]
            self._a = grown
        self._a[self.n: self.n + m] = rows
        self.n += m

    def claim(self, m: int) -> np.ndarray:
        """The next ``m`` rows, appended uninitialized, for a kernel to write in place."""
        if self.n + m > len(self._a):
            grown = np.empty((max(2 * len(self._a), self.n + m),) + self._a.shape[1:], self._a.dtype)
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

    def __len__(self) -> int:
        return self.n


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

    def _held(self) -> int:
        return self.n - self.base

    def extend(self, rows, fresh: bool = False) -> None:
        n, self.n = self.n, self._held()
        try:
            super().extend(rows, fresh)
        finally:
            self.n = n + (self.n - (n - self.base))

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
        self._a = self._a[before - self.base: self._held()].copy()
        self.base = before

    @property
    def a(self) -> np.ndarray:
        if self.base:
            raise IndexError(f"rows before {self.base} were let go: use at() or rows()")
        return self._a[: self.n]


@dataclass
class State:
    """Method 1 so far: what :func:`init` learnt on the GNSS leg, each stage's carried state, the data and outputs.

    Made by :func:`init`, advanced by :func:`step`, closed by :func:`finish`.
    The data seen are kept in growing arrays (IMU samples ``imu_*``, DVL
    pings ``dvl_*``); each stage below has a cursor into them and carries its
    own loop state, so a block is processed once, whatever the block size.
    The running sums of the data (``cs_omega``, ``cs_f``, ``cs_wz``,
    :class:`_Tail`) hold only the rows the stages will still read: each step
    lets go the rest (:func:`_forget`), finish all of them.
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
    wz_g: _Grow = field(default_factory=lambda: _Grow(()))               # the raw z rate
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
    # 2. speed filter: the DVL at the reference point, the steps and their inputs, the filter
    C_bd: np.ndarray | None = None
    r_dvl: np.ndarray | None = None
    lock_prev: bool | None = None
    n_dvl_raw_done: int = 0
    dvl_pending: list = field(default_factory=list)      # raw indices of valid pings waiting for their IMU rate
    dvl_t_g: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    v_ref_g: _Grow = field(default_factory=lambda: _Grow((3,)))
    step_idx: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    w_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    f_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    v_k: _Grow = field(default_factory=lambda: _Grow((3,)))
    a_k: _Grow = field(default_factory=lambda: _Grow((2,)))
    w_level_bias: np.ndarray | None = None
    roll_pitch: np.ndarray | None = None       # the complementary filter's [roll, pitch] after the last step
    lag: int = 0
    lag_s: float = 1.0
    gain: float = 0.0
    g: float = 9.8
    acc_offset: np.ndarray | None = None
    kf_x: np.ndarray | None = None             # the speed filter's state and covariance after its last step
    kf_P: np.ndarray | None = None
    kf_xs: _Grow = field(default_factory=lambda: _Grow((4,)))
    kf_Ps: _Grow = field(default_factory=lambda: _Grow((4, 4)))
    n_dvl_kf: int = 0                          # pings the filter has seen
    kf_dvl_t: _Grow = field(default_factory=lambda: _Grow((), np.int64))
    kf_inno: _Grow = field(default_factory=lambda: _Grow((2,)))
    kf_S: _Grow = field(default_factory=lambda: _Grow((2, 2)))
    kf_used: _Grow = field(default_factory=lambda: _Grow((), bool))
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
    heading_g: _Grow = field(default_factory=lambda: _Grow(()))       # psi wrapped to [-pi, pi)
    hbias_g: _Grow = field(default_factory=lambda: _Grow(()))
    hrate_g: _Grow = field(default_factory=lambda: _Grow(()))
    windows: list = field(default_factory=list)          # (start ns, end ns, bias, previous bias)
    # 5. slip
    rate_lp_g: _Grow = field(default_factory=lambda: _Grow(()))
    slip_gain: float = 0.0
    full_rate: float | None = None
    ship: bool = False
    use_slip: bool = False
    beta_g: _Grow = field(default_factory=lambda: _Grow(()))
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
    speed_g: _Grow = field(default_factory=lambda: _Grow(()))
    v_ne_g: _Grow = field(default_factory=lambda: _Grow((2,)))
    ned_g: _Grow = field(default_factory=lambda: _Grow((2,)))          # north, east
    ned_plain_g: _Grow = field(default_factory=lambda: _Grow((2,)))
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
    # filled by finish() for the trace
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
    out_lat: _Grow = field(default_factory=lambda: _Grow(()))
    out_lon: _Grow = field(default_factory=lambda: _Grow(()))

    @property
    def imu_t(self) -> np.ndarray:
        return self.imu_t_g.a

    @property
    def wz(self) -> np.ndarray:
        return self.wz_g.a

    @property
    def t_out(self) -> np.ndarray:
        return self.imu_t_g.a[self.i0:]

    @property
    def kf_t(self) -> np.ndarray:
        return self.imu_t_g.a[self.step_idx.a[: len(self.kf_xs)]]


def init(config: dict | None, leg: Trial, outage_start_ns: int) -> State:
    """The state at the outage start from the GNSS leg: the rows of ``leg`` before ``outage_start_ns``.

    Runs the direction filter (Eq. 1-11) and the calibrations of the leg (the
    yaw-rate bias, the x, y gyro biases, the slip model's scale, the speed
    filter's step grid). The speed filter over the leg, the alignment and the
    ship model's verdict need the first DVL ping after the outage start:
    they complete in the first :func:`step` that brings it.
    """
    cfg = _config(config)
    t_start = time.perf_counter()
    outage_start_ns = int(outage_start_ns)
    imu, gvel, gfix = leg.imu.between(None, outage_start_ns), leg.gnss_vel, leg.gnss_fix
    if len(leg.imu) < 2:
        raise Method1Error("method1: the trial has no IMU data")
    gvel = gvel.between(None, outage_start_ns)
    gfix = gfix.between(None, outage_start_ns)
    if len(gvel) < 2:
        raise Method1Error("method1: no GNSS velocity before the outage start: nothing to align on")
    if len(imu) < 2:
        raise Method1Error("method1: the outage start is outside the IMU data")
    trace = Trace(NAME)
    trace.event(outage_start_ns, "outage-start", "GNSS outage starts: Method 1 dead reckoning from here")
    r = State(cfg=cfg, trial=leg, trace=trace, outage_start_ns=outage_start_ns, gvel=gvel, gfix=gfix)
    imu_t = imu.t_ns
    r.imu_rate = 1e9 * (len(imu_t) - 1) / float(imu_t[-1] - imu_t[0])   # mean rate (a median would sort 400k intervals)
    r.per_step = max(1, round(r.imu_rate / float(cfg["speed_kf_rate_hz"])))
    r.step_rate = r.imu_rate / r.per_step
    r.temp_m = max(1, round(r.imu_rate))
    omega_b = np.asarray(imu["omega_ib_b"], dtype=float)
    stage = ("direction_kf", time.perf_counter())
    _direction_stage(r, imu_t, omega_b)
    stage = _stage(r.stages, stage, "setup")
    dvl_mount = device_mounting(leg, cfg["dvl_device"])
    r.r_dvl, r.C_bd = dvl_mount.lever_arm_b, dvl_mount.C_b_device
    dvl = leg.dvl if "dvl" in leg.streams else None
    r.has_water = dvl is not None and "water_v_d" in dvl
    if dvl is None or not len(dvl):
        trace.event(outage_start_ns, "dvl", "the trial has no DVL: speed from the accelerometers alone", "warning")
        raise Method1Error("method1: no DVL ping with bottom lock in the trial: no speed to dead-reckon with")
    r.g = float(gravity(float(gfix["lat_rad"][-1]) if len(gfix) else 0.0, 0.0))
    r.gain = 1.0 - (1.0 - float(cfg["complementary_gain"])) ** r.per_step   # the same time constant at the step rate
    r.lag = max(1, round(cfg["levelling_accel_s"] * r.step_rate)) if cfg["levelling_accel_s"] > 0 else 0
    r.lag_s = r.lag / r.step_rate if r.lag else 1.0
    r.smooth_w = _smoothing_window(imu_t, float(cfg["dzupt_smooth_s"]))
    total = len(leg.imu)           # run() gives the whole trial: room for all of it, each row copied once
    for g in (r.imu_t_g, r.wz_g, r.cs_omega, r.cs_f):
        g.reserve(total)
    for g in (r.speed_g, r.v_ne_g, r.ned_g, r.ned_plain_g):
        g.reserve(total - len(imu) + 1)
    _append(r, imu, dvl.between(None, outage_start_ns))
    r.n_pre = len(imu_t)
    # the leg's calibrations: x, y gyro biases (steps before the outage), the slip model's scale
    _steps(r)
    pre_k = r.imu_t[r.step_idx.a] < outage_start_ns
    r.w_level_bias = np.array([*r.w_k.a[pre_k, :2].mean(axis=0), 0.0])
    _slip_calibration(r)
    _stage(r.stages, stage, None)
    r.runtime_s += time.perf_counter() - t_start
    return r


def step(state: State, block: Trial) -> tuple[State, dict]:
    """Advance Method 1 over ``block`` (IMU and DVL rows after the ones seen so far); the outputs now final.

    The outputs (a dict of arrays, one row per trace epoch of the outage,
    ``trace_rate_hz``): ``t_ns``, ``lat_rad``, ``lon_rad``, ``ned_m`` (north,
    east), ``heading_rad``, ``course_rad``, ``speed_mps``, ``bias_rad_s``,
    ``slip_rad``; the epochs whose outputs became final with this block. They
    lag the block's end by at most :func:`latency_ns` (the next DVL ping, the
    next speed-filter step).
    """
    t_start = time.perf_counter()
    imu = block.imu if "imu" in block.streams else None
    dvl = block.dvl if "dvl" in block.streams else None
    for rows, seen in ((imu, state.imu_t_g), (dvl, state.dvl_raw_t)):
        if rows is not None and len(rows) and len(seen) and int(rows.t_ns[0]) <= int(seen.a[-1]):
            raise ValueError("method1: a block must follow the data already seen")
    _append(state, imu, dvl)
    out = _advance(state)
    _forget(state)
    state.runtime_s += time.perf_counter() - t_start
    return state, out


def finish(state: State) -> tuple[dict, Trace]:
    """Close the run: the last speed-filter step is the last IMU sample, the pings still waiting are used.

    Returns the outputs that became final at the end (as :func:`step`'s) and the trace of the whole run.
    """
    t_start = time.perf_counter()
    state.finished = True
    if state.i0 is None:
        raise Method1Error("method1: the outage start is outside the IMU data")
    out = _advance(state)
    if not state.calibrated:
        raise Method1Error("method1: no DVL ping with bottom lock in the trial: no speed to dead-reckon with")
    _release_sums(state)
    state.runtime_s += time.perf_counter() - t_start
    stage = ("trace", time.perf_counter())
    _assemble(state)
    _write_trace(state)
    _stage(state.stages, stage, None)
    state.trace.summary.update({"runtime_s": state.runtime_s, "stage_times_s": state.stages, **_summary(state)})
    return out, state.trace


def _forget(r: State) -> None:
    """Let go the running sums' rows no stage will read again (memory layout only: the values are unchanged).

    ``cs_omega``, ``cs_f``: the next steps read from the last step's sample on
    (:func:`_steps`), the body rate of a ping from 50 ms before the earliest
    ping still waiting, or after the last ping seen (:func:`_rate_at`);
    ``cs_wz``: the next trailing mean reads from one smoothing window before
    the next sample to integrate (:func:`_heading`).
    """
    n = len(r.imu_t_g)
    if not n:
        return
    keep = int(r.step_idx.a[-1]) if len(r.step_idx) else 0
    t, imu_t = r.dvl_raw_t.a, r.imu_t
    t_next = int(t[r.dvl_pending[0]]) if r.dvl_pending else (int(t[-1]) + 1 if len(t) else None)
    if t_next is None:
        keep = 0
    else:
        keep = min(keep, int(np.searchsorted(imu_t, t_next - _RATE_HALF_NS, "left")) - 1)
    keep = max(0, min(keep, n - 1))   # the last row: the next block's running sums continue from it
    r.cs_omega.forget(keep)
    r.cs_f.forget(keep)
    if r.i0 is None or not len(r.cs_wz) or r.smooth_w < 0:
        return
    k0 = len(r.psi_g)                 # the next outage sample to integrate
    if r.smooth_w > 0:
        lo = k0 + 1 - r.smooth_w
    else:
        window_ns = int(float(r.cfg["dzupt_smooth_s"]) * 1e9) + 1_000_000
        t_k = imu_t[min(r.i0 + k0, n - 1)]
        lo = int(np.searchsorted(imu_t, t_k - window_ns, "left")) - r.i0
    r.cs_wz.forget(max(0, min(lo - 2, len(r.cs_wz) - 1)))


def _release_sums(r: State) -> None:
    """After the last advance: the running sums of the data (``cs_omega``, ``cs_f``, ``cs_wz``; 56 bytes an IMU
    sample, 480 MB a day at 100 Hz) are read by no stage any more; let them go before the trace is built."""
    for name in ("cs_omega", "cs_f", "cs_wz"):
        old = getattr(r, name)
        setattr(r, name, _Tail(old._a.shape[1:], old._a.dtype))


def run(trial: Trial, outage_start_ns: int, config: dict | None = None) -> Trace:
    """Navigate ``trial`` from ``outage_start_ns`` on by Method 1 (see the module docstring): init, one step, finish."""
    state = init(config, trial, outage_start_ns)
    state, _ = step(state, after(trial, int(outage_start_ns)))
    return finish(state)[1]


def after(trial: Trial, start_ns: int, end_ns: int | None = None) -> Trial:
    """The IMU and DVL rows of ``trial`` with start_ns <= t < end_ns: a block for :func:`step`."""
    streams = {n: trial.streams[n].between(start_ns, end_ns) for n in ("imu", "dvl") if n in trial.streams}
    return Trial(streams=streams, info=trial.info, annotations=[], config_toml=trial.config_toml, path=trial.path)


def latency_ns(state: State) -> int:
    """How far the outputs can lag the data, ns: the wait for the next DVL ping (at most ``dvl_interp_max_gap_s``)
    and its rate window, one speed-filter step, one trace epoch (the outputs are at the trace epochs)."""
    return (int(float(state.cfg["dvl_interp_max_gap_s"]) * 1e9) + _RATE_HALF_NS + int(1e9 / state.step_rate)
            + int(1e9 / float(state.cfg["trace_rate_hz"])))


_RATE_HALF_NS = 50_000_000     # the body rate at a DVL ping is the mean over +/- 50 ms (nav.dvl_mount.rate_at)


def _append(r: State, imu, dvl) -> None:
    """Take a block's rows into the state's arrays (the z rate less the leg's bias, running sums for the steps)."""
    if imu is not None and len(imu):
        omega = np.asarray(imu["omega_ib_b"], float)
        f = np.asarray(imu["f_ib_b"], float)
        n0 = len(r.imu_t_g)
        r.imu_t_g.extend(imu.t_ns)
        r.wz_g.extend(omega[:, 2])
        _temperature_means(r, np.asarray(imu["temperature_c"], float))
        r.cs_omega.extend(omega)
        r.cs_omega.rows(n0)[:, 2] -= r.bias0       # the state's copy: the z rate less the leg's bias
        r.cs_omega.cumsum_from(n0)
        r.cs_f.extend_cumsum(f)
        if r.i0 is None:
            k = np.flatnonzero(np.asarray(imu.t_ns) >= r.outage_start_ns)
            if len(k):
                r.i0 = n0 + int(k[0])
    if dvl is not None and len(dvl):
        r.dvl_raw_t.extend(dvl.t_ns)
        r.dvl_raw_lock.extend(np.asarray(dvl["bottom_lock"], bool))
        r.dvl_raw_v.extend(np.asarray(dvl["v_d"], float))
        if r.has_water:
            r.dvl_raw_wv.extend(np.asarray(dvl["water_v_d"], float))
            r.dvl_raw_wlock.extend(np.asarray(dvl["water_lock"], bool))


def _smoothing_window(imu_t: np.ndarray, window_s: float) -> int:
    """DZUPT's yaw-rate smoothing window in samples when the IMU is regular (as in :func:`direction_kf.trailing_mean`), else 0."""
    if window_s <= 0:
        return -1
    t_s = (imu_t - imu_t[0]) * 1e-9
    n = len(t_s)
    if n > 2:
        dt = (t_s[-1] - t_s[0]) / (n - 1)
        if dt > 0 and np.all(np.diff(t_s[:: max(1, n // 1000)]) > 0) and abs(float(np.max(np.diff(t_s))) - dt) < 0.01 * dt:
            return max(1, int(np.floor(window_s / dt + 1e-9)))
    return 0


def _advance(r: State) -> dict:
    """Run every stage as far as the data allow; the outputs that became final."""
    stage = ("speed_kf", time.perf_counter())
    _steps(r)
    _dvl_pings(r)
    _dvl_at_steps(r)
    if not r.calibrated:
        if not _calibration_ready(r):
            _stage(r.stages, stage, None)
            return _outputs(r, 0)
        _front_end(r)
        _leg_offset(r)
        _speed(r)
        stage = _stage(r.stages, stage, "alignment")
        _alignment(r)
        r.dz_st, r.dz_sti = dzupt.new_state(r.heading0, r.bias0)
        stage = _stage(r.stages, stage, "heading")
        _heading(r)
        stage = _stage(r.stages, stage, "slip")
        _slip(r)
        stage = _stage(r.stages, stage, "position")
        _current_start(r)
        _current(r)
        _choose(r)
        r.calibrated = True
    else:
        _front_end(r)
        _speed(r)
        stage = _stage(r.stages, stage, "heading")
        _heading(r)
        stage = _stage(r.stages, stage, "slip")
        _slip(r)
        stage = _stage(r.stages, stage, "position")
        _current(r)
    _crab_windows(r)
    n0 = len(r.ned_g)
    _dead_reckoning(r)
    if r.origin is None and len(r.speed_g):
        r.origin = _start_position(r.trial, r.gfix, r.outage_start_ns, r.heading0, r.direction0, r.speed_g.a[0], r.cfg)
    stage = _stage(r.stages, stage, "temperature")
    _temperature(r)
    _stage(r.stages, stage, None)
    return _outputs(r, n0)


def _outputs(r: State, n0: int) -> dict:
    """The outputs at the trace epochs (every ``trace_rate_hz``-th of the outage samples, and the last one at
    the end) among the outage samples n0 on that the dead reckoning has reached."""
    n1 = len(r.ned_g)
    m = max(1, round(r.imu_rate / float(r.cfg["trace_rate_hz"])))
    sel = np.arange(-(-n0 // m) * m, n1, m, dtype=np.int64)
    if r.finished and r.i0 is not None and n1 == len(r.imu_t_g) - r.i0 and n1 and (len(sel) or n0 < n1) \
            and (not len(sel) or sel[-1] != n1 - 1) and (not len(r.out_sel) or r.out_sel.a[-1] != n1 - 1):
        sel = np.append(sel, n1 - 1)
    ned = r.ned_g.a[sel]
    lat, lon, _ = ned_to_lla(_down0(ned), *r.origin) if len(sel) else (np.zeros(0), np.zeros(0), None)
    r.out_sel.extend(sel, fresh=True)
    r.out_lat.extend(lat, fresh=True)
    r.out_lon.extend(lon, fresh=True)
    v_ne = r.v_ne_g.a[sel]
    return {"t_ns": r.imu_t[r.i0 + sel] if len(sel) else np.zeros(0, np.int64), "lat_rad": np.asarray(lat),
            "lon_rad": np.asarray(lon), "ned_m": ned, "heading_rad": r.heading_g.a[sel],
            "course_rad": np.arctan2(v_ne[:, 1], v_ne[:, 0]), "speed_mps": r.speed_g.a[sel],
            "bias_rad_s": r.hbias_g.a[sel], "slip_rad": r.beta_g.a[sel]}


def _down0(ne: np.ndarray) -> np.ndarray:
    """(N, 3) north, east, down from (N, 2) north, east (the plane: down 0)."""
    return np.column_stack([ne, np.zeros(len(ne))])


def _steps(r: State) -> None:
    """The speed filter's steps: every ``per_step``-th IMU sample (and the last one at the end), with the means of
    the bias-corrected rate and of the specific force over each step's samples (previous step end, this step end]."""
    n = len(r.imu_t_g)
    done = len(r.step_idx)
    first = 0 if done == 0 else int(r.step_idx.a[-1]) + 1
    start = -(-first // r.per_step) * r.per_step
    new = np.arange(start, n, r.per_step, dtype=np.int64)
    if r.finished and n and (len(new) == 0 or new[-1] != n - 1) and (done == 0 or r.step_idx.a[-1] != n - 1):
        new = np.append(new, n - 1)
    if not len(new):
        return
    prev = np.concatenate([[r.step_idx.a[-1] if done else -1], new[:-1]])
    cnt = (new - prev)[:, None]
    for cs, out in ((r.cs_omega, r.w_k), (r.cs_f, r.f_k)):
        lo = np.where((prev >= 0)[:, None], cs.at(np.where(prev >= 0, prev, cs.base)), 0.0)
        out.extend((cs.at(new) - lo) / cnt, fresh=True)
    r.step_idx.extend(new)


def _dvl_pings(r: State) -> None:
    """Bottom-lock changes (events) and each valid ping at the reference point, once the IMU covers its rate window."""
    t, lock, v = r.dvl_raw_t.a, r.dvl_raw_lock.a, r.dvl_raw_v.a
    i0 = r.n_dvl_raw_done
    if i0 < len(t):
        new = lock[i0:]
        before = np.concatenate([[new[0] if r.lock_prev is None else r.lock_prev], new[:-1]])
        if r.lock_prev is None and not new[0]:
            r.trace.event(int(t[i0]), "bottom-lock-lost", "DVL has no bottom lock", "warning")
        for i in np.flatnonzero(new != before) + i0:
            if lock[i]:
                r.trace.event(int(t[i]), "bottom-lock-regained", "DVL bottom lock regained")
            else:
                r.trace.event(int(t[i]), "bottom-lock-lost",
                              "DVL bottom lock lost: speed filter coasting on the accelerometers", "warning")
        r.lock_prev = bool(new[-1])
        valid = np.flatnonzero(new & np.all(np.isfinite(v[i0:]), axis=1)) + i0
        r.dvl_pending.extend(valid.tolist())
    r.n_dvl_raw_done = len(t)
    if not r.dvl_pending or not len(r.imu_t_g):
        return
    imu_t = r.imu_t
    pend = np.asarray(r.dvl_pending)
    ready = pend if r.finished else pend[t[pend] + _RATE_HALF_NS <= imu_t[-1]]
    if not len(ready):
        return
    r.dvl_pending = r.dvl_pending[len(ready):]
    tp = t[ready]
    r.dvl_t_g.extend(tp)
    r.v_ref_g.extend(dvl_velocity_at_reference(v[ready], _rate_at(r, tp), r.C_bd, r.r_dvl), fresh=True)


def _rate_at(r: State, t_ns: np.ndarray) -> np.ndarray:
    """The bias-corrected body rate at times ``t_ns``: the mean over +/- 50 ms (the nearest sample if none there),
    from the running sums (:func:`nav.dvl_mount.rate_at` on the samples)."""
    imu_t, cs = r.imu_t, r.cs_omega
    lo = np.searchsorted(imu_t, t_ns - _RATE_HALF_NS, "left")
    hi = np.searchsorted(imu_t, t_ns + _RATE_HALF_NS, "right")
    near = np.clip(np.searchsorted(imu_t, t_ns), 0, len(imu_t) - 1)

    cnt = hi - lo
    used = cnt > 0     # the mean over the window; else the nearest sample (each read only where it is taken)

    def below(i, where):      # the sum of the samples before i
        take = where & (i > 0)
        return np.where(take[:, None], cs.at(np.where(take, i - 1, cs.base)), 0.0)
    inside = (cs.at(np.where(used, hi - 1, cs.base)) - below(lo, used)) / np.maximum(cnt, 1)[:, None]
    return np.where(used[:, None], inside, cs.at(np.where(used, cs.base, near)) - below(near, ~used))


def _dvl_at_steps(r: State) -> None:
    """The DVL velocity at each step, interpolated between the pings either side (held over a gap longer than
    ``dvl_interp_max_gap_s``, and beyond the last ping): a step waits for its next ping, or for the gap to pass."""
    k0, k1 = len(r.v_k), len(r.step_idx)
    if k0 == k1 or not len(r.dvl_t_g):
        return
    pt, pv = r.dvl_t_g.a, r.v_ref_g.a
    t_k = r.imu_t[r.step_idx.a[k0:k1]]
    jq = np.searchsorted(pt, t_k, "right")
    gap_ns = int(float(r.cfg["dvl_interp_max_gap_s"]) * 1e9)
    if not r.finished:
        # a ping within the gap would be here by now (a block brings the DVL rows up to its end)
        waited = (jq > 0) & (pt[np.maximum(jq - 1, 0)] + gap_ns + _RATE_HALF_NS <= r.imu_t[-1])
        ok = (jq < len(pt)) | waited
        cut = int(np.argmin(ok)) if not ok.all() else len(ok)
        t_k, jq = t_k[:cut], jq[:cut]
    if not len(t_k):
        return
    v = np.zeros((len(t_k), 3))
    v[:, 0] = np.interp(t_k, pt, pv[:, 0])
    v[:, 1] = np.interp(t_k, pt, pv[:, 1])
    jp = jq - 1
    hold = (jp >= 0) & ((jq >= len(pt)) | (pt[np.minimum(jq, len(pt) - 1)] - pt[np.maximum(jp, 0)] > gap_ns))
    v[hold, :2] = pv[jp[hold], :2]
    r.v_k.extend(v, fresh=True)


def _calibration_ready(r: State) -> bool:
    """The leg's steps have their DVL velocity up to the first step after the outage's first IMU sample."""
    if r.i0 is None or not len(r.v_k):
        return False
    if r.finished:
        return len(r.v_k) == len(r.step_idx)
    return int(r.imu_t[r.step_idx.a[len(r.v_k) - 1]]) > int(r.imu_t[r.i0])


def _front_end(r: State) -> None:
    """x, y acceleration at the steps that have their DVL velocity: the specific force, with gravity taken out by
    the IMU's own complementary filter levelled on the specific force less the ship's acceleration (if configured)."""
    k0, k1 = len(r.a_k), len(r.v_k)
    if k0 == k1:
        return
    cfg = r.cfg
    f_k, v_k = r.f_k.a, r.v_k.a
    a = np.ascontiguousarray(f_k[k0:k1, :2])
    if cfg["gravity_compensation"]:
        idx = np.arange(k0, k1)
        f_level = f_k[k0:k1].copy()
        if r.lag:
            # levelling sees gravity only once the ship's own acceleration (the DVL's velocity change over
            # the last levelling_accel_s, causal) is taken out of the specific force
            j = np.where(idx >= r.lag, idx - r.lag, 0)
            f_level[:, 0] -= (v_k[idx, 0] - v_k[j, 0]) / r.lag_s
            f_level[:, 1] -= (v_k[idx, 1] - v_k[j, 1]) / r.lag_s
        w_level = r.w_k.a[k0:k1] - r.w_level_bias        # x, y gyro bias: the mean roll and pitch rate over the leg
        t0 = r.imu_t[r.step_idx.a[0]]
        t_s = (r.imu_t[r.step_idx.a[k0:k1]] - t0) * 1e-9
        if k0 == 0:
            rp = complementary_roll_pitch(t_s, w_level, f_level, gain=r.gain, v_b=v_k[k0:k1],
                                          n_level=max(1, round(r.step_rate)))
        else:   # resumed from the last step's roll and pitch
            prev = k0 - 1
            t_p = (r.imu_t[r.step_idx.a[prev]] - t0) * 1e-9
            rp = np.empty((k1 - k0 + 1, 2))
            _complementary_run(np.concatenate([[t_p], t_s]), np.vstack([np.zeros((1, 3)), w_level]),
                               np.vstack([np.zeros((1, 3)), f_level]), np.vstack([np.zeros((1, 3)), v_k[k0:k1]]),
                               float(r.gain), float(r.roll_pitch[0]), float(r.roll_pitch[1]), rp)
            rp = rp[1:]
        r.roll_pitch = rp[-1].copy()
        _add_gravity(a, rp, r.g)
    r.a_k.extend(a, fresh=True)


def _leg_offset(r: State) -> None:
    """The accelerometer offset: the observed acceleration's mean over the GNSS leg's steps (bias, levelling residue)."""
    t_k = r.imu_t[r.step_idx.a[: len(r.a_k)]]
    pre_k = t_k < r.outage_start_ns
    a_obs_pre = r.a_k.a[pre_k]
    if r.cfg["accel_rotation_terms"]:
        w_k, v_k = r.w_k.a[: len(pre_k)], r.v_k.a[: len(pre_k)]
        a_obs_pre = a_obs_pre + np.column_stack([w_k[pre_k, 2] * v_k[pre_k, 1], -w_k[pre_k, 2] * v_k[pre_k, 0]])
    r.acc_offset = a_obs_pre.mean(axis=0) if pre_k.any() else np.zeros(2)


def _speed(r: State) -> None:
    """The speed filter (Eq. 16-17) over the steps that have their accelerations, resumed from its last state."""
    k0, k1 = len(r.kf_xs), len(r.a_k)
    if k0 == k1:
        return
    cfg = r.cfg
    steps = r.step_idx.a
    t_first = r.imu_t[steps[0]]
    t_blk = r.imu_t[steps[k0:k1]]
    pt, pv = r.dvl_t_g.a, r.v_ref_g.a
    j0 = r.n_dvl_kf
    if k0 == 0:
        j0 = int(np.searchsorted(pt, t_first, "left"))       # pings before the first step are not used
    j1 = int(np.searchsorted(pt, t_blk[-1], "right"))
    j1 = max(j1, j0)
    if r.kf_x is None:
        r.kf_x = np.zeros(4)
        if j0 < len(pt):
            r.kf_x[:2] = pv[j0, :2]
        r.kf_P = np.diag([1.0, 1.0, 0.1, 0.1])
    t_s = (t_blk - t_first) * 1e-9
    t_prev = (r.imu_t[steps[k0 - 1]] - t_first) * 1e-9 if k0 else 0.0
    dvl_step = np.searchsorted(t_blk, pt[j0:j1], "left").astype(np.int64)
    xs, Ps, inno, S, used = speed_kf._speed_block(
        t_s, np.ascontiguousarray(r.a_k.a[k0:k1] - r.acc_offset), np.ascontiguousarray(r.w_k.a[k0:k1, 2]), dvl_step,
        np.ascontiguousarray(pv[j0:j1, :2]), r.kf_x, r.kf_P, t_prev, k0 > 0,
        float(cfg["speed_kf_jerk_psd"]), float(cfg["dvl_sd_mps"]) ** 2, float(cfg["accel_sd_mps2"]) ** 2,
        float(cfg["dvl_gate_sigma"]), bool(cfg["accel_rotation_terms"]))
    r.kf_xs.extend(xs, fresh=True)
    r.kf_Ps.extend(Ps, fresh=True)
    r.kf_dvl_t.extend(pt[j0:j1])
    r.kf_inno.extend(inno, fresh=True)
    r.kf_S.extend(S, fresh=True)
    r.kf_used.extend(used, fresh=True)
    r.n_dvl_kf = j1


def _alignment(r: State) -> None:
    """3. Heading at the outage: the direction carried to the outage by the gyro, less the DVL's drift angle."""
    d, imu_t, i0, outage_start_ns = r.d, r.imu_t, r.i0, r.outage_start_ns
    s_t, s_x = r.kf_t, r.kf_xs.a
    last_dir = int(np.flatnonzero(np.isfinite(d.x[:, 0]))[-1])
    j_dir = int(np.searchsorted(imu_t, int(d.t_ns[last_dir]), "right"))
    dt_imu = np.diff(imu_t[: i0 + 1], prepend=imu_t[0]) * 1e-9
    r.direction0 = float(wrap_pi(d.x[last_dir, 0] + np.sum((r.wz[j_dir:i0 + 1] - r.bias0) * dt_imu[j_dir:i0 + 1])))
    win = (s_t <= outage_start_ns) & (s_t > outage_start_ns - int(r.cfg["align_window_s"] * 1e9))
    if not win.any():
        win = s_t <= outage_start_ns
    drift_samples = np.arctan2(s_x[win, 1], s_x[win, 0])
    r.drift0 = float(np.arctan2(np.mean(np.sin(drift_samples)), np.mean(np.cos(drift_samples))))
    r.heading0 = float(wrap_pi(r.direction0 - r.drift0))


def _heading(r: State) -> None:
    """4. Heading integration with DZUPT (Eq. 12-14) over the outage samples not yet integrated (resumed loop)."""
    cfg, i0 = r.cfg, r.i0
    k0, k1 = i0 + len(r.psi_g), len(r.imu_t_g)
    if k0 >= k1:
        return
    t_ns = r.imu_t[k0:k1]
    t_s = (t_ns - r.imu_t[i0]) * 1e-9
    omega = np.ascontiguousarray(r.wz[k0:k1])
    r.cs_wz.extend_cumsum(omega)
    if r.smooth_w < 0:
        smooth = omega
    else:   # trailing mean over dzupt_smooth_s (direction_kf.trailing_mean, carried over the blocks)
        cs = r.cs_wz                       # cs.at(i): the sum of the outage's samples 0..i
        idx = np.arange(k0 - i0 + 1, k1 - i0 + 1)
        if r.smooth_w > 0:
            lo = np.maximum(idx - r.smooth_w, 0)
        else:   # by time: searched among the samples of the last window only
            window_s = float(cfg["dzupt_smooth_s"])
            base = max(i0, int(np.searchsorted(r.imu_t, r.imu_t[k0] - int(window_s * 1e9) - 1_000_000, "left")))
            t_rel = (r.imu_t[base:k1] - r.imu_t[i0]) * 1e-9
            lo = base - i0 + np.searchsorted(t_rel, t_s - window_s, "right")
        smooth = (cs.at(idx - 1) - np.where(lo > 0, cs.at(np.where(lo > 0, lo - 1, cs.base)), 0.0)) / (idx - lo)
    psi, bias, rate, ws, we, wb, wp = dzupt._heading_loop(
        t_s, omega, np.ascontiguousarray(smooth, dtype=np.float64), r.dz_st, r.dz_sti,
        float(cfg["dzupt_threshold_rad_s"]), float(cfg["dzupt_window_s"]), bool(cfg["dzupt_enabled"]),
        dzupt.MAX_WINDOWS, cfg["dzupt_average"] == "leg")
    r.psi_g.extend(psi, fresh=True)
    r.heading_g.extend((psi + np.pi) % (2 * np.pi) - np.pi, fresh=True)    # as dzupt.integrate_heading wraps
    r.hbias_g.extend(bias, fresh=True)
    r.hrate_g.extend(rate, fresh=True)
    t_out = r.imu_t[i0:]
    for a, b, b_new, b_old in zip(t_out[ws], t_out[we], wb, wp):
        r.windows.append((int(a), int(b), float(b_new), float(b_old)))
        r.trace.event(int(b), "dzupt", f"DZUPT: straight {1e-9 * (b - a):.0f} s, yaw-rate bias "
                      f"{b_old / DEG:+.4f} -> {b_new / DEG:+.4f} deg/s")


def _slip_calibration(r: State) -> None:
    """5. The slip model's scale from the turns of the GNSS leg; the low-passed yaw rate over the leg."""
    cfg, n = r.cfg, r.n_pre
    t_s = (r.imu_t[:n] - r.imu_t[0]) * 1e-9
    x = r.wz[:n] - r.bias_imu_pre
    r.rate_lp_g.extend(slip.lowpass(t_s, x, float(cfg["slip_lag_s"])), fresh=True)
    r.ship = cfg["drift"] in ("auto", "model")          # the ship's drift model (slip, crab, current) is asked for
    r.use_slip = bool(cfg["slip"]) and r.ship
    if r.use_slip:
        if cfg["slip_full_rate_deg_s"] is not None:
            r.full_rate = float(cfg["slip_full_rate_deg_s"]) * DEG
        else:
            rate_2s = direction_kf.trailing_mean(t_s, x, 2.0)
            r.full_rate = slip.calibrate_full_rate(t_s, rate_2s, float(cfg["slip_min_turn_deg"]))
        if r.full_rate is None or r.full_rate <= 0:
            r.trace.event(r.outage_start_ns, "slip", "no turn of 90 deg or more before the outage to scale the slip "
                          "model on, and no slip_full_rate_deg_s in the config: slip correction off", "warning")
            r.use_slip = False
        else:
            r.slip_gain = slip.gain_for_half_turn(r.full_rate, float(cfg["slip_max_deg"]) * DEG, float(cfg["slip_lag_s"]))


def _slip(r: State) -> None:
    """5. The low-passed yaw rate (less the bias in use) and the slip angle over the outage samples with a heading."""
    k0, k1 = len(r.rate_lp_g), r.i0 + len(r.psi_g)
    if k0 >= k1:
        return
    t_s = (r.imu_t[k0 - 1:k1] - r.imu_t[0]) * 1e-9
    x = r.wz[k0:k1] - r.hbias_g.a[k0 - r.i0:]
    y = slip.lowpass_block(t_s[1:], np.ascontiguousarray(x), float(r.cfg["slip_lag_s"]), float(r.rate_lp_g.a[-1]), t_s[0])
    r.rate_lp_g.extend(y, fresh=True)
    r.beta_g.extend(slip.slip_angle(y, r.slip_gain, float(r.cfg["slip_sign"])) if r.use_slip else np.zeros(len(y)), fresh=True)


def _current_start(r: State) -> None:
    """6. The sea current's pings of the GNSS leg (heading from the gyro carried back from the aligned heading)."""
    cfg = r.cfg
    if not (r.ship and cfg["current"] == "vector" and r.has_water):
        r.current_g = None
    else:
        t = r.dvl_raw_t.a
        pre = _current_pings(r, 0, len(t)) & (t < r.outage_start_ns)
        if pre.sum() < 10:
            r.current_g = None
        else:
            r.current_g = _Grow((2,))
            _current_add(r, np.flatnonzero(pre), _leg_heading(r, t[pre]))
            r.n_dvl_cur = int(np.searchsorted(t, r.outage_start_ns, "left"))
    if r.current_g is None:
        r.trace.event(r.outage_start_ns, "current", "no DVL water track before the outage: the current is taken as "
                      "the crab angle at the outage instead of a vector", "warning")


def _current_pings(r: State, i0: int, i1: int) -> np.ndarray:
    """Raw DVL pings i0:i1 that measure the current: bottom and water lock, finite, within the window before the outage."""
    t = r.dvl_raw_t.a[i0:i1]
    v, wv = r.dvl_raw_v.a[i0:i1], r.dvl_raw_wv.a[i0:i1]
    ok = (r.dvl_raw_lock.a[i0:i1] & r.dvl_raw_wlock.a[i0:i1] & np.all(np.isfinite(v), axis=1)
          & np.all(np.isfinite(wv), axis=1) & (t >= r.outage_start_ns - int(float(r.cfg["current_window_s"]) * 1e9)))
    if not r.cfg["current_track"]:
        ok &= t < r.outage_start_ns
    return ok


def _current_add(r: State, idx: np.ndarray, psi: np.ndarray) -> None:
    """Pings ``idx`` (raw) of the current with the heading at each: rotated to n, their trailing mean (causal)."""
    t = r.dvl_raw_t.a[idx]
    c_b = (r.dvl_raw_v.a[idx] - r.dvl_raw_wv.a[idx]) @ r.C_bd.T
    c, s = np.cos(psi), np.sin(psi)
    c_n = np.column_stack([c * c_b[:, 0] - s * c_b[:, 1], s * c_b[:, 0] + c * c_b[:, 1]])
    n0 = len(r.cur_t)
    r.cur_cs.extend_cumsum(c_n)
    r.cur_t.extend(t)
    tt, cs = r.cur_t.a, np.concatenate([np.zeros((1, 2)), r.cur_cs.a])
    idx_all = np.arange(n0 + 1, len(tt) + 1)
    lo = np.searchsorted(tt, tt[n0:] - int(float(r.cfg["current_window_s"]) * 1e9), "right")
    r.cur_mean.extend((cs[idx_all] - cs[lo]) / (idx_all - lo)[:, None], fresh=True)


def _current(r: State) -> None:
    """6. The current at the filtered steps: its pings up to each (heading of the moment), the last mean held."""
    if r.current_g is None:
        return
    k1 = len(r.kf_xs)
    t_last = int(r.imu_t[r.step_idx.a[k1 - 1]])
    t = r.dvl_raw_t.a
    i1 = int(np.searchsorted(t, t_last, "right"))
    if i1 > r.n_dvl_cur:
        ok = np.flatnonzero(_current_pings(r, r.n_dvl_cur, i1)) + r.n_dvl_cur
        if len(ok):
            t_out, psi = r.t_out[: len(r.psi_g)], r.psi_g.a
            lo = max(0, int(np.searchsorted(t_out, t[ok[0]], "left")) - 1)
            _current_add(r, ok, np.interp(t[ok], t_out[lo:], psi[lo:]))
        r.n_dvl_cur = i1
    k0 = len(r.current_g)
    if k0 < k1:
        j = np.searchsorted(r.cur_t.a, r.imu_t[r.step_idx.a[k0:k1]], "right") - 1
        r.current_g.extend(r.cur_mean.a[np.clip(j, 0, len(r.cur_t) - 1)], fresh=True)


def _choose(r: State) -> None:
    """6. The GNSS leg's verdict on the ship model: the dead reckoning's mode, the slip and the crab at the outage."""
    cfg = r.cfg
    mode = 2 if not r.ship else (1 if r.current_g is not None else 0)
    if r.current_g is not None:
        c0 = r.current_g.a[min(int(np.searchsorted(r.kf_t, r.outage_start_ns)), len(r.current_g) - 1)]
        r.trace.event(r.outage_start_ns, "current", f"current from DVL bottom minus water track at the outage: "
                      f"{np.hypot(*c0):.2f} m/s toward {np.degrees(np.arctan2(c0[1], c0[0])) % 360:.0f} deg")
    if r.ship:
        i0 = r.i0
        rate_lp = r.rate_lp_g.a
        beta_leg = slip.slip_angle(rate_lp[:i0], r.slip_gain, float(cfg["slip_sign"])) if r.use_slip else np.zeros(i0)
        r.fit = _ship_model_fit(r, beta_leg, mode)
        r.use_slip, r.ship_applied = _choose_ship_model(r.trace, r.fit, r.use_slip, mode, r.outage_start_ns, cfg)
        if not r.use_slip:
            n = len(r.beta_g)
            r.beta_g = _Grow(())
            r.beta_g.extend(np.zeros(n))
        if not r.ship_applied:
            mode = 2
    r.mode = mode
    if mode == 2:
        r.ned_plain_g = r.ned_g            # the baseline is the solution
    crab0 = r.drift0 - (r.beta_g.a[0] if len(r.beta_g) else 0.0)
    r.crab_t, r.crab_v = [r.outage_start_ns], [crab0]
    r.dr_st, r.dr_sti = np.zeros(3), np.zeros(2, np.int64)
    r.dr_plain_st, r.dr_plain_sti = np.zeros(3), np.zeros(2, np.int64)


def _crab_windows(r: State) -> None:
    """The crab re-read from the DVL on each DZUPT straight window the speed filter has passed (``crab_update``)."""
    if not (r.ship_applied and r.cfg["crab_update"]):
        return
    k1 = len(r.kf_xs)
    t_last = int(r.imu_t[r.step_idx.a[k1 - 1]])
    s_t, s_x = r.kf_t, r.kf_xs.a
    while r.n_windows_crab < len(r.windows) and (r.windows[r.n_windows_crab][1] <= t_last or r.finished):
        ws, we = r.windows[r.n_windows_crab][:2]
        r.n_windows_crab += 1
        # on each DZUPT straight window the slip model is nil: the drift the DVL measures there is the crab
        k = (s_t >= ws) & (s_t <= we)
        if k.sum() < 10:
            continue
        a = np.arctan2(s_x[k, 1], s_x[k, 0])
        r.crab_t.append(int(we))
        r.crab_v.append(float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))))


def _dead_reckoning(r: State) -> None:
    """6. Eq. 18-19 over the outage samples whose next speed-filter step is done (all of them at the end)."""
    k0 = len(r.ned_g)
    n_h = len(r.psi_g)
    n_kf = len(r.kf_xs)
    steps = r.step_idx.a
    t_out = r.t_out
    t_last = r.imu_t[steps[n_kf - 1]]
    k1 = n_h if r.finished and n_kf == len(steps) else min(n_h, int(np.searchsorted(t_out, t_last, "left")))
    if k1 <= k0:
        return
    t0 = t_out[0]
    t_s = (t_out[k0:k1] - t0) * 1e-9
    j0 = int(r.dr_sti[0])                  # the loops' step: only the steps from it on are passed
    kf_t_s = (r.imu_t[steps[j0:n_kf]] - t0) * 1e-9
    kf_x = r.kf_xs.a[j0:n_kf]
    heading = r.heading_g.a[k0:k1]
    beta = np.ascontiguousarray(r.beta_g.a[k0:k1])
    crab = (np.full(k1 - k0, r.crab_v[0]) if len(r.crab_v) == 1
            else _step_fill(np.asarray(r.crab_t, np.int64), np.asarray(r.crab_v), t_out[k0:k1]))
    cur = np.zeros((1, 2)) if r.current_g is None else r.current_g.a[j0:n_kf]
    m = k1 - k0
    r.dr_sti[0] -= j0
    _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, r.mode, cur, r.dr_st, r.dr_sti,
                       r.speed_g.claim(m), r.v_ne_g.claim(m), r.ned_g.claim(m))
    r.dr_sti[0] += j0
    if r.mode != 2:   # the plain baseline: the same heading, the DVL's own drift angle (no ship model)
        r.dr_plain_sti[0] -= j0
        _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, 2, np.zeros((1, 2)), r.dr_plain_st, r.dr_plain_sti,
                           np.empty(m), np.empty((m, 2)), r.ned_plain_g.claim(m))
        r.dr_plain_sti[0] += j0


def _temperature_means(r: State, temp: np.ndarray) -> None:
    """The 1 s means (``temp_m`` samples each, from the first sample) of the IMU temperature as the seconds end."""
    m = r.temp_m
    temp = np.concatenate([r.temp_part, temp]) if len(r.temp_part) else temp
    nb = len(temp) // m
    if nb:
        r.temp_1s_g.extend(temp[: nb * m].reshape(nb, m).mean(axis=1), fresh=True)
    r.temp_part = temp[nb * m:].copy()


def _temperature(r: State) -> None:
    """7. The IMU temperature on 1 s means: the reference before the outage, then the change and its crossings."""
    m = r.temp_m
    b0, b1 = len(r.temp_t_g), len(r.temp_1s_g)
    if b1 > b0:
        imu_t = r.imu_t
        r.temp_t_g.extend(imu_t[b0 * m: b1 * m: m] + (imu_t[m - 1] - imu_t[0]) // 2)
    t, temp = r.temp_t_g.a, r.temp_1s_g.a
    if not r.temp_ready:
        if not (r.finished or (len(t) and t[-1] >= r.outage_start_ns)):
            return
        r.temp_ready = True
        r.temp_ref = _temperature_reference(t, temp, r.outage_start_ns)
    k0 = int(np.searchsorted(t, r.outage_start_ns, "left")) + len(r.temp_change_g)
    if k0 >= len(t):
        return
    change = temp[k0:] - r.temp_ref
    r.temp_change_g.extend(change, fresh=True)
    if not np.isfinite(r.temp_ref):
        return
    range_c = float(r.cfg["temperature_range_c"])
    for tk, ck in zip(t[k0:], change):     # judged on 1 s means (nav.temperature.watch)
        out = abs(ck) > range_c
        if out and not r.temp_out:
            r.trace.event(int(tk), "temperature", (
                f"IMU temperature {r.temp_ref + ck:.2f} C is {ck:+.2f} C from {r.temp_ref:.2f} C at the outage start "
                f"(beyond +/-{range_c:g} C): the yaw-rate bias may have moved"), "warning")
        elif r.temp_out and not out:
            r.trace.event(int(tk), "temperature", f"IMU temperature back within +/-{range_c:g} C of {r.temp_ref:.2f} C",
                          "info")
        r.temp_out = out


def _temperature_reference(t, temp, outage_start_ns, window_s: float = 60.0):
    """The mean 1 s temperature over the minute before the outage (any before it if none); NaN without a sensor."""
    before = (t < outage_start_ns) & (t >= outage_start_ns - int(window_s * 1e9)) & np.isfinite(temp)
    if not before.any():
        before = (t < outage_start_ns) & np.isfinite(temp)
    return float(np.mean(temp[before])) if before.any() else float("nan")


def _assemble(r: State) -> None:
    """The whole run's arrays for the trace and the summary."""
    t_out = r.t_out
    w = r.windows
    ws = np.array([x[0] for x in w], np.int64)
    we = np.array([x[1] for x in w], np.int64)
    psi = r.psi_g.a
    r.h = dzupt.HeadingResult(heading_rad=r.heading_g.a, heading_unwrapped_rad=psi, bias_rad_s=r.hbias_g.a,
                              rate_rad_s=r.hrate_g.a, windows_start_ns=ws, windows_end_ns=we,
                              windows_bias_rad_s=np.array([x[2] for x in w]),
                              windows_prev_bias_rad_s=np.array([x[3] for x in w]))
    r.s = speed_kf.SpeedResult(t_ns=r.kf_t, x=r.kf_xs.a, P=r.kf_Ps.a, dvl_t_ns=r.kf_dvl_t.a,
                               dvl_innovation=r.kf_inno.a, dvl_S=r.kf_S.a, dvl_used=r.kf_used.a)
    r.current_n = None if r.current_g is None else r.current_g.a
    r.beta, r.rate_lp = r.beta_g.a, r.rate_lp_g.a
    r.speed, r.v_ne, r.ned, r.ned_plain = r.speed_g.a, r.v_ne_g.a, r.ned_g.a, r.ned_plain_g.a
    r.temp_t, r.temp_1s = r.temp_t_g.a, r.temp_1s_g.a
    r.temp_change = r.temp_change_g.a
    r.dvl_t, r.v_ref_b = r.dvl_t_g.a, r.v_ref_g.a
    assert len(r.ned) == len(t_out)


def _direction_stage(r: State, imu_t: np.ndarray, omega_b: np.ndarray) -> None:
    """1. The direction filter on the GNSS leg (Eq. 1-11; ``imu_t`` (M,), ``omega_b`` (M, 3) the IMU before the
    outage) and the yaw-rate bias at the outage."""
    cfg, trace, outage_start_ns = r.cfg, r.trace, r.outage_start_ns
    course, speed_g = _gnss_velocity_at_reference(r.trial, r.gvel, imu_t, omega_b, cfg)
    init_bias = cfg["initial_bias_rad_s"]
    d = direction_kf.run_direction_kf(r.gvel.t_ns, course, speed_g, imu_t, omega_b[:, 2], cfg,
                                      bias_init_rad_s=np.nan if init_bias is None else float(init_bias))
    bias0 = d.bias0_rad_s
    if not np.isfinite(bias0):
        bias0 = 0.0 if init_bias is None else float(init_bias)
        trace.event(outage_start_ns, "direction-kf",
                    "no straight, steady minute before the outage (both gate conditions): yaw-rate bias "
                    f"not estimated, {bias0 / DEG:.4f} deg/s used", "warning")
    else:
        age = (outage_start_ns - d.last_gated_ns) * 1e-9
        trace.event(d.last_gated_ns, "direction-kf",
                    f"last gated minute before the outage ({age:.0f} s before): yaw-rate bias {bias0 / DEG:.4f} deg/s")
    # bias in use over the whole trial: the direction stage's before the outage (DZUPT after, below)
    bias_pre = np.where(np.isfinite(d.bias_rad_s), d.bias_rad_s, bias0)
    r.d, r.bias0 = d, bias0
    r.bias_imu_pre = _step_fill(d.t_ns, bias_pre, imu_t, before=bias_pre[0])


def _write_trace(r: State) -> None:
    """Every intermediate into the trace (module docstring), the solution at ``trace_rate_hz``."""
    trace, d, s, h, t_out = r.trace, r.d, r.s, r.h, r.t_out
    sel = r.out_sel.a                  # the trace epochs: the outputs' (_outputs)
    ts = t_out[sel]
    lat, lon = r.out_lat.a, r.out_lon.a
    trace.add("solution/lat_rad", ts, lat, "rad")
    trace.add("solution/lon_rad", ts, lon, "rad")
    trace.add("solution/heading_rad", ts, h.heading_rad[sel], "rad")
    trace.add("solution/course_rad", ts, np.arctan2(r.v_ne[sel, 1], r.v_ne[sel, 0]), "rad")
    trace.add("solution/speed_mps", ts, r.speed[sel], "m/s")
    trace.add("position/ned_m", ts, r.ned[sel, :2], "m", ("north", "east"))
    lat_b, lon_b, _ = ned_to_lla(_down0(r.ned_plain[sel]), *r.origin)
    trace.add("baseline/lat_rad", ts, lat_b, "rad")
    trace.add("baseline/lon_rad", ts, lon_b, "rad")
    g = np.isfinite(d.x[:, 0])
    trace.add("direction_kf/direction_rad", d.t_ns[g], d.x[g, 0], "rad")
    trace.add("direction_kf/yaw_rate_rad_s", d.t_ns[g], d.x[g, 1], "rad/s")
    trace.add("direction_kf/sd", d.t_ns[g], np.sqrt(np.stack([d.P[g, 0, 0], d.P[g, 1, 1]], axis=1)), "",
              ("direction_rad", "yaw_rate_rad_s"), role="sd",
              of=("direction_kf/direction_rad", "direction_kf/yaw_rate_rad_s"))
    trace.add("direction_kf/covariance", d.t_ns[g], np.stack([d.P[g, 0, 0], d.P[g, 0, 1], d.P[g, 1, 1]], axis=1), "",
              ("P_dir_dir", "P_dir_rate", "P_rate_rate"))
    trace.add("direction_kf/innovation", d.t_ns[g], d.innovation[g], "", ("direction_rad", "yaw_rate_rad_s"))
    trace.add("direction_kf/gated", d.t_ns, d.gated.astype(float), "")
    trace.add("direction_kf/bias_rad_s", d.t_ns, d.bias_rad_s, "rad/s", panel="bias")
    trace.add("heading/bias_rad_s", ts, h.bias_rad_s[sel], "rad/s", panel="bias")
    trace.add("heading/yaw_rate_rad_s", ts, h.rate_rad_s[sel], "rad/s")
    trace.add("dzupt/bias_rad_s", np.concatenate([[r.outage_start_ns], h.windows_end_ns]),
              np.concatenate([[r.bias0], h.windows_bias_rad_s]), "rad/s", of="heading/bias_rad_s", panel="bias")
    trace.add("dzupt/window", h.windows_end_ns,
              np.column_stack([(h.windows_end_ns - h.windows_start_ns) * 1e-9, h.windows_prev_bias_rad_s,
                               h.windows_bias_rad_s]) if len(h.windows_end_ns) else np.zeros((0, 3)), "",
              ("duration_s", "previous_bias_rad_s", "bias_rad_s"))
    trace.add("dzupt/window_start_ns", h.windows_end_ns, h.windows_start_ns.astype(np.float64), "ns")
    trace.add("slip/slip_rad", ts, r.beta[sel], "rad")
    trace.add("slip/crab_rad", np.asarray(r.crab_t, dtype=np.int64), np.asarray(r.crab_v), "rad")
    if r.current_n is not None:
        k_out = s.t_ns >= r.outage_start_ns
        trace.add("current/current_n_mps", s.t_ns[k_out], r.current_n[k_out], "m/s", ("north", "east"))
    trace.add("slip/yaw_rate_lp_rad_s", ts, r.rate_lp[r.i0:][sel], "rad/s")
    _write_speed_trace(r)
    after = r.temp_t >= r.outage_start_ns
    trace.add("temperature/imu_c", r.temp_t[after], r.temp_1s[after], "C")
    trace.add("temperature/change_c", r.temp_t[after], r.temp_change, "C")


def _write_speed_trace(r: State) -> None:
    trace, s = r.trace, r.s
    trace.add("speed_kf/state", s.t_ns, s.x, "", ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))
    iu = np.triu_indices(4)
    trace.add("speed_kf/sd", s.t_ns, np.sqrt(np.stack([s.P[:, i, i] for i in range(4)], axis=1)), "",
              ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"), role="sd", of="speed_kf/state")
    names = ("vx", "vy", "ax", "ay")
    trace.add("speed_kf/covariance", s.t_ns, s.P[:, iu[0], iu[1]], "",
              tuple(f"P_{names[i]}_{names[j]}" for i, j in zip(*iu)))
    trace.add("speed_kf/speed_mps", s.t_ns, np.hypot(s.x[:, 0], s.x[:, 1]), "m/s")
    trace.add("dvl/velocity_b", r.dvl_t, r.v_ref_b[:, :2], "m/s", ("vx", "vy"))
    trace.add("dvl/speed_mps", r.dvl_t, np.hypot(r.v_ref_b[:, 0], r.v_ref_b[:, 1]), "m/s")
    trace.add("dvl/innovation", s.dvl_t_ns, s.dvl_innovation, "m/s", ("vx", "vy"))
    trace.add("dvl/innovation_sd", s.dvl_t_ns, np.sqrt(np.stack([s.dvl_S[:, 0, 0], s.dvl_S[:, 1, 1]], axis=1)), "m/s",
              ("vx", "vy"), role="sd", of="dvl/innovation")
    trace.add("dvl/used", s.dvl_t_ns, s.dvl_used.astype(float), "")


def _summary(r: State) -> dict:
    fit, tc = r.fit, r.temp_change
    return {
        "initial_bias_deg_s": r.bias0 / DEG,
        "initial_direction_deg": r.direction0 / DEG,
        "initial_heading_deg": r.heading0 / DEG,
        "initial_drift_deg": r.drift0 / DEG,
        "slip": bool(r.use_slip),
        "slip_gain_s": r.slip_gain,
        "slip_full_rate_deg_s": None if r.full_rate is None else r.full_rate / DEG,
        "drift_model": r.cfg["drift"],
        "ship_model_applied": bool(r.ship_applied),
        "ship_model_leg_rms_m": None if fit is None else fit["model_rms_m"],
        "no_slip_leg_rms_m": None if fit is None else fit["no_slip_rms_m"],
        "dvl_drift_leg_rms_m": None if fit is None else fit["dvl_rms_m"],
        "dzupt_updates": len(r.h.windows_end_ns),
        "dvl_rejected": int(np.sum(~r.s.dvl_used)),
        "temperature_reference_c": r.temp_ref,
        "temperature_max_change_c": float(np.nanmax(np.abs(tc))) if np.isfinite(tc).any() else None,
    }


def _gnss_velocity_at_reference(trial, gvel, imu_t, omega_b, cfg):
    """Course and speed over ground of the reference point from the GNSS velocity at the antenna.

    The antenna on a mast sways with the roll: 1.3 deg/s of roll rate at 9 m
    is 0.2 m/s sideways, 2-3 deg of course at 9 kn, more than the 1 deg gate.
    So the lever-arm velocity is removed, ``v_imu_n = v_ant_n - C_nb (omega_b x r)``,
    with the gyro rate of the moment and ``C_nb`` from the course itself (a
    level ship; the heading-course difference of a degree changes a 0.2 m/s
    correction by 4 mm/s).
    """
    v_n = np.asarray(gvel["v_n"], dtype=float)[:, :2].copy()
    course = np.asarray(gvel["course_rad"], dtype=float)
    speed = np.asarray(gvel["speed_mps"], dtype=float)
    bad = ~np.all(np.isfinite(v_n), axis=1)
    if bad.any():  # a receiver that sends only speed and course
        v_n[bad] = np.column_stack([speed[bad] * np.cos(course[bad]), speed[bad] * np.sin(course[bad])])
    r_ant = device_mounting(trial, cfg["gnss_device"]).lever_arm_b
    if np.any(r_ant):
        w = rate_at(imu_t, omega_b, gvel.t_ns, window_ns=20_000_000)
        wxr = np.cross(w, r_ant)
        psi = np.arctan2(v_n[:, 1], v_n[:, 0])
        c, s_ = np.cos(psi), np.sin(psi)
        v_n = v_n - np.column_stack([c * wxr[:, 0] - s_ * wxr[:, 1], s_ * wxr[:, 0] + c * wxr[:, 1]])
    return np.arctan2(v_n[:, 1], v_n[:, 0]), np.hypot(v_n[:, 0], v_n[:, 1])


@njit(cache=True)
def _add_gravity(a_xy, roll_pitch, g):
    """a_b = f_b + g_b with g_b = g [-sin(pitch), sin(roll) cos(pitch), ...] (Groves Eq. 5.xx), x and y, in place."""
    for k in range(a_xy.shape[0]):
        r, p = roll_pitch[k, 0], roll_pitch[k, 1]
        a_xy[k, 0] -= g * np.sin(p)
        a_xy[k, 1] += g * np.sin(r) * np.cos(p)


def _choose_ship_model(trace, fit, use_slip, mode, outage_start_ns, cfg) -> tuple[bool, bool]:
    """(slip used, ship model used) after the GNSS leg's verdict (:func:`_ship_model_fit`), said in the events.

    ``drift="model"`` keeps both as asked (the paper's literal method);
    ``"auto"`` keeps the slip model only when it fits the leg better than no
    slip, and the ship model (crab or current, with the slip if kept) only
    when it fits better than the DVL's own drift angle.
    """
    if fit is None:
        trace.event(outage_start_ns, "ship-model", "the GNSS leg is too short to check the ship drift model on "
                    f"(two {cfg['ship_model_window_s']:g} s windows): used as configured", "warning")
        return use_slip, True
    forced = cfg["drift"] == "model"
    w = f"{cfg['ship_model_window_s']:g} s"
    if use_slip and not fit["slip_fits"]:
        text = (f"slip model does not fit the GNSS leg ({fit['model_rms_m']:.1f} m RMS error over {w} windows with "
                f"it, {fit['no_slip_rms_m']:.1f} m without)")
        trace.event(outage_start_ns, "slip", text + (": kept (drift=model)" if forced else ": slip correction off"),
                    "warning")
        use_slip = forced
    best = fit["model_rms_m"] if use_slip or fit["no_slip_rms_m"] is None else fit["no_slip_rms_m"]
    said = (f"ship drift model ({'slip, ' if use_slip else ''}{'current vector' if mode == 1 else 'crab angle'}) "
            f"on the GNSS leg: {best:.1f} m RMS error over {w} windows against {fit['dvl_rms_m']:.1f} m with the "
            "DVL's own drift angle")
    if best <= fit["dvl_rms_m"]:
        trace.event(outage_start_ns, "ship-model", said + ": used")
        return use_slip, True
    if forced:
        trace.event(outage_start_ns, "ship-model", said + ": kept (drift=model)", "warning")
        return use_slip, True
    trace.event(outage_start_ns, "ship-model", said + ": the data do not support it, dead reckoning with the gyro "
                "heading and the DVL's drift angle instead", "warning")
    return False, False


def _leg_heading(r: State, t_ns: np.ndarray) -> np.ndarray:
    """Heading at times ``t_ns`` before the outage: the aligned heading less the gyro's turn since then, rad."""
    imu_t, wz, bias_pre, i0, heading0 = r.imu_t, r.wz, r.bias_imu_pre, r.i0, r.heading0
    outage_start_ns = int(imu_t[i0])
    tt = imu_t[:i0]
    dt = np.diff(tt, append=outage_start_ns) * 1e-9
    turned = np.cumsum(((wz[:i0] - bias_pre) * dt)[::-1])[::-1]   # angle turned from sample k to the outage
    return heading0 - np.interp(t_ns, tt, turned)


def _ship_model_fit(r: State, beta_leg: np.ndarray, mode: int) -> dict | None:
    """Does the ship's drift model explain the GNSS leg better than the DVL's own drift angle?

    On the GNSS leg the track is known. Both ways of turning the heading into
    a direction of motion are dead-reckoned over the leg at the GNSS fixes,
    with the heading carried back from the outage by the gyro: the ship model
    (``mode`` 0/1: crab, slip from the yaw rate, current) and the plain one
    (mode 2: the drift angle the DVL measures). Over every window of
    ``ship_model_window_s`` (10 s apart) each track's displacement is held
    against the GNSS fixes' (moved to the reference point); the model fits
    when its RMS displacement error is no larger. None when the leg is
    shorter than two windows. ``beta_leg`` (i0,) is the slip model's angle at
    the IMU samples before the outage (zeros without slip), rad.
    """
    cfg, gfix, imu_t, i0 = r.cfg, r.gfix, r.imu_t, r.i0
    kf_t_ns, kf_x = r.kf_t, r.kf_xs.a
    current_n = None if r.current_g is None else r.current_g.a
    drift0, slip0 = r.drift0, (r.beta_g.a[0] if len(r.beta_g) else 0.0)
    r_ant = device_mounting(r.trial, cfg["gnss_device"]).lever_arm_b
    t_out = int(imu_t[i0])
    q = np.asarray(gfix["quality"]) if "quality" in gfix else np.ones(len(gfix))
    ok = (gfix.t_ns < t_out) & (q > 0) & np.isfinite(gfix["lat_rad"]) & np.isfinite(gfix["lon_rad"])
    ok &= gfix.t_ns >= imu_t[0] + int(float(cfg["gate_window_s"]) * 1e9)   # the speed filter has settled
    t_f = gfix.t_ns[ok]
    window_s = float(cfg["ship_model_window_s"])
    if len(t_f) < 3 or (t_f[-1] - t_f[0]) * 1e-9 < 2 * window_s:
        return None
    lat, lon = np.asarray(gfix["lat_rad"], float)[ok], np.asarray(gfix["lon_rad"], float)[ok]
    p_ant = lla_to_ned(lat, lon, np.zeros(len(t_f)), lat[0], lon[0], 0.0)[:, :2]
    heading = _leg_heading(r, t_f)
    c, s_ = np.cos(heading), np.sin(heading)
    p_gnss = p_ant - np.column_stack([c * r_ant[0] - s_ * r_ant[1], s_ * r_ant[0] + c * r_ant[1]])  # level ship
    beta_f = beta_leg[np.clip(np.searchsorted(imu_t[:i0], t_f), 0, max(i0 - 1, 0))] if i0 else np.zeros(len(t_f))
    t_s = (t_f - t_f[0]) * 1e-9
    kf_t = (kf_t_ns - t_f[0]) * 1e-9
    cur = np.zeros((1, 2)) if current_n is None else current_n
    starts = np.flatnonzero(np.diff(np.floor(t_s / 10.0), prepend=-1.0) > 0)          # one window start per 10 s
    ends = np.searchsorted(t_s, t_s[starts] + window_s, "left")
    keep = ends < len(t_f)
    starts, ends = starts[keep], ends[keep]
    d_gnss = p_gnss[ends] - p_gnss[starts]
    rms = {}
    for name, m, beta in (("model", mode, beta_f), ("model_no_slip", mode, np.zeros(len(t_f))), ("dvl", 2, beta_f)):
        if name == "model_no_slip" and not np.any(beta_f):
            continue
        # the crab is the drift at the outage less the slip there (as in run)
        crab = np.full(len(t_f), drift0 - (slip0 if beta is beta_f else 0.0))
        ned = _dead_reckon(t_s, kf_t, kf_x, heading, beta, crab, m, cur)[2][:, :2]
        e = (ned[ends] - ned[starts]) - d_gnss
        rms[name] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    slip_fits = "model_no_slip" not in rms or rms["model"] <= rms["model_no_slip"]
    best = rms["model"] if slip_fits else rms["model_no_slip"]
    return {"model_rms_m": rms["model"], "no_slip_rms_m": rms.get("model_no_slip"), "dvl_rms_m": rms["dvl"],
            "slip_fits": slip_fits, "fits": best <= rms["dvl"], "windows": int(len(starts))}


@njit(cache=True)
def _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n, st, sti, speed, v_ne, ned):
    """Eq. 18-19 at the IMU rate: speed, velocity over ground (north, east) and the plane north/east.

    The speed filter's (Vx, Vy) is interpolated linearly to each IMU sample;
    V = |(Vx, Vy)| is the speed over ground. The velocity over ground is
    mode 0: V along ``heading + crab + beta`` (drift model, crab angle);
    mode 1: ``u d + c`` with d along ``heading + beta`` (the ship's way through
    the water), c the current vector (given at the speed filter's steps) and
    u >= 0 such that ``|u d + c| = V``;
    mode 2: V along ``heading + atan2(Vy, Vx)`` (the drift the DVL measures).

    Resumable over blocks of samples: ``st`` [north, east, last sample time] and ``sti`` [speed-filter step,
    samples so far] are carried in and out in place. A sample needs the speed filter's step after it
    (all steps up to the last sample at the end). The outputs are written into ``speed`` (N,),
    ``v_ne`` (N, 2), ``ned`` (N, 2) (north, east).
    """
    n = t_s.shape[0]
    j = sti[0]
    seen = sti[1]
    m = kf_t_s.shape[0]
    north = st[0]
    east = st[1]
    for k in range(n):
        t = t_s[k]
        while j + 1 < m and kf_t_s[j + 1] <= t:
            j += 1
        if j + 1 < m and kf_t_s[j + 1] > kf_t_s[j] and t >= kf_t_s[j]:
            w = (t - kf_t_s[j]) / (kf_t_s[j + 1] - kf_t_s[j])
            vx = kf_x[j, 0] + w * (kf_x[j + 1, 0] - kf_x[j, 0])
            vy = kf_x[j, 1] + w * (kf_x[j + 1, 1] - kf_x[j, 1])
        else:
            vx = kf_x[j, 0]
            vy = kf_x[j, 1]
        v = np.sqrt(vx * vx + vy * vy)
        if mode == 1:
            dn = np.cos(heading[k] + beta[k])
            de = np.sin(heading[k] + beta[k])
            cn = current_n[j, 0]       # held over the speed filter's step
            ce = current_n[j, 1]
            b = dn * cn + de * ce
            disc = b * b - (cn * cn + ce * ce) + v * v
            u = max(0.0, -b + np.sqrt(disc)) if disc > 0.0 else 0.0
            vn = u * dn + cn
            ve = u * de + ce
            v = np.sqrt(vn * vn + ve * ve)
        else:
            c = heading[k] + (np.arctan2(vy, vx) if mode == 2 else crab[k] + beta[k])
            vn = v * np.cos(c)
            ve = v * np.sin(c)
        if seen + k > 0:
            dt = t - (t_s[k - 1] if k > 0 else st[2])
            north += vn * dt                                               # Eq. 18
            east += ve * dt                                                # Eq. 19
        speed[k] = v
        v_ne[k, 0] = vn
        v_ne[k, 1] = ve
        ned[k, 0] = north
        ned[k, 1] = east
    st[0] = north
    st[1] = east
    if n:
        st[2] = t_s[n - 1]
    sti[0] = j
    sti[1] = seen + n
    return speed, v_ne, ned


@njit(cache=True)
def _dead_reckon(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n):
    """:func:`_dead_reckon_block` over all the samples at once."""
    n = t_s.shape[0]
    speed, v_ne, ned = np.empty(n), np.empty((n, 2)), np.zeros((n, 3))
    _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n, np.zeros(3), np.zeros(2, np.int64),
                       speed, v_ne, ned[:, :2])
    return speed, v_ne, ned


def _stage(stages: dict, stage: tuple, name):
    """Close the running stage's wall time into ``stages`` and start ``name``."""
    now = time.perf_counter()
    stages[stage[0]] = stages.get(stage[0], 0.0) + (now - stage[1])
    return (name, now)


def _start_position(trial, gfix, outage_start_ns, heading0, direction0, speed0, cfg):
    """Latitude, longitude, height of the reference point at the outage start."""
    if len(gfix) == 0:
        raise Method1Error("method1: no GNSS position before the outage start")
    q = np.asarray(gfix["quality"])
    good = np.flatnonzero(q > 0)
    k = int(good[-1]) if len(good) else len(gfix) - 1
    lat, lon, hgt = (float(gfix[c][k]) for c in ("lat_rad", "lon_rad", "height_m"))
    r_ant = device_mounting(trial, cfg["gnss_device"]).lever_arm_b
    c, s_ = np.cos(heading0), np.sin(heading0)
    lever_n = np.array([c * r_ant[0] - s_ * r_ant[1], s_ * r_ant[0] + c * r_ant[1], r_ant[2]])  # level ship
    dt = (outage_start_ns - int(gfix.t_ns[k])) * 1e-9
    move = np.array([speed0 * np.cos(direction0) * dt, speed0 * np.sin(direction0) * dt, 0.0])
    lat_i, lon_i, h_i = ned_to_lla(move - lever_n, lat, lon, hgt)
    return float(lat_i), float(lon_i), float(h_i)


__all__ = ["DEFAULTS", "NAME", "Method1Error", "run"]
