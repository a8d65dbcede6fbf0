"""Method 1 of the paper: yaw-rate gyro and DVL dead reckoning (paper section 2).

Interface (used by :mod:`nav.replay`; keep it stable)::

    run(trial: nav.dataset.Trial, outage_start_ns: int, config: dict | None = None) -> nav.trace.Trace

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
from nav.complementary import complementary_roll_pitch
from nav.dataset import Trial
from nav.dvl_mount import dvl_velocity_at_reference, rate_at
from nav.earth import gravity, lla_to_ned, ned_to_lla, wrap_pi
from nav.mounting import device_mounting
from nav.temperature import watch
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


def _decimate(n: int, rate_in: float, rate_out: float) -> np.ndarray:
    m = max(1, round(rate_in / rate_out))
    idx = np.arange(0, n, m)
    if n and idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def _step_fill(t_ns: np.ndarray, values: np.ndarray, at_ns: np.ndarray, before=np.nan) -> np.ndarray:
    """Value of a step series (held from each t_ns on) at the times at_ns."""
    i = np.searchsorted(t_ns, at_ns, "right") - 1
    out = np.where(i >= 0, values[np.clip(i, 0, len(values) - 1)] if len(values) else before, before)
    return out


@dataclass
class _Run:
    """What one run of Method 1 knows so far: the inputs, then each stage's results (filled in order by :func:`run`).

    Inputs: the config, the trial, the trace being built, the outage start
    (int ns), the IMU arrays (``imu_t`` (M,) ns, ``omega_b`` (M, 3) rad/s,
    ``wz`` its z column, ``f_b`` (M, 3) m/s^2, ``imu_rate`` Hz), ``i0`` the
    first IMU sample of the outage, ``pre_imu`` (M,) bool before it, and the
    GNSS velocity and fixes before the outage.
    """

    cfg: dict
    trial: Trial
    trace: Trace
    outage_start_ns: int
    imu_t: np.ndarray
    omega_b: np.ndarray
    wz: np.ndarray
    f_b: np.ndarray
    imu_rate: float
    i0: int
    pre_imu: np.ndarray
    gvel: object
    gfix: object
    # 1. direction filter: its result, the yaw-rate bias at the outage, and in use at each IMU sample before it
    d: direction_kf.DirectionResult | None = None
    bias0: float = 0.0
    bias_imu_pre: np.ndarray | None = None
    # 2. speed filter, and the DVL velocity at the reference point it ran on
    s: speed_kf.SpeedResult | None = None
    C_bd: np.ndarray | None = None
    dvl_t: np.ndarray | None = None
    v_ref_b: np.ndarray | None = None
    # 3. alignment, rad
    direction0: float = 0.0
    drift0: float = 0.0
    heading0: float = 0.0
    # 4. heading over the outage, and the bias in use at every IMU sample
    h: dzupt.HeadingResult | None = None
    bias_all: np.ndarray | None = None
    # 5. slip
    rate_lp: np.ndarray | None = None
    slip_gain: float = 0.0
    full_rate: float | None = None
    ship: bool = False
    use_slip: bool = False
    beta: np.ndarray | None = None
    # 6. position
    current_n: np.ndarray | None = None
    fit: dict | None = None
    ship_applied: bool = False
    crab_t: list = field(default_factory=list)
    crab_v: list = field(default_factory=list)
    speed: np.ndarray | None = None
    v_ne: np.ndarray | None = None
    ned: np.ndarray | None = None
    ned_plain: np.ndarray | None = None
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # 7. temperature: 1 s means, the reference, the change over the outage
    temp_t: np.ndarray | None = None
    temp_1s: np.ndarray | None = None
    temp_ref: float | None = None
    temp_change: np.ndarray | None = None

    @property
    def t_out(self) -> np.ndarray:
        return self.imu_t[self.i0:]


def run(trial: Trial, outage_start_ns: int, config: dict | None = None) -> Trace:
    """Navigate ``trial`` from ``outage_start_ns`` on by Method 1; see the module docstring."""
    cfg = _config(config)
    t_start = time.perf_counter()
    stages: dict[str, float] = {}
    stage = ("setup", time.perf_counter())
    r = _inputs(trial, int(outage_start_ns), cfg)
    for name, fn in (("direction_kf", _direction_stage), ("speed_kf", _speed_stage), ("alignment", _alignment),
                     ("heading", _heading_stage), ("slip", _slip_stage), ("position", _position_stage),
                     ("temperature", _temperature_stage)):
        stage = _stage(stages, stage, name)
        fn(r)
    runtime = time.perf_counter() - t_start
    stage = _stage(stages, stage, 'trace')
    _write_trace(r)
    _stage(stages, stage, None)
    r.trace.summary.update({"runtime_s": runtime, "stage_times_s": stages, **_summary(r)})
    return r.trace


def _inputs(trial: Trial, outage_start_ns: int, cfg: dict) -> _Run:
    imu, gvel, gfix = trial.imu, trial.gnss_vel, trial.gnss_fix
    if len(imu) < 2:
        raise Method1Error("method1: the trial has no IMU data")
    gvel = gvel.between(None, outage_start_ns)
    gfix = gfix.between(None, outage_start_ns)
    if len(gvel) < 2:
        raise Method1Error("method1: no GNSS velocity before the outage start: nothing to align on")
    imu_t = imu.t_ns
    if outage_start_ns > imu_t[-1] or outage_start_ns <= imu_t[0]:
        raise Method1Error("method1: the outage start is outside the IMU data")
    omega_b = np.asarray(imu["omega_ib_b"], dtype=float)
    imu_rate = 1e9 * (len(imu_t) - 1) / float(imu_t[-1] - imu_t[0])   # mean rate (a median would sort 400k intervals)
    trace = Trace(NAME)
    trace.event(outage_start_ns, "outage-start", "GNSS outage starts: Method 1 dead reckoning from here")
    return _Run(cfg=cfg, trial=trial, trace=trace, outage_start_ns=outage_start_ns, imu_t=imu_t, omega_b=omega_b,
                wz=omega_b[:, 2], f_b=np.asarray(imu["f_ib_b"], dtype=float), imu_rate=imu_rate,
                i0=int(np.searchsorted(imu_t, outage_start_ns, "left")), pre_imu=imu_t < outage_start_ns,
                gvel=gvel, gfix=gfix)


def _direction_stage(r: _Run) -> None:
    """1. The direction filter on the GNSS leg (Eq. 1-11) and the yaw-rate bias at the outage."""
    cfg, trace, outage_start_ns, imu_t, pre_imu = r.cfg, r.trace, r.outage_start_ns, r.imu_t, r.pre_imu
    course, speed_g = _gnss_velocity_at_reference(r.trial, r.gvel, imu_t, r.omega_b, cfg)
    init_bias = cfg["initial_bias_rad_s"]
    d = direction_kf.run_direction_kf(r.gvel.t_ns, course, speed_g, imu_t[pre_imu], r.wz[pre_imu], cfg,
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
    r.bias_imu_pre = _step_fill(d.t_ns, bias_pre, imu_t[pre_imu], before=bias_pre[0])


def _speed_stage(r: _Run) -> None:
    """2. The speed filter over the whole trial (Eq. 16-17) on the DVL at the reference point and the accelerometers."""
    cfg, trace, outage_start_ns, imu_t, dvl = r.cfg, r.trace, r.outage_start_ns, r.imu_t, r.trial.dvl
    dvl_mount = device_mounting(r.trial, cfg["dvl_device"])
    r_dvl, C_bd = dvl_mount.lever_arm_b, dvl_mount.C_b_device
    omega_corr = r.omega_b.copy()
    omega_corr[:, 2] = r.wz - r.bias0
    if len(dvl):
        lock = np.asarray(dvl["bottom_lock"], dtype=bool)
        v_d = np.asarray(dvl["v_d"], dtype=float)
        ok = lock & np.all(np.isfinite(v_d), axis=1)
        dvl_t = dvl.t_ns[ok]
        v_ref_b = dvl_velocity_at_reference(v_d[ok], rate_at(imu_t, omega_corr, dvl_t), C_bd, r_dvl)
        _lock_events(trace, dvl.t_ns, lock)
    else:
        dvl_t, v_ref_b = np.zeros(0, np.int64), np.zeros((0, 3))
        trace.event(outage_start_ns, "dvl", "the trial has no DVL: speed from the accelerometers alone", "warning")
    if len(dvl_t) == 0:
        raise Method1Error("method1: no DVL ping with bottom lock in the trial: no speed to dead-reckon with")
    # accelerometer: x, y acceleration (specific force plus gravity through the roll and pitch of
    # the IMU's own complementary filter), less its mean over the GNSS leg, with the rotating-frame
    # terms. All of it at the speed filter's steps (10 Hz): the IMU samples are averaged over each
    # step first (0.1 s of roll moves gravity's share by less than 1 mm/s^2)
    steps = speed_kf.step_grid(imu_t, float(cfg["speed_kf_rate_hz"]))
    t_k = imu_t[steps]
    w_k = speed_kf.step_means(steps, omega_corr)
    v_k = np.zeros((len(t_k), 3))
    v_k[:, 0] = np.interp(t_k, dvl_t, v_ref_b[:, 0])
    v_k[:, 1] = np.interp(t_k, dvl_t, v_ref_b[:, 1])
    pre_k = t_k < outage_start_ns
    a_k = _step_accelerations(r, steps, t_k, w_k, v_k, pre_k)
    a_obs_pre = a_k[pre_k]
    if cfg["accel_rotation_terms"]:
        a_obs_pre = a_obs_pre + np.column_stack([w_k[pre_k, 2] * v_k[pre_k, 1], -w_k[pre_k, 2] * v_k[pre_k, 0]])
    acc_offset = a_obs_pre.mean(axis=0) if pre_k.any() else np.zeros(2)
    r.s = speed_kf.run_speed_kf_steps(t_k, a_k - acc_offset, w_k[:, 2], dvl_t, v_ref_b[:, :2], cfg)
    r.C_bd, r.dvl_t, r.v_ref_b = C_bd, dvl_t, v_ref_b


def _step_accelerations(r: _Run, steps, t_k, w_k, v_k, pre_k) -> np.ndarray:
    """x, y acceleration at the speed filter's steps: the specific force, with gravity taken out (if configured)."""
    cfg, imu_t = r.cfg, r.imu_t
    per_step = max(1, round(len(imu_t) / len(steps)))
    step_rate = 1e9 * (len(t_k) - 1) / float(t_k[-1] - t_k[0]) if len(t_k) > 1 else float(cfg["speed_kf_rate_hz"])
    f_k = speed_kf.step_means(steps, r.f_b)
    a_k = np.ascontiguousarray(f_k[:, :2])
    if cfg["gravity_compensation"]:
        # x, y gyro bias: the mean roll and pitch rate over the GNSS leg is nil
        w_level = w_k - np.array([*w_k[pre_k, :2].mean(axis=0), 0.0])
        # levelling sees gravity only once the ship's own acceleration (the DVL's velocity change over
        # the last levelling_accel_s, causal) is taken out of the specific force
        lag = max(1, round(cfg["levelling_accel_s"] * step_rate)) if cfg["levelling_accel_s"] > 0 else 0
        f_level = _levelling_force(f_k, v_k, lag, lag / step_rate if lag else 1.0)
        gain = 1.0 - (1.0 - float(cfg["complementary_gain"])) ** per_step   # the same time constant at the step rate
        roll_pitch = complementary_roll_pitch((t_k - t_k[0]) * 1e-9, w_level, f_level, gain=gain, v_b=v_k,
                                              n_level=max(1, round(step_rate)))
        g = float(gravity(float(r.gfix["lat_rad"][-1]) if len(r.gfix) else 0.0, 0.0))
        _add_gravity(a_k, roll_pitch, g)
    return a_k


def _alignment(r: _Run) -> None:
    """3. Heading at the outage: the direction carried to the outage by the gyro, less the DVL's drift angle."""
    d, s, imu_t, i0, outage_start_ns = r.d, r.s, r.imu_t, r.i0, r.outage_start_ns
    last_dir = int(np.flatnonzero(np.isfinite(d.x[:, 0]))[-1])
    j_dir = int(np.searchsorted(imu_t, int(d.t_ns[last_dir]), "right"))
    dt_imu = np.diff(imu_t, prepend=imu_t[0]) * 1e-9
    r.direction0 = float(wrap_pi(d.x[last_dir, 0] + np.sum((r.wz[j_dir:i0 + 1] - r.bias0) * dt_imu[j_dir:i0 + 1])))
    win = (s.t_ns <= outage_start_ns) & (s.t_ns > outage_start_ns - int(r.cfg["align_window_s"] * 1e9))
    if not win.any():
        win = s.t_ns <= outage_start_ns
    drift_samples = np.arctan2(s.x[win, 1], s.x[win, 0])
    r.drift0 = float(np.arctan2(np.mean(np.sin(drift_samples)), np.mean(np.cos(drift_samples))))
    r.heading0 = float(wrap_pi(r.direction0 - r.drift0))


def _heading_stage(r: _Run) -> None:
    """4. Heading integration with DZUPT over the outage (Eq. 12-14)."""
    h = dzupt.integrate_heading(r.t_out, r.wz[r.i0:], r.heading0, r.bias0, r.cfg)
    r.h, r.bias_all = h, np.concatenate([r.bias_imu_pre, h.bias_rad_s])
    for ws, we, b_new, b_old in zip(h.windows_start_ns, h.windows_end_ns, h.windows_bias_rad_s, h.windows_prev_bias_rad_s):
        r.trace.event(int(we), "dzupt", f"DZUPT: straight {1e-9 * (we - ws):.0f} s, yaw-rate bias "
                      f"{b_old / DEG:+.4f} -> {b_new / DEG:+.4f} deg/s")


def _slip_stage(r: _Run) -> None:
    """5. The slip angle from the low-passed yaw rate, scaled on the turns of the GNSS leg."""
    cfg, imu_t, pre_imu, wz = r.cfg, r.imu_t, r.pre_imu, r.wz
    t_all_s = (imu_t - imu_t[0]) * 1e-9
    r.rate_lp = slip.lowpass(t_all_s, wz - r.bias_all, float(cfg["slip_lag_s"]))
    r.ship = cfg["drift"] in ("auto", "model")          # the ship's drift model (slip, crab, current) is asked for
    r.use_slip = bool(cfg["slip"]) and r.ship
    if r.use_slip:
        if cfg["slip_full_rate_deg_s"] is not None:
            r.full_rate = float(cfg["slip_full_rate_deg_s"]) * DEG
        else:
            rate_2s = direction_kf.trailing_mean(t_all_s[pre_imu], (wz - r.bias_all)[pre_imu], 2.0)
            r.full_rate = slip.calibrate_full_rate(t_all_s[pre_imu], rate_2s, float(cfg["slip_min_turn_deg"]))
        if r.full_rate is None or r.full_rate <= 0:
            r.trace.event(r.outage_start_ns, "slip", "no turn of 90 deg or more before the outage to scale the slip "
                          "model on, and no slip_full_rate_deg_s in the config: slip correction off", "warning")
            r.use_slip = False
        else:
            r.slip_gain = slip.gain_for_half_turn(r.full_rate, float(cfg["slip_max_deg"]) * DEG, float(cfg["slip_lag_s"]))
    r.beta = (slip.slip_angle(r.rate_lp[r.i0:], r.slip_gain, float(cfg["slip_sign"])) if r.use_slip
              else np.zeros(len(r.t_out)))


def _position_stage(r: _Run) -> None:
    """6. Position by Eq. 18-19 in the local plane, with the ship model where the GNSS leg supports it."""
    cfg, s, h, i0, t_out, outage_start_ns = r.cfg, r.s, r.h, r.i0, r.t_out, r.outage_start_ns
    r.current_n = _current_or_none(r) if r.ship and cfg["current"] == "vector" else None
    mode = 2 if not r.ship else (1 if r.current_n is not None else 0)
    if r.ship:
        beta_leg = slip.slip_angle(r.rate_lp[:i0], r.slip_gain, float(cfg["slip_sign"])) if r.use_slip else np.zeros(i0)
        r.fit = _ship_model_fit(r, beta_leg, mode)
        r.use_slip, r.ship_applied = _choose_ship_model(r.trace, r.fit, r.use_slip, mode, outage_start_ns, cfg)
        if not r.use_slip:
            r.beta = np.zeros(len(t_out))
        if not r.ship_applied:
            mode = 2
    crab0 = r.drift0 - (r.beta[0] if len(r.beta) else 0.0)
    crab, r.crab_t, r.crab_v = _crab(crab0, t_out, h, s, r.ship_applied and cfg["crab_update"], outage_start_ns)
    t_s, kf_t_s = (t_out - t_out[0]) * 1e-9, (s.t_ns - t_out[0]) * 1e-9
    r.speed, r.v_ne, r.ned = _dead_reckon(t_s, kf_t_s, s.x, h.heading_rad, r.beta, crab, mode,
                                          np.zeros((1, 2)) if r.current_n is None else r.current_n)
    r.origin = _start_position(r.trial, r.gfix, outage_start_ns, r.heading0, r.direction0, r.speed[0], cfg)
    # the plain baseline: the same heading, the DVL's own drift angle (no ship model), for the summary
    r.ned_plain = r.ned if mode == 2 else _dead_reckon(t_s, kf_t_s, s.x, h.heading_rad, r.beta, crab, 2,
                                                       np.zeros((1, 2)))[2]


def _temperature_stage(r: _Run) -> None:
    """7. The IMU temperature, watched on 1 s means."""
    imu_t = r.imu_t
    m_s = max(1, round(r.imu_rate))              # the watch works on 1 s means
    nb = len(imu_t) // m_s
    r.temp_t = imu_t[: nb * m_s: m_s] + (imu_t[m_s - 1] - imu_t[0]) // 2 if nb else imu_t[:0]
    r.temp_1s = np.asarray(r.trial.imu["temperature_c"], float)[: nb * m_s].reshape(nb, m_s).mean(axis=1)
    r.temp_ref, r.temp_change, temp_events = watch(r.temp_t, r.temp_1s, r.outage_start_ns,
                                                   float(r.cfg["temperature_range_c"]))
    for ev in temp_events:
        r.trace.event(*ev)


def _write_trace(r: _Run) -> None:
    """Every intermediate into the trace (module docstring), the solution at ``trace_rate_hz``."""
    trace, d, s, h, t_out = r.trace, r.d, r.s, r.h, r.t_out
    sel = _decimate(len(t_out), r.imu_rate, float(r.cfg["trace_rate_hz"]))
    ts = t_out[sel]
    lat, lon, _ = ned_to_lla(r.ned[sel], *r.origin)   # only at the trace epochs
    trace.add("solution/lat_rad", ts, lat, "rad")
    trace.add("solution/lon_rad", ts, lon, "rad")
    trace.add("solution/heading_rad", ts, h.heading_rad[sel], "rad")
    trace.add("solution/course_rad", ts, np.arctan2(r.v_ne[sel, 1], r.v_ne[sel, 0]), "rad")
    trace.add("solution/speed_mps", ts, r.speed[sel], "m/s")
    trace.add("position/ned_m", ts, r.ned[sel, :2], "m", ("north", "east"))
    lat_b, lon_b, _ = ned_to_lla(r.ned_plain[sel], *r.origin)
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


def _write_speed_trace(r: _Run) -> None:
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


def _summary(r: _Run) -> dict:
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
def _levelling_force(f_b, v_b, lag, lag_s):
    """f_b less the ship's own x, y acceleration, (v_b[k] - v_b[k - lag]) / lag_s (lag 0: f_b as is)."""
    out = f_b.copy()
    if lag == 0:
        return out
    for k in range(f_b.shape[0]):
        j = k - lag if k >= lag else 0
        out[k, 0] -= (v_b[k, 0] - v_b[j, 0]) / lag_s
        out[k, 1] -= (v_b[k, 1] - v_b[j, 1]) / lag_s
    return out


@njit(cache=True)
def _add_gravity(a_xy, roll_pitch, g):
    """a_b = f_b + g_b with g_b = g [-sin(pitch), sin(roll) cos(pitch), ...] (Groves Eq. 5.xx), x and y, in place."""
    for k in range(a_xy.shape[0]):
        r, p = roll_pitch[k, 0], roll_pitch[k, 1]
        a_xy[k, 0] -= g * np.sin(p)
        a_xy[k, 1] += g * np.sin(r) * np.cos(p)


def _current(r: _Run):
    """Sea current (set and drift) in n at the speed filter's steps, (K, 2) m/s, from the DVL; None without water track.

    Bottom track is the DVL's velocity over ground, water track its velocity
    through the water: their difference is the current, in d (the lever arm,
    the ship's rotation and its sideslip all cancel). Each ping's difference is
    rotated to n with the heading of the moment (before the outage the gyro
    integrated back from the aligned heading, after it Method 1's own heading)
    and averaged over the trailing ``current_window_s`` (causal).
    ``current_track`` False holds the value at the outage start; True keeps
    averaging during the outage (the DVL is still there: only GNSS is lost).
    """
    dvl, C_bd, t_out, heading_out, at_ns = r.trial.dvl, r.C_bd, r.t_out, r.h.heading_unwrapped_rad, r.s.t_ns
    window_s, track = float(r.cfg["current_window_s"]), bool(r.cfg["current_track"])
    if not len(dvl) or "water_v_d" not in dvl:
        return None
    outage_start_ns = int(t_out[0])
    t = dvl.t_ns
    ok = (np.asarray(dvl["bottom_lock"], bool) & np.asarray(dvl["water_lock"], bool)
          & np.all(np.isfinite(dvl["v_d"]), axis=1) & np.all(np.isfinite(dvl["water_v_d"]), axis=1)
          & (t >= outage_start_ns - int(window_s * 1e9)))
    if not track:
        ok &= t < outage_start_ns
    if (ok & (t < outage_start_ns)).sum() < 10:
        return None
    t = t[ok]
    c_b = (np.asarray(dvl["v_d"], float)[ok] - np.asarray(dvl["water_v_d"], float)[ok]) @ C_bd.T
    # heading at each ping
    psi = np.where(t < outage_start_ns, _leg_heading(r, t),
                   np.interp(t, t_out, heading_out))
    c, s = np.cos(psi), np.sin(psi)
    c_n = np.column_stack([c * c_b[:, 0] - s * c_b[:, 1], s * c_b[:, 0] + c * c_b[:, 1]])
    # trailing mean at each ping, then held until the next ping
    cs = np.concatenate([np.zeros((1, 2)), np.cumsum(c_n, axis=0)])
    lo = np.searchsorted(t, t - int(window_s * 1e9), "right")
    idx = np.arange(1, len(t) + 1)
    mean = (cs[idx] - cs[lo]) / (idx - lo)[:, None]
    j = np.searchsorted(t, at_ns, "right") - 1
    return np.ascontiguousarray(mean[np.clip(j, 0, len(t) - 1)])


def _current_or_none(r: _Run):
    """The sea current from the DVL's water track (:func:`_current`), said in the events; None without water track."""
    trace, s, outage_start_ns = r.trace, r.s, r.outage_start_ns
    current_n = _current(r)
    if current_n is None:
        trace.event(outage_start_ns, "current", "no DVL water track before the outage: the current is taken as "
                    "the crab angle at the outage instead of a vector", "warning")
    else:
        c0 = current_n[min(int(np.searchsorted(s.t_ns, outage_start_ns)), len(s.t_ns) - 1)]
        trace.event(outage_start_ns, "current", f"current from DVL bottom minus water track at the outage: "
                    f"{np.hypot(*c0):.2f} m/s toward {np.degrees(np.arctan2(c0[1], c0[0])) % 360:.0f} deg")
    return current_n


def _crab(crab0, t_out, h, s, update, outage_start_ns):
    """The crab angle over the outage: ``crab0``, re-read from the DVL on each DZUPT straight window if ``update``."""
    crab = np.full(len(t_out), crab0)
    crab_t, crab_v = [outage_start_ns], [crab0]
    if update:
        # on each DZUPT straight window the slip model is nil: the drift the DVL measures there is the crab
        for ws, we in zip(h.windows_start_ns, h.windows_end_ns):
            k = (s.t_ns >= ws) & (s.t_ns <= we)
            if k.sum() < 10:
                continue
            a = np.arctan2(s.x[k, 1], s.x[k, 0])
            c = float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a))))
            crab[np.searchsorted(t_out, we):] = c
            crab_t.append(int(we))
            crab_v.append(c)
    return crab, crab_t, crab_v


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


def _leg_heading(r: _Run, t_ns: np.ndarray) -> np.ndarray:
    """Heading at times ``t_ns`` before the outage: the aligned heading less the gyro's turn since then, rad."""
    imu_t, wz, bias_pre, i0, heading0 = r.imu_t, r.wz, r.bias_imu_pre, r.i0, r.heading0
    outage_start_ns = int(imu_t[i0])
    tt = imu_t[:i0]
    dt = np.diff(tt, append=outage_start_ns) * 1e-9
    turned = np.cumsum(((wz[:i0] - bias_pre) * dt)[::-1])[::-1]   # angle turned from sample k to the outage
    return heading0 - np.interp(t_ns, tt, turned)


def _ship_model_fit(r: _Run, beta_leg: np.ndarray, mode: int) -> dict | None:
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
    cfg, gfix, imu_t, i0, s, current_n = r.cfg, r.gfix, r.imu_t, r.i0, r.s, r.current_n
    drift0, slip0 = r.drift0, (r.beta[0] if len(r.beta) else 0.0)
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
    kf_t = (s.t_ns - t_f[0]) * 1e-9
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
        ned = _dead_reckon(t_s, kf_t, s.x, heading, beta, crab, m, cur)[2][:, :2]
        e = (ned[ends] - ned[starts]) - d_gnss
        rms[name] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    slip_fits = "model_no_slip" not in rms or rms["model"] <= rms["model_no_slip"]
    best = rms["model"] if slip_fits else rms["model_no_slip"]
    return {"model_rms_m": rms["model"], "no_slip_rms_m": rms.get("model_no_slip"), "dvl_rms_m": rms["dvl"],
            "slip_fits": slip_fits, "fits": best <= rms["dvl"], "windows": int(len(starts))}


@njit(cache=True)
def _dead_reckon(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n):
    """Eq. 18-19 at the IMU rate: speed, velocity over ground (north, east) and the plane north/east.

    The speed filter's (Vx, Vy) is interpolated linearly to each IMU sample;
    V = |(Vx, Vy)| is the speed over ground. The velocity over ground is
    mode 0: V along ``heading + crab + beta`` (drift model, crab angle);
    mode 1: ``u d + c`` with d along ``heading + beta`` (the ship's way through
    the water), c the current vector (given at the speed filter's steps) and
    u >= 0 such that ``|u d + c| = V``;
    mode 2: V along ``heading + atan2(Vy, Vx)`` (the drift the DVL measures).
    """
    n = t_s.shape[0]
    speed = np.empty(n)
    v_ne = np.empty((n, 2))
    ned = np.zeros((n, 3))
    j = 0
    m = kf_t_s.shape[0]
    north = 0.0
    east = 0.0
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
        if k > 0:
            dt = t - t_s[k - 1]
            north += vn * dt                                               # Eq. 18
            east += ve * dt                                                # Eq. 19
        speed[k] = v
        v_ne[k, 0] = vn
        v_ne[k, 1] = ve
        ned[k, 0] = north
        ned[k, 1] = east
    return speed, v_ne, ned


def _stage(stages: dict, stage: tuple, name):
    """Close the running stage's wall time into ``stages`` and start ``name``."""
    now = time.perf_counter()
    stages[stage[0]] = stages.get(stage[0], 0.0) + (now - stage[1])
    return (name, now)


def _lock_events(trace: Trace, t_ns: np.ndarray, lock: np.ndarray) -> None:
    if len(lock) == 0:
        return
    changes = np.flatnonzero(np.diff(lock.astype(np.int8))) + 1
    if not lock[0]:
        trace.event(int(t_ns[0]), "bottom-lock-lost", "DVL has no bottom lock", "warning")
    for i in changes:
        if lock[i]:
            trace.event(int(t_ns[i]), "bottom-lock-regained", "DVL bottom lock regained")
        else:
            trace.event(int(t_ns[i]), "bottom-lock-lost", "DVL bottom lock lost: speed filter coasting on the accelerometers", "warning")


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
