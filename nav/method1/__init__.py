"""Method 1 of the paper: yaw-rate gyro and DVL dead reckoning (paper section 2).

Interface (used by :mod:`nav.replay`; keep it stable)::

    run(trial: nav.dataset.Trial, outage_start_ns: int, config: dict | None = None) -> nav.trace.Trace

A state and a step (``run`` is ``init`` + one ``step`` over the outage + ``finish``)::

    state = init(config, leg, outage_start_ns)    # leg: a Trial; its rows before the outage start are used
    state, out = step(state, block)               # block: a Trial of the IMU and DVL rows after the last ones
    out, trace = finish(state)                    # the data have ended: the last outputs and the whole trace

``after(trial, start_ns, end_ns)`` cuts such a block; ``provisional(state)``
(:mod:`~nav.method1.ahead`) carries the last final output on to the
newest data stepped (the velocity held), for a live display. ``out`` is a dict of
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
as the paper does: they are applied causally to the outage. The leg is the
last ``gnss_leg_s`` (3600 s) before the outage start (0: all of it). Against the batch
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
   averaged IMU samples; gain ``complementary_gain``, 0.001 per 1/100 s,
   a 10 s time constant), whose levelling is fed the specific force
   less the ship's own acceleration (the DVL velocity change over the last
   ``levelling_accel_s``, causal), so that the speed loss in a turn does not
   tilt it, and less the x, y accelerometer bias (``levelling_bias``: the
   leg's mean of that specific force less ``omega x v``, the vehicle's mean
   trim and list read as level; else Table 1's 0.518 m/s^2 y bias reads as
   3 deg of roll, which in a turn turns the yaw rate into pitch rate and
   leaks gravity into x). The x, y gyro biases are their mean over the GNSS
   leg. ``gravity_compensation=False`` gives the bare accelerometers. The
   accelerometers' R is for the paper's 1 s step, scaled to the step
   (:mod:`nav.speed_kf`, ``accel_sd_interval_s``).
   The velocity the dead reckoning uses (``velocity``): the speed filter's
   (``"kf"``, the paper's), the DVL's own at the reference point (``"dvl"``),
   or ``"auto"`` (default), the one whose plain dead reckoning holds the
   GNSS leg's displacements better, the filter only when it is
   ``ship_model_margin`` (10 %) better (:func:`nav.method1.heading._alignment`;
   said in the ``velocity`` event and the summary).
3. Heading alignment at the outage. The GNSS "direction" is course over
   ground: it differs from the heading by the drift angle (current crab,
   sideslip). ``alignment="epochs"`` (default): each GNSS epoch of the last
   ``align_epochs_s`` gives its course less the drift angle the velocity
   measures at that moment, carried to the outage by the gyro; their circular
   mean is the heading. ``"direction"`` (the paper's): the direction filter's
   course at the outage less the drift angle ``atan2(Vy, Vx)`` (mean over the
   last ``align_window_s``); the filter lags the course by about 100 epochs
   at 1 Hz, 7 deg in an AUV's turn whose sideslip changes.
4. Heading integration at 100 Hz with DZUPT bias updates on straight legs
   (Eq. 12-14, :mod:`nav.dzupt`; ``dzupt_average="leg"``, the default, takes
   the mean over all the leg's straight minutes, ``"window"`` each 60 s
   window's own mean, Eq. 13 read literally). The heading's rate
   (``yaw_rate``): the Euler yaw rate ``(omega_y sin(roll) + omega_z cos(roll))
   / cos(pitch)`` with roll and pitch from a complementary filter on the IMU
   alone (``"euler"``, default: a pitching vehicle turns its heading with its
   y gyro too), or the body z rate (``"body_z"``, the paper's). The direction
   filter, DZUPT and the leg's calibrations all use it.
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
   (:func:`nav.method1.drift._ship_model_fit`: the leg dead-reckoned with the
   model, without its slip, and with the DVL's drift angle, each held against
   the GNSS fixes over ``ship_model_window_s`` windows, the crab read at each
   window's start and held over it as the outage holds it; a model is kept
   only when ``ship_model_margin`` (10 %) better, its parameters being fitted
   on that leg), else ``"dvl"``; said in the events and the summary
   (``drift_model_used``). Kept, the models stand in for the DVL only where
   it has no bottom lock: where it measures the velocity over ground its own
   drift angle holds the slip, the crab and the current. A leg too short to
   judge on gives ``"dvl"``.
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

The package: :mod:`~nav.method1.config` (defaults and checks), :mod:`~nav.method1.state`
(the state and its growing arrays), :mod:`~nav.method1.heading` (stages 1, 3, 4),
:mod:`~nav.method1.speed` (stage 2), :mod:`~nav.method1.drift` (stage 5 and the ship
models of 6), :mod:`~nav.method1.position` (Eq. 18-19), :mod:`~nav.method1.temperature`
(7), :mod:`~nav.method1.output` (outputs, trace, summary); this module runs them.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from nav import dzupt
from nav.dataset import Trial
from nav.earth import gravity
from nav.method1.config import DEFAULTS, NAME, Method1Error, _config  # noqa: F401 (the public names, and _config for tests)
from nav.method1.drift import _choose, _crab_windows, _current, _current_start, _slip, _slip_calibration
from nav.method1.heading import _alignment, _direction_stage, _heading, _smoothing_window, _yaw_rate
from nav.method1.output import _assemble, _outputs, _summary, _write_trace
from nav.method1.position import _dead_reckoning, _start_position
from nav.method1.ahead import provisional
from nav.method1.speed import _RATE_HALF_NS, _calibration_ready, _dvl_at_steps, _dvl_pings, _front_end, _leg_offset, _speed, _steps
from nav.method1.state import State, _SpilledTail, _Tail, _stage
from nav.method1.temperature import _temperature, _temperature_means
from nav.mounting import device_mounting
from nav.trace import Trace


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
    leg = _recent(leg, outage_start_ns, float(cfg["gnss_leg_s"]))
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
    r.yr_t0 = int(imu_t[0])
    yaw_rate = _yaw_rate(r, imu_t, omega_b, np.asarray(imu["f_ib_b"], dtype=float))
    _direction_stage(r, imu_t, omega_b, yaw_rate)
    stage = _stage(r.stages, stage, "setup")
    dvl_mount = device_mounting(leg, cfg["dvl_device"])
    r.r_dvl, r.C_bd = dvl_mount.lever_arm_b, dvl_mount.C_b_device
    dvl = leg.dvl if "dvl" in leg.streams else None
    r.has_water = dvl is not None and "water_v_d" in dvl
    if dvl is None or not len(dvl):
        trace.event(outage_start_ns, "dvl", "the trial has no DVL: speed from the accelerometers alone", "warning")
        raise Method1Error("method1: no DVL ping with bottom lock in the trial: no speed to dead-reckon with")
    r.g = float(gravity(float(gfix["lat_rad"][-1]) if len(gfix) else 0.0, 0.0))
    # the gain is per 1/100 s (0.001: a 10 s time constant), the same time constant at the step rate whatever the IMU's
    r.gain = 1.0 - (1.0 - float(cfg["complementary_gain"])) ** (100.0 / r.step_rate)
    r.lag = max(1, round(cfg["levelling_accel_s"] * r.step_rate)) if cfg["levelling_accel_s"] > 0 else 0
    r.lag_s = r.lag / r.step_rate if r.lag else 1.0
    r.smooth_w = _smoothing_window(imu_t, float(cfg["dzupt_smooth_s"]))
    total = len(leg.imu)           # run() gives the whole trial: room for all of it, each row copied once
    for g in (r.imu_t_g, r.wz_g, r.cs_omega, r.cs_f):
        g.reserve(total)
    for g in (r.speed_g, r.v_ne_g, r.ned_g, r.ned_plain_g):
        g.reserve(total - len(imu) + 1)
    _append(r, imu, dvl.between(None, outage_start_ns), yaw_rate)
    r.n_pre = len(imu_t)
    # the leg's calibrations: x, y gyro biases (steps before the outage), the slip model's scale
    _steps(r)
    pre_k = r.step_t_g.a < outage_start_ns
    r.w_level_bias = np.array([*r.w_k.a[pre_k, :2].mean(axis=0), 0.0])
    _slip_calibration(r)
    _stage(r.stages, stage, None)
    r.runtime_s += time.perf_counter() - t_start
    return r


def _recent(leg: Trial, outage_start_ns: int, leg_s: float) -> Trial:
    """``leg`` from ``leg_s`` before the outage start on (every stream; 0: the whole leg, as given).

    The calibrations are of the sensors as they are at the outage: a bias that
    wanders is better read on the last hour than as a day's mean, and the
    start's cost (live, after an alarm) stays that of an hour's leg however
    long the recording (``bench/bench_method1_start.py``).
    """
    if leg_s <= 0 or "imu" not in leg.streams or not len(leg.imu):
        return leg
    t_from = outage_start_ns - int(round(leg_s * 1e9))
    if int(leg.imu.t_ns[0]) >= t_from:
        return leg
    return dataclasses.replace(leg, streams={n: s.between(t_from, None) for n, s in leg.streams.items()})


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
        if rows is not None and len(rows) and len(seen) and int(rows.t_ns[0]) <= int(seen.view()[-1]):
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
    (:func:`~nav.method1.speed._steps`), the body rate of a ping from 50 ms
    before the earliest ping still waiting, or after the last ping seen
    (:func:`~nav.method1.speed._rate_at`); ``cs_wz``: the next trailing mean
    reads from one smoothing window before the next sample to integrate
    (:func:`~nav.method1.heading._heading`). No other stage reads them (the
    Euler yaw rate and the alignment read the raw samples, ``wz``, the steps).

    Once calibrated, the outage's results at each sample: the dead reckoning
    (:func:`~nav.method1.position._dead_reckoning`) reads the heading and the
    slip from its next sample on, :func:`~nav.method1.output._outputs` the
    results from there (the trace epochs' rows it keeps, ``out_*``), the slip
    stage the bias from its next sample and the last low-passed rate. The
    unwrapped heading (``psi_g``, which the current's pings read) is kept
    whole; of the DZUPT yaw rate (``hrate_g``) the trace epochs' rows.
    """
    n = len(r.imu_t_g)
    if not n:
        return
    keep = int(r.step_idx.view()[-1]) if len(r.step_idx) else 0
    t, imu_t = r.dvl_raw_t.a, r.imu_t
    t_next = int(t[r.dvl_pending[0]]) if r.dvl_pending else (int(t[-1]) + 1 if len(t) else None)
    if t_next is None:
        keep = 0
    else:
        keep = min(keep, int(imu_t.searchsorted(t_next - _RATE_HALF_NS, "left")) - 1)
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
        lo = int(imu_t.searchsorted(t_k - window_ns, "left")) - r.i0
    r.cs_wz.forget(max(0, min(lo - 2, len(r.cs_wz) - 1)))
    if not r.calibrated:              # the leg's verdict reads the leg's low-passed rate and the first slip
        return
    imu_keep = [keep, r.i0 + max(0, lo - 2), len(r.rate_lp_g) - 1, len(r.temp_t_g) * r.temp_m]
    if isinstance(r.wz_g, _Tail):     # (on disk too, the block replay's: state.spill_results) the raw yaw rate:
        # the heading reads it from its next sample on, the slip stage from its next (the leg's calibrations,
        # which read it from the start, are done)
        r.wz_g.forget(min(r.i0 + k0, len(r.rate_lp_g)))
    if isinstance(r.psi_g, _Tail):    # the unwrapped heading: the current's pings from the next one on
        t_dvl = r.dvl_raw_t.a
        if r.current_g is None or r.n_dvl_cur >= len(t_dvl):
            r.psi_g.forget(max(0, len(r.psi_g) - 1))
        else:
            t_next = int(np.min(t_dvl[r.n_dvl_cur:]))
            k = min(max(int(imu_t.searchsorted(t_next, "left")) - r.i0, 0), len(r.psi_g))   # among the heading's
            r.psi_g.forget(max(0, k - 1))
            imu_keep.append(r.i0 + max(0, k - 1))
    k_dr = len(r.ned_g)               # the next sample to dead-reckon and to give out
    for g in (r.heading_g, r.hrate_g, r.beta_g, r.speed_g, r.v_ne_g, r.ned_g, r.ned_plain_g):
        g.forget(k_dr)
    k_slip = len(r.rate_lp_g) - r.i0  # the next sample of the slip stage
    r.hbias_g.forget(min(k_dr, k_slip))
    r.rate_lp_g.forget(min(r.i0 + k_dr, len(r.rate_lp_g) - 1))
    _forget_steps(r, imu_keep + [r.i0 + k_dr - 1, r.i0 + len(r.psi_g) - 1])


def _forget_steps(r: State, imu_keep: list) -> None:
    """The block replay's (``state.spill_results``: the arrays are :class:`~nav.method1.state._Tail`): let go the IMU
    times before every stage's next read (``imu_keep``, and the DZUPT window open, whose start an update reads),
    and the speed filter's steps and inputs before its stages' cursors (the DVL at the steps, the levelling,
    which reads the DVL velocity ``lag`` steps back, the filter, the current, the dead reckonings' steps;
    the crab re-read, ``crab_update``, reads the steps of each DZUPT window: nothing is let go then)."""
    if not isinstance(r.imu_t_g, _Tail):
        return
    if r.dz_sti is not None and r.dz_sti[1] > 0:
        imu_keep.append(r.i0 + int(r.dz_sti[0]))
    r.imu_t_g.forget(max(0, min(min(imu_keep), len(r.imu_t_g) - 1)))
    if r.cfg["crab_update"] or r.dr_sti is None:
        return
    cursors = [len(r.v_k), len(r.a_k), len(r.kf_xs), int(r.dr_sti[0])]
    if r.current_g is not None:
        cursors.append(len(r.current_g))
    if r.mode != 2 and r.dr_plain_sti is not None:
        cursors.append(int(r.dr_plain_sti[0]))
    k = max(0, min(min(cursors) - 1 - r.lag, len(r.step_idx) - 1))
    for g in (r.step_idx, r.step_t_g, r.w_k, r.f_k, r.v_k, r.measured_k, r.a_k, r.kf_xs, r.current_g):
        if isinstance(g, _Tail):
            g.forget(min(k, len(g) - 1) if len(g) else 0)


def _release_sums(r: State) -> None:
    """After the last advance: the running sums of the data (``cs_omega``, ``cs_f``, ``cs_wz``; 56 bytes an IMU
    sample, 480 MB a day at 100 Hz) and the results at each outage sample (heading, bias, slip, low-passed rate,
    speed, velocity, position: 88 bytes a sample) are read by no stage any more, the trace taking the trace
    epochs' rows (``out_*``); let them go before the trace is built (their lengths stay, their rows are gone)."""
    for g in (r.wz_g, r.psi_g, r.step_t_g, r.kf_xs, r.current_g):   # on disk too (the block replay's): finish
        if isinstance(g, _SpilledTail):                              # reads them whole from there
            g.close()
    for g in (r.imu_t_g, r.step_idx, r.w_k, r.f_k, r.v_k, r.measured_k, r.a_k):   # (the block replay's: no stage
        if isinstance(g, _Tail):                                                     # and not the trace reads them)
            g.forget(len(g))
    for g in (r.cs_omega, r.cs_f, r.cs_wz, r.heading_g, r.hrate_g, r.hbias_g, r.beta_g, r.rate_lp_g, r.speed_g, r.v_ne_g,
              r.ned_g, r.ned_plain_g):
        g.forget(len(g))


def run(trial: Trial, outage_start_ns: int, config: dict | None = None) -> Trace:
    """Navigate ``trial`` from ``outage_start_ns`` on by Method 1 (see the module docstring): init, one step, finish."""
    state = init(config, trial, outage_start_ns)
    state, _ = step(state, after(trial, int(outage_start_ns)))
    return finish(state)[1]


_warm = False


def warm_up() -> float:
    """Load (or, on a fresh checkout, compile) the machine code: a run over a short simulated trial, once a process.

    The trial is 2.5 minutes of ``tokyo-bay-clean`` with the outage at 90 s
    (every stage runs, as in a replay; the first call of the direction filter
    costs 2 s otherwise). Returns the seconds it took, 0.0 when already done
    in this process.
    """
    global _warm
    if _warm:
        return 0.0
    t = time.perf_counter()
    import sim
    from nav.replay import blind

    trial = sim.simulate("tokyo-bay-clean", seed=1, duration_s=150.0).as_trial()
    t_out = int(trial.imu.t_ns[0]) + 90 * 10**9
    seen = blind(trial, t_out)
    state = init(None, seen, t_out)
    state, _ = step(state, after(seen, t_out))
    finish(state)
    _warm = True
    return time.perf_counter() - t


def after(trial: Trial, start_ns: int, end_ns: int | None = None) -> Trial:
    """The IMU and DVL rows of ``trial`` with start_ns <= t < end_ns: a block for :func:`step`."""
    streams = {n: trial.streams[n].between(start_ns, end_ns) for n in ("imu", "dvl") if n in trial.streams}
    return Trial(streams=streams, info=trial.info, annotations=[], config_toml=trial.config_toml, path=trial.path)


def latency_ns(state: State) -> int:
    """How far the outputs can lag the data, ns: the wait for the next DVL ping (at most ``dvl_interp_max_gap_s``)
    and its rate window, one speed-filter step, one trace epoch (the outputs are at the trace epochs)."""
    return (int(float(state.cfg["dvl_interp_max_gap_s"]) * 1e9) + _RATE_HALF_NS + int(1e9 / state.step_rate)
            + int(1e9 / float(state.cfg["trace_rate_hz"])))


def _append(r: State, imu, dvl, yaw_rate: np.ndarray | None = None) -> None:
    """Take a block's rows into the state's arrays (the z rate less the leg's bias, running sums for the steps)."""
    if imu is not None and len(imu):
        omega = np.asarray(imu["omega_ib_b"], float)
        f = np.asarray(imu["f_ib_b"], float)
        n0 = len(r.imu_t_g)
        r.imu_t_g.extend(imu.t_ns)
        r.wz_g.extend(_yaw_rate(r, imu.t_ns, omega, f) if yaw_rate is None else yaw_rate)
        _temperature_means(r, np.asarray(imu["temperature_c"], float))
        r.cs_omega.extend(omega)
        r.cs_omega.rows(n0)[:, 2] -= r.bias0       # the state's copy: the z rate less the leg's bias
        r.cs_omega.cumsum_from(n0)
        r.cs_f.extend_cumsum(f)
        if r.i0 is None:
            k = np.flatnonzero(np.asarray(imu.t_ns) >= r.outage_start_ns)
            if len(k):
                r.i0 = n0 + int(k[0])
                if isinstance(r.imu_t_g, _Tail):
                    r.imu_t_g.pin(r.i0)
    if dvl is not None and len(dvl):
        r.dvl_raw_t.extend(dvl.t_ns)
        r.dvl_raw_lock.extend(np.asarray(dvl["bottom_lock"], bool))
        r.dvl_raw_v.extend(np.asarray(dvl["v_d"], float))
        if r.has_water:
            r.dvl_raw_wv.extend(np.asarray(dvl["water_v_d"], float))
            r.dvl_raw_wlock.extend(np.asarray(dvl["water_lock"], bool))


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


__all__ = ["DEFAULTS", "NAME", "Method1Error", "State", "after", "finish", "init", "latency_ns", "provisional", "run", "step",
           "warm_up"]
