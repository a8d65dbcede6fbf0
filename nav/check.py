"""Check a dataset's frames, units, timing and mounting before trusting it.

Interface::

    check(trial) -> Report          # Report.findings: list of Finding; Report.summary: dict
    Report.calibration() -> dict    # what ``seatrial check --apply`` stores; nav.calibration.apply honours it

What a navigation engineer checks by hand, over loaded arrays (pure
analysis, like :mod:`nav.evaluate`). The IMU is the time base and the
reference attitude and velocity (the truth of a simulation or a
post-processed INS; else the heading / attitude streams and GNSS) the frame
base. In order, each step working on the trial as corrected by the steps
before it:

1. time units: a stream whose span is a power of 1000 off the IMU's
   (milliseconds given as seconds);
2. angle units: a heading or yaw beyond 2 pi (degrees given as radians);
3. the reference's clock against the IMU, roughly: the lag of the best
   |correlation| of its yaw increments with the integrated gyro z (blind to
   the gyro's sign, scale and unit);
4. each gyro axis's sign, scale and unit against the body rates the
   reference attitude implies (Euler-angle rates to omega_nb_b), over the
   reference intervals (reduced-major-axis slope);
5. gravity's axis and magnitude (mean specific force), and each horizontal
   accelerometer axis's sign and scale against ``C_bn (a_n - g_n)`` from the
   reference attitude and velocity (GNSS velocity when there is no truth);
6. the reference's clock finely, with the corrected gyro: its yaw increments
   against the integrated Euler yaw rate, by least squares over the lag
   (coarse grid, then fine), and in four windows so that a clock that runs
   at another rate shows as a trend;
7. the DVL's clock against the body velocity the reference and the IMU
   predict (``C_bn v_n - omega x r``, lever arm from the mounting);
8. GNSS velocity's clock against the reference velocity (else the DVL
   rotated into n), moved from the antenna to the IMU;
9. DVL yaw misalignment and scale against GNSS (or the reference) on the
   GNSS leg: the complex ratio of the horizontal velocities;
10. the GNSS lever arm (the reference's, when the GNSS leg is the reference)
   from the data: ``C_bn v_ref_n - v_dvl_b = omega x dr`` over the DVL pings,
   least squares with the DVL's scale, misalignment and a bias as nuisance,
   its covariance, and a chi-square test of ``dr = 0`` (:func:`_lever_arm`);
11. the truth's own uncertainty: how far its time tags wander about its
   clock (windows of 20 s), and how far its position drifts from its own
   integrated velocity (windows of 100 s); stored by ``--apply`` for the
   evaluation (NEES) to allow for;
12. rates, jitter and gaps of every stream; lever-arm plausibility; the IMU's
    grade from its white noise (summary, not a finding).

A finding is data: ``stream``, ``kind``, ``value``, ``unit``,
``confidence`` (0..1), ``evidence`` (one sentence with the figures), and,
when ``--apply`` can correct it, a ``correction`` (the calibration entry).
A clean trial gives no finding: every threshold is both an absolute
tolerance and a multiple of the estimate's own standard error.

Time-offset sign: ``time_offset`` is how late a stream's stamps are against
the IMU's clock (s): a DVL whose pings are stamped 0.5 s after their time of
validity has +0.5; the correction subtracts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nav.dataset import Trial
from nav.mounting import device_mounting
from nav.rotations import euler_zyx_to_dcm as euler_zyx_dcm

DEG = math.pi / 180.0
G0 = 9.80665

#: thresholds (absolute tolerance, multiple of the standard error)
SIGN_MIN_CORR = 0.5               # |correlation| needed to judge an axis's sign
SCALE_TOL = 0.05                  # a gyro/accel scale within 5 % of 1 is not a finding
SCALE_MIN_CORR = 0.99             # ... and a scale is only judged on a tight fit (|r| over this)
TIME_TOL_S = 0.1                  # a clock offset under 0.1 s is not a finding
DVL_TIME_TOL_S = 0.2              # for the DVL's clock: its estimate scatters ~0.07 s between seeds of a 300 s trial
TIME_SIGMAS = 4.0
DRIFT_TOL_S = 0.15                # a clock drift that moves the offset by less over the trial is not a finding
DVL_DRIFT_TOL_S = 0.5             # for the DVL's: its window offsets scatter ~0.1 s (a clean 70 min trial: 0.18 s)
MISALIGN_TOL_DEG = 0.5
DVL_SCALE_TOL = 0.015
LEVER_TOL_M = 0.2                 # a lever arm within 0.2 m of the stated one is not a finding
LEVER_P_VALUE = 1e-4              # ... nor one whose test against the stated one does not reject it at this level
SIGMAS = 4.0
GAP_FACTOR = 5.0                  # an interval over 5 x the median is a gap
LAG_RANGE_S = 3.0
WANDER_WINDOW_S = 20.0            # windows over which the reference's time-tag wander is measured
WANDER_TOL_S = 0.01               # a wander under 10 ms is not a finding
CONSISTENCY_WINDOW_S = 100.0      # windows over which the truth's position is compared with its own velocity
CONSISTENCY_TOL_MPS = 0.002       # a disagreement under 2 mm/s (0.2 m a window) is not a finding
ARW_FACTOR = 1.5                  # the record's gyro white noise over 1.5 x the stated error model's is a finding


@dataclass
class Finding:
    stream: str
    kind: str
    value: Any
    unit: str
    confidence: float
    evidence: str
    correction: dict | None = None

    def as_dict(self) -> dict:
        return {"stream": self.stream, "kind": self.kind, "value": self.value, "unit": self.unit,
                "confidence": round(float(self.confidence), 3), "evidence": self.evidence}


@dataclass
class Report:
    findings: list[Finding] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"findings": [f.as_dict() for f in self.findings], "summary": self.summary}

    def calibration(self) -> dict:
        """The corrections of the findings, as ``nav.calibration`` reads them."""
        from nav.calibration import merge

        cal: dict = {"by": "seatrial check", "findings": [f.as_dict() for f in self.findings if f.correction]}
        for f in self.findings:
            if f.correction:
                merge(cal, f.correction)
        return cal


# --------------------------------------------------------------------------- small tools


def _s(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (t_ns - t0) * 1e-9


def _cumulative(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Trapezoidal running integral of x (N,) or (N, k) over t (s)."""
    dt = np.diff(t)
    inc = 0.5 * (x[1:] + x[:-1]) * (dt if x.ndim == 1 else dt[:, None])
    return np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(inc, axis=0)])


def _scale(reference: np.ndarray, measured: np.ndarray) -> tuple[float, float, float]:
    """measured = k reference + c: (k, its standard error, correlation).

    The reduced-major-axis slope, sign(r) sd(measured) / sd(reference): both
    series are noisy (the reference's rates come from differenced angles), and
    a direct fit's slope would be biased towards zero by the reference's noise.
    """
    x, y = reference - reference.mean(), measured - measured.mean()
    sx, sy = math.sqrt(float(x @ x)), math.sqrt(float(y @ y))
    if sx <= 0 or sy <= 0 or len(x) < 4:
        return math.nan, math.inf, 0.0
    r = float(x @ y) / (sx * sy)
    k = math.copysign(sy / sx, r)
    return k, abs(k) * math.sqrt(max(1 - r * r, 0.0) / len(x)), r


def _sse(residuals):
    def cost(lag: float) -> float:
        d = residuals(lag)
        return math.nan if d is None else float(d @ d)
    return cost


def _lag_search(cost, lo: float = -LAG_RANGE_S, hi: float = LAG_RANGE_S) -> tuple[float, float]:
    """The lag minimizing cost(lag): a 0.05 s grid, then 2 ms around the best; (lag, cost)."""
    grid = np.arange(lo, hi + 1e-9, 0.05)
    c = np.array([cost(g) for g in grid])
    if not np.any(np.isfinite(c)):
        return math.nan, math.nan
    g0 = grid[int(np.nanargmin(c))]
    fine = np.arange(g0 - 0.06, g0 + 0.06 + 1e-9, 0.002)
    cf = np.array([cost(g) for g in fine])
    i = int(np.nanargmin(cf))
    return float(fine[i]), float(cf[i])


def _lag_with_sigma(residuals, lo: float = -LAG_RANGE_S, hi: float = LAG_RANGE_S,
                    autocorrelation: bool = True) -> tuple[float, float]:
    """The lag minimizing the residuals' sum of squares, and its standard error.

    ``residuals(lag)`` gives a 1-D array (or None). The error is the
    curvature of the sum of squares at the minimum (Gauss-Newton), with the
    number of residuals cut to the effective number of independent ones
    from their lag-one autocorrelation (``n (1 - rho) / (1 + rho)``): a
    slowly wandering error is not as many independent samples.
    """
    cost = _sse(residuals)
    lag, c0 = _lag_search(cost, lo, hi)
    if not math.isfinite(lag):
        return lag, math.inf
    h = 0.02
    curv = (cost(lag + h) - 2 * c0 + cost(lag - h)) / h ** 2
    d = residuals(lag)
    n = len(d)
    if not (curv > 0 and n > 3):
        return lag, math.inf
    rho = float(np.clip(np.dot(d[1:], d[:-1]) / max(float(d @ d), 1e-300), 0.0, 0.99)) if autocorrelation else 0.0
    inflation = (1 + rho) / (1 - rho)
    s2 = c0 / max(n - 2, 1)
    return lag, math.sqrt(2 * s2 / curv * inflation)


def _angle_rates_to_body(roll, pitch, droll, dpitch, dyaw) -> np.ndarray:
    """omega_nb_b (N, 3) from Euler angles and their rates (ZYX; Groves Eq. 2.58 inverted)."""
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    return np.column_stack([droll - dyaw * sp, dpitch * cr + dyaw * sr * cp, -dpitch * sr + dyaw * cr * cp])


@dataclass
class _Reference:
    """The reference attitude/velocity: its stream name, times (ns) and arrays (angles in rad)."""

    stream: str
    t_ns: np.ndarray
    roll: np.ndarray | None
    pitch: np.ndarray | None
    yaw: np.ndarray
    v_n: np.ndarray | None
    v_from_gnss: bool = False   # v_n is the GNSS velocity (moved to the IMU), on the GNSS leg only


def _reference(trial: Trial) -> _Reference | None:
    tr = trial.streams.get("truth")
    if tr is not None and len(tr) > 10:
        return _Reference("truth", tr.t_ns, tr["roll_rad"], tr["pitch_rad"], np.unwrap(tr["yaw_rad"]), tr["v_n"])
    hd = trial.streams.get("heading")
    if hd is not None and len(hd) > 10:
        roll = pitch = None
        ar = trial.streams.get("attitude_ref")
        if ar is not None and len(ar) > 10:
            roll = np.interp(hd.t_ns, ar.t_ns, ar["roll_rad"])
            pitch = np.interp(hd.t_ns, ar.t_ns, ar["pitch_rad"])
        return _Reference("heading", hd.t_ns, roll, pitch, np.unwrap(hd["heading_rad"]), None)
    gv = trial.streams.get("gnss_vel")
    if gv is not None and len(gv) > 10:
        moving = np.hypot(gv["v_n"][:, 0], gv["v_n"][:, 1]) > 1.0
        if moving.sum() > 10:
            s = gv.slice(moving)
            return _Reference("gnss_vel", s.t_ns, None, None, np.unwrap(np.arctan2(s["v_n"][:, 1], s["v_n"][:, 0])), None)
    return None


def _with_velocity(trial: Trial, ref: _Reference | None, t0: int) -> _Reference | None:
    """The reference with a velocity: its own, else GNSS velocity (moved to the IMU) on the GNSS leg."""
    if ref is None or ref.v_n is not None or ref.roll is None:
        return ref
    gv = trial.gnss_vel
    if len(gv) < 20:
        return ref
    tr, tg = _s(ref.t_ns, t0), _s(gv.t_ns, t0)
    sel = (tr >= tg[0]) & (tr <= tg[-1])
    if sel.sum() < 20:
        return ref
    vg = _gnss_at_imu(trial, ref, t0, tg, gv["v_n"])
    v_n = np.column_stack([np.interp(tr[sel], tg, vg[:, i]) for i in range(3)])
    return _Reference(ref.stream, ref.t_ns[sel], ref.roll[sel], ref.pitch[sel], ref.yaw[sel], v_n, v_from_gnss=True)


# --------------------------------------------------------------------------- the steps


def _span_units(trial: Trial, report: Report) -> None:
    imu = trial.imu
    if len(imu) < 10:
        return
    span_imu = (imu.t_ns[-1] - imu.t_ns[0]) * 1e-9
    for name, s in trial.streams.items():
        if name == "imu" or name.startswith("truth_") or len(s) < 3:
            continue
        span = (s.t_ns[-1] - s.t_ns[0]) * 1e-9
        if span <= 0:
            continue
        ratio = span / span_imu
        if 0.5 < ratio < 2.0:
            continue
        for k, told in ((1e-3, "milliseconds given as seconds"), (1e-6, "microseconds given as seconds"),
                        (1e-9, "nanoseconds given as seconds"), (1e3, "seconds given as milliseconds")):
            # within 20 % of the IMU's span once rescaled (a GNSS leg may cover part of the trial only)
            lo = 0.05 if name.startswith("gnss") else 0.8
            if lo < ratio * k < 1.2:
                report.findings.append(Finding(
                    name, "time_unit", k, "s per stored s", 0.95,
                    f"{name} spans {span:.6g} s against the IMU's {span_imu:.6g} s (ratio {ratio:.4g}): {told}",
                    {"time": {name: {"scale": k, "origin_ns": int(s.t_ns[0]), "to_ns": int(imu.t_ns[0])}}}))
                break


def _angle_units(trial: Trial, report: Report) -> None:
    for name, col in (("heading", "heading_rad"), ("truth", "yaw_rad"), ("truth", "roll_rad"), ("truth", "pitch_rad")):
        s = trial.streams.get(name)
        if s is None or len(s) < 3:
            continue
        x = s[col]
        lim = 2 * math.pi + 0.01 if col in ("heading_rad", "yaw_rad") else math.pi / 2 + 0.01
        if np.nanmax(np.abs(x)) > lim and np.nanmax(np.abs(x)) <= 360.0 + 1:
            report.findings.append(Finding(
                f"{name}.{col.removesuffix('_rad')}", "unit", DEG, "rad per stored unit", 0.95,
                f"{col} reaches {np.nanmax(np.abs(x)):.4g}, beyond {lim:.3g} rad: degrees given as radians",
                {"angle_scale": {f"{name}.{col}": DEG}}))


@dataclass
class _Clock:
    """A stream's clock against the IMU: offset (s, stamps late) at mid_ns, rate (s/s), their errors, the windows."""

    offset: float
    se: float
    rate: float
    rate_se: float
    mid_ns: int
    windows: list[tuple[float, float]]   # (window centre s, offset s)

    def describe(self) -> str:
        return ", ".join(f"{o:+.3f} s at {m:.0f} s" for m, o in self.windows)


def _clock(residuals_on, times: np.ndarray, t0: int, autocorrelation: bool = True,
           drift_tol: float = None) -> _Clock | None:
    """Offset by least squares over the lag on all samples, then in four windows; a trend of the windows is a rate.

    ``residuals_on(mask)`` gives the residual function of the samples in
    ``mask`` (over ``times``, s from t0); the lag found is how much earlier
    (negative: later) the stream's stamps are than its time of validity:
    offset = -lag. The error is the larger of the formal one and the
    windows' scatter about their mean (or about the line, with a rate).
    """
    every = np.ones(len(times), bool)
    lag, se = _lag_with_sigma(residuals_on(every), autocorrelation=autocorrelation)
    if not math.isfinite(lag):
        return None
    offset = -lag
    edges = np.linspace(times[0], times[-1], 5)
    mids, offs, ses = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (times >= a) & (times < b)
        if sel.sum() < 10:
            continue
        lw, sw = _lag_with_sigma(residuals_on(sel), lag - 1.5, lag + 1.5, autocorrelation=autocorrelation)
        if math.isfinite(lw) and math.isfinite(sw):
            mids.append(0.5 * (a + b))
            offs.append(-lw)
            ses.append(max(sw, 1e-3))
    rate, rate_se = 0.0, math.inf
    mid_s = 0.5 * (times[0] + times[-1])
    if len(mids) >= 3:
        w, o, m = 1 / np.asarray(ses) ** 2, np.asarray(offs), np.asarray(mids) - mid_s
        chi2 = float(np.sum(w * (o - np.sum(w * o) / np.sum(w)) ** 2)) / (len(o) - 1)
        se = se * math.sqrt(max(chi2, 1.0))
        X = np.column_stack([np.ones(len(m)), m])
        beta, *_ = np.linalg.lstsq(X, o, rcond=None)
        resid = o - X @ beta
        rms = math.sqrt(float(resid @ resid) / max(len(m) - 2, 1))
        rate_se = max(rms, float(np.max(ses))) / math.sqrt(float(np.sum(m ** 2)))
        # a clock rate: the windows lie on a line (within 0.1 s) that moves the offset by more than DRIFT_TOL_S
        tol = DRIFT_TOL_S if drift_tol is None else drift_tol
        if abs(beta[1]) * (times[-1] - times[0]) > tol and abs(beta[1]) > SIGMAS * rate_se and rms < 0.1:
            rate, offset = float(beta[1]), float(beta[0])
            se = max(float(np.max(ses)), rms) / math.sqrt(len(m))
    return _Clock(offset, se, rate, rate_se, int(t0 + round(mid_s * 1e9)), list(zip(mids, offs)))


def _report_clock(report: Report, stream: str, clock: _Clock, se: float, how: str, also: tuple[str, ...] = (),
                  tol: float = TIME_TOL_S) -> None:
    """The time_offset and clock_rate findings of a clock, each with its correction (for ``also`` streams too)."""
    def entry(offset, rate):
        return {"time": {s: {"offset_s": offset, "rate": rate, "mid_ns": clock.mid_ns} for s in (stream, *also)}}

    if abs(clock.offset) > tol and abs(clock.offset) > TIME_SIGMAS * se:
        report.findings.append(Finding(
            stream, "time_offset", round(clock.offset, 4), "s", _confidence(abs(clock.offset) / max(se, 1e-4)),
            f"{how} best with its stamps {clock.offset:+.3f} s late (sd {se:.3f} s"
            + (f"; windows: {clock.describe()})" if clock.windows else ")"),
            entry(clock.offset, 0.0)))
    if clock.rate:
        w = clock.windows
        report.findings.append(Finding(
            stream, "clock_rate", round(clock.rate * 1e6, 1), "ppm", _confidence(abs(clock.rate) / clock.rate_se),
            f"the {stream} offset runs from {w[0][1]:+.3f} s to {w[-1][1]:+.3f} s over the trial "
            f"({clock.rate * 1e6:+.0f} ppm, sd {clock.rate_se * 1e6:.0f}): its clock runs at another rate than the IMU's",
            entry(0.0, clock.rate)))


def _ref_time_offset(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """Reference clock against the IMU: its yaw increments against the integrated gyro's Euler yaw rate."""
    imu = trial.imu
    gyro = imu["omega_ib_b"]
    ti = _s(imu.t_ns, t0)
    tr = _s(ref.t_ns, t0)
    roll = ref.roll if ref.roll is not None else np.zeros(len(tr))
    pitch = ref.pitch if ref.pitch is not None else np.zeros(len(tr))
    # Euler yaw rate from body rates: psi' = (w_y sin(phi) + w_z cos(phi)) / cos(theta)
    ri, pi_ = np.interp(ti, tr, roll), np.interp(ti, tr, pitch)
    yaw_rate = (gyro[:, 1] * np.sin(ri) + gyro[:, 2] * np.cos(ri)) / np.cos(pi_)
    cum_yaw = _cumulative(ti, yaw_rate)
    dyaw = np.diff(ref.yaw)
    dt = np.diff(tr)
    if np.std(dyaw) < 1e-4:
        return

    def residuals_on(sel):
        # the same increments at every lag (a changing set would make the sum of squares jump)
        ok = sel & (tr[:-1] - LAG_RANGE_S - 1.5 > ti[0]) & (tr[1:] + LAG_RANGE_S + 1.5 < ti[-1])
        ok &= np.std(dyaw[ok]) > 1e-4 if ok.any() else False

        def residuals(lag):
            if ok.sum() < 10:
                return None
            d = np.diff(np.interp(tr + lag, ti, cum_yaw))[ok] - dyaw[ok]
            return d - np.mean(d / dt[ok]) * dt[ok]   # a gyro bias is not a delay
        return residuals

    clock = _clock(residuals_on, tr[:-1], t0)
    if clock is None:
        return
    if ref.stream == report.summary.get("reference"):
        # the clocks found against the reference carry its clock's uncertainty too
        report.summary["reference_clock"] = {"offset_s": round(clock.offset, 4), "sd_s": round(clock.se, 4),
                                             "rate_ppm": round(clock.rate * 1e6, 1)}
    _report_clock(report, ref.stream, clock, clock.se, f"{ref.stream} yaw increments match the integrated gyro")
    if ref.stream == "truth" and ref.stream == report.summary.get("reference"):
        _reference_clock_wander(report, clock, residuals_on, tr[:-1])


def _reference_clock_wander(report: Report, clock: _Clock, residuals_on, times: np.ndarray) -> None:
    """How far the reference's time tags wander about its clock (offset and rate) over windows of ``WANDER_WINDOW_S``.

    The lag of each window with turns (formal sd under 0.05 s) about the
    clock line; the wander's sd is the rms of those residuals less their
    formal errors. A reference stamped on a regular grid while its samples
    were taken at irregular instants (A-KIT's truth) is off by that much at
    each epoch: an error of its own (``x_dot tau``) that an evaluation
    against it must allow for (:func:`nav.method2.consistency.truth_covariance`).
    """
    mid_s = 0.5 * (times[0] + times[-1])     # the clock line's centre, as _clock has it
    res, var = [], []
    for a in np.arange(times[0], times[-1] - 0.5 * WANDER_WINDOW_S, WANDER_WINDOW_S):
        sel = (times >= a) & (times < a + WANDER_WINDOW_S)
        if sel.sum() < 10:
            continue
        line = clock.offset + clock.rate * (a + 0.5 * WANDER_WINDOW_S - mid_s)
        lag, se = _lag_with_sigma(residuals_on(sel), -line - 1.0, -line + 1.0)
        if math.isfinite(lag) and se < 0.05:
            res.append(-lag - line)
            var.append(se ** 2)
    if len(res) < 5:
        return
    res, var = np.asarray(res), np.asarray(var)
    sd = math.sqrt(max(float(np.mean(res ** 2) - np.mean(var)), 0.0))
    report.summary["reference_clock"].update(wander_sd_s=round(sd, 4), wander_windows=len(res),
                                             wander_window_s=WANDER_WINDOW_S)
    chi2_mean = float(np.mean(res ** 2 / var))
    if sd > WANDER_TOL_S and chi2_mean > 2.0:
        report.findings.append(Finding(
            "truth", "time_wander", round(sd, 4), "s", _confidence(math.sqrt(chi2_mean)),
            f"the truth's time tags wander {sd:.3f} s (sd) about its clock over {len(res)} windows of "
            f"{WANDER_WINDOW_S:g} s with turns (their lags scatter {math.sqrt(chi2_mean):.1f} times their formal sd): "
            "each truth epoch is off by its rate of change times that; evaluation allows for it",
            {"reference": {"time_sd_s": sd}}))


def _reference_consistency(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """The truth's position against its own velocity, integrated over windows of ``CONSISTENCY_WINDOW_S``.

    A reference whose position and velocity come from one consistent
    solution (a simulation's truth) agrees with itself to the integration's
    error; a post-processed one (A-KIT's Delph INS, its position smoothed
    on fixes the velocity does not see) may not. The slope of
    ``p - p0 - integral(v)`` in each window is a velocity the two disagree
    by; its rms over the windows (north and east pooled) says how far the
    reference's own position drifts from its velocity, m/s: an error of
    the truth, which an evaluation against it must allow for.
    """
    from nav.earth import lla_to_ned

    tr = trial.streams.get("truth")
    if ref is None or ref.stream != "truth" or tr is None or len(tr) < 20 or "v_n" not in tr:
        return
    t = _s(tr.t_ns, t0)
    ned = lla_to_ned(tr["lat_rad"], tr["lon_rad"], tr["height_m"], tr["lat_rad"][0], tr["lon_rad"][0], tr["height_m"][0])
    v = np.asarray(tr["v_n"], float)
    d = ned[:, :2] - _cumulative(t, v[:, :2])
    slopes = []
    for a in np.arange(t[0], t[-1] - 0.5 * CONSISTENCY_WINDOW_S, CONSISTENCY_WINDOW_S):
        sel = (t >= a) & (t < a + CONSISTENCY_WINDOW_S)
        if sel.sum() < 10:
            continue
        X = np.column_stack([np.ones(sel.sum()), t[sel] - t[sel].mean()])
        beta, *_ = np.linalg.lstsq(X, d[sel], rcond=None)
        slopes.append(beta[1])
    if len(slopes) < 2:
        return
    rms = float(np.sqrt(np.mean(np.square(slopes))))
    report.summary["reference_consistency"] = {"velocity_sd_mps": round(rms, 5), "windows": len(slopes),
                                               "window_s": CONSISTENCY_WINDOW_S}
    if rms > CONSISTENCY_TOL_MPS:
        report.findings.append(Finding(
            "truth", "velocity_consistency", round(rms, 4), "m/s", 0.9,
            f"the truth's position and its integrated velocity drift apart by {rms * 100:.2f} cm/s (rms over "
            f"{len(slopes)} windows of {CONSISTENCY_WINDOW_S:g} s; {rms * CONSISTENCY_WINDOW_S:.1f} m a window): "
            "its position, or its velocity, is off by that much; evaluation allows for it",
            {"reference": {"velocity_sd_mps": rms}}))


def _confidence(z: float) -> float:
    """A confidence from a signal-to-noise ratio: 0.5 at 2 sigma, 0.99 near 10."""
    return float(1 - 0.5 * math.exp(-max(z - 2, 0) / 2)) if math.isfinite(z) else 0.99


def _axis_checks(trial: Trial, ref: _Reference, report: Report, t0: int, sensor: str) -> None:
    """Per-axis sign, scale and unit of the gyros (``sensor="gyro"``) or of the accelerometers, with gravity's axis and magnitude."""
    imu = trial.imu
    ti = _s(imu.t_ns, t0)
    tr = _s(ref.t_ns, t0)
    ok = (tr > ti[0]) & (tr < ti[-1])
    tr = tr[ok]
    if len(tr) < 20:
        return
    roll = ref.roll[ok] if ref.roll is not None else None
    pitch = ref.pitch[ok] if ref.pitch is not None else None
    yaw = ref.yaw[ok]
    dt = np.diff(tr)
    cum = _cumulative(ti, imu["omega_ib_b"])
    meas = np.diff(np.column_stack([np.interp(tr, ti, cum[:, i]) for i in range(3)]), axis=0) / dt[:, None]
    if roll is not None and pitch is not None:
        rm, pm = 0.5 * (roll[1:] + roll[:-1]), 0.5 * (pitch[1:] + pitch[:-1])
        pred = _angle_rates_to_body(rm, pm, np.diff(roll) / dt, np.diff(pitch) / dt, np.diff(yaw) / dt)
        axes = (0, 1, 2)
    else:
        pred = np.column_stack([np.zeros(len(dt)), np.zeros(len(dt)), np.diff(yaw) / dt])
        axes = (2,)
    for i in axes if sensor == "gyro" else ():
        k, se, r = _scale(pred[:, i], meas[:, i])
        _judge_axis(report, f"imu.gyro.{'xyz'[i]}", k, se, r, "rad/s", f"against the {ref.stream} body rates", "deg/s", DEG)
    if sensor == "gyro":
        return
    # accelerometers: gravity and the horizontal axes against C_bn (a_n - g_n)
    f = imu["f_ib_b"].copy()
    mean_f = f.mean(axis=0)
    gmag = float(np.linalg.norm(mean_f))
    axis = int(np.argmax(np.abs(mean_f)))
    report.summary["gravity"] = {"mean_specific_force_m_s2": [round(float(v), 4) for v in mean_f],
                                 "axis": "xyz"[axis], "magnitude_m_s2": round(gmag, 4)}
    if axis != 2:
        report.findings.append(Finding("imu.accel", "gravity_axis", "xyz"[axis], "", 0.95,
                                       f"mean specific force {np.round(mean_f, 3).tolist()} m/s^2 lies along {'xyz'[axis]}, "
                                       "not z (down): the accelerometer axes are not FRD", None))
    elif mean_f[2] > 0:
        f[:, 2] = -f[:, 2]
        report.findings.append(Finding("imu.accel.z", "sign", -1, "", 0.99,
                                       f"mean specific force along z is {mean_f[2]:+.3f} m/s^2: FRD gives -g (up) on average",
                                       {"imu": {"f_ib_b": np.diag([1.0, 1.0, -1.0]).tolist()}}))
    if axis == 2:
        magnitude = abs(mean_f[2])
        if abs(magnitude - 1.0) < 0.02:
            report.findings.append(Finding("imu.accel", "unit", G0, "m/s^2 per stored unit", 0.95,
                                           f"gravity reads {magnitude:.4f}: the accelerometers are in g given as m/s^2",
                                           {"imu": {"f_ib_b": (np.eye(3) * G0).tolist()}}))
            f = f * G0  # the horizontal axes are judged in m/s^2
        elif abs(magnitude / G0 - 1) > 0.02:
            report.findings.append(Finding("imu.accel", "gravity_magnitude", round(magnitude, 4), "m/s^2", 0.9,
                                           f"mean |f_z| {magnitude:.4f} m/s^2 against gravity {G0:.4f}", None))
    if roll is not None and pitch is not None and ref.v_n is not None:
        v = ref.v_n[ok]
        a_n = np.diff(v, axis=0) / dt[:, None]
        a_n[:, 2] -= G0
        C_nb = euler_zyx_dcm(rm, pm, 0.5 * (yaw[1:] + yaw[:-1]))
        f_pred = np.einsum("kji,kj->ki", C_nb, a_n)
        cf = _cumulative(ti, f)
        f_meas = np.diff(np.column_stack([np.interp(tr, ti, cf[:, i]) for i in range(3)]), axis=0) / dt[:, None]
        for i in (0, 1):
            k, se, r = _scale(f_pred[:, i], f_meas[:, i])
            _judge_axis(report, f"imu.accel.{'xyz'[i]}", k, se, r, "m/s^2",
                        f"against C_bn (a_n - g_n) of the {ref.stream}", None, None)


def _judge_axis(report: Report, name: str, k: float, se: float, r: float, unit: str, against: str,
                deg_unit: str | None, deg_factor: float | None) -> float:
    """A sign / unit / scale finding for one axis; returns the correction factor (1 when none)."""
    if not math.isfinite(k) or abs(r) < SIGN_MIN_CORR:
        return 1.0
    group, _, axis = name.rpartition(".")
    key = "omega_ib_b" if ".gyro" in group else "f_ib_b"
    idx = "xyz".index(axis)
    corr = np.eye(3)
    if deg_factor is not None and abs(abs(k) * deg_factor - 1) < 0.1:  # a factor 57.3: 10 % is unambiguous
        fac = math.copysign(deg_factor, k)
        corr[idx, idx] = fac
        report.findings.append(Finding(name, "unit", deg_factor, f"rad/s per stored unit ({deg_unit} given as rad/s)",
                                       _confidence(abs(r) * 10),
                                       f"{name} reads {k:.4g} times the rate {against} (r {r:.3f}): {deg_unit} given as {unit}"
                                       + (", and its sign is opposite" if k < 0 else ""),
                                       {"imu": {key: corr.tolist()}}))
        return fac
    if k < 0:
        corr[idx, idx] = -1.0
        report.findings.append(Finding(name, "sign", -1, "", _confidence(abs(k) / max(se, 1e-9)),
                                       f"{name} is {k:.3f} times the rate {against} (sd {se:.3f}, r {r:.3f}): "
                                       "its sign is opposite to the reference's body frame",
                                       {"imu": {key: corr.tolist()}}))
        return -1.0
    if abs(k - 1) > SCALE_TOL and abs(k - 1) > SIGMAS * se and abs(r) > SCALE_MIN_CORR:
        corr[idx, idx] = 1 / k
        report.findings.append(Finding(name, "scale", round(k, 4), "", _confidence(abs(k - 1) / max(se, 1e-9)),
                                       f"{name} is {k:.4f} times the value {against} (sd {se:.4f}, r {r:.3f})",
                                       {"imu": {key: corr.tolist()}}))
        return 1 / k
    return 1.0


def _dvl_reference_velocity(trial: Trial, ref: _Reference, t0: int):
    """(t in s, the IMU's velocity in b the reference gives: C_bn v_n)."""
    tr = _s(ref.t_ns, t0)
    C_nb = euler_zyx_dcm(ref.roll, ref.pitch, ref.yaw)
    return tr, np.einsum("kji,kj->ki", C_nb, ref.v_n)


def _dvl_in_b(trial: Trial, t0: int, lag: float = 0.0):
    """DVL velocity at the IMU in b (mounting applied, lever arm with the gyro rate at the ping + lag)."""
    dvl = trial.dvl.slice(trial.dvl["bottom_lock"]) if "bottom_lock" in trial.dvl else trial.dvl
    m = device_mounting(trial, "dvl")
    r, C_bd = m.lever_arm_b, m.C_b_device
    td = _s(dvl.t_ns, t0)
    v_b = dvl["v_d"] @ C_bd.T
    if np.any(r):
        imu = trial.imu
        ti = _s(imu.t_ns, t0)
        w = np.column_stack([np.interp(td + lag, ti, imu["omega_ib_b"][:, i]) for i in range(3)])
        v_b = v_b - np.cross(w, r)
    return td, v_b


def _heading_time_offset(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """The heading stream's clock against the integrated gyro, when the reference is another stream (the truth)."""
    hd = trial.streams.get("heading")
    if ref.stream == "heading" or hd is None or len(hd) < 20:
        return
    tr = _s(ref.t_ns, t0)
    th = _s(hd.t_ns, t0)
    roll = None if ref.roll is None else np.interp(th, tr, ref.roll)
    pitch = None if ref.pitch is None else np.interp(th, tr, ref.pitch)
    _ref_time_offset(trial, _Reference("heading", hd.t_ns, roll, pitch, np.unwrap(hd["heading_rad"]), None), report, t0)


def _dvl_time_offset(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """DVL clock against the IMU's: the DVL against the body velocity the reference and the gyro predict.

    An offset over the whole trial and in four windows (residual means
    removed: a misalignment or a bias is not a delay), a trend of the windows
    a clock rate, as the reference's (:func:`_clock`): a DVL whose pings are
    stamped on a wrong time base (A-KIT: 400 pings of a 399 s section stamped
    over 400 s, 2500 ppm) is off by a delay that grows over the trial, and one
    offset leaves it half a second off at both ends. The error is the formal
    one of the residuals taken as independent pings, plus the reference
    clock's.
    """
    if ref.v_n is None or ref.roll is None or len(trial.dvl) < 20:
        return
    tr, vb_ref = _dvl_reference_velocity(trial, ref, t0)
    td, _ = _dvl_in_b(trial, t0)
    inside = (td > tr[0] + LAG_RANGE_S) & (td < tr[-1] - LAG_RANGE_S)
    if inside.sum() < 20:
        return

    def residuals_on(mask):
        sel = inside & mask

        def residuals(lag):
            if sel.sum() < 10:
                return None
            # the ping stamped td was valid at td - offset = td + lag
            _, vb = _dvl_in_b(trial, t0, lag)
            d = vb[sel, :2] - np.column_stack([np.interp(td[sel] + lag, tr, vb_ref[:, i]) for i in range(2)])
            return (d - d.mean(axis=0)).ravel(order="F")
        return residuals

    lag, se = _lag_with_sigma(residuals_on(inside), autocorrelation=False)
    if not math.isfinite(lag):
        return
    clock = _clock(residuals_on, td, t0, autocorrelation=False, drift_tol=DVL_DRIFT_TOL_S)
    if clock is None or not clock.rate:   # no clock rate: the one offset over the whole trial, its formal error
        clock = _Clock(-lag, se, 0.0, math.inf, int(trial.dvl.t_ns[len(trial.dvl) // 2]), [])
    se = math.hypot(clock.se, report.summary.get("reference_clock", {}).get("sd_s", 0.0))
    source = f"{ref.stream}{' and GNSS' if ref.v_from_gnss else ''}"
    clock.se = se
    _report_clock(report, "dvl", clock, se,
                  f"the DVL ({int(inside.sum())} pings) matches the body velocity the {source} and the gyro predict",
                  tol=DVL_TIME_TOL_S)


def _gnss_at_imu(trial: Trial, ref: _Reference, t0: int, tg: np.ndarray, vg: np.ndarray) -> np.ndarray:
    """GNSS velocity moved from the antenna to the IMU: v_imu_n = v_ant_n - C_nb (omega x r) (gyro rate, reference attitude)."""
    r_g = device_mounting(trial, "gnss").lever_arm_b
    if not np.any(r_g) or ref.roll is None:
        return vg
    tr = _s(ref.t_ns, t0)
    ti = _s(trial.imu.t_ns, t0)
    w = np.column_stack([np.interp(tg, ti, trial.imu["omega_ib_b"][:, i]) for i in range(3)])
    C_nb = euler_zyx_dcm(np.interp(tg, tr, ref.roll), np.interp(tg, tr, ref.pitch), np.interp(tg, tr, ref.yaw))
    return vg - np.einsum("kij,kj->ki", C_nb, np.cross(w, r_g))


def _gnss_time_offset(trial: Trial, ref: _Reference, report: Report, t0: int) -> float:
    gv = trial.gnss_vel
    if len(gv) < 20 or ref.stream == "gnss_vel" or (ref.v_n is None and len(trial.dvl) < 20):
        return 0.0
    tr = _s(ref.t_ns, t0)
    if ref.v_n is not None and not ref.v_from_gnss:   # the reference's own velocity (truth, an INS): low noise
        td, v_n_other, against = tr, ref.v_n, f"the {ref.stream} velocity"
    else:                     # else the DVL, rotated into n with the reference attitude
        td, vb = _dvl_in_b(trial, t0)
        roll = np.interp(td, tr, ref.roll) if ref.roll is not None else np.zeros(len(td))
        pitch = np.interp(td, tr, ref.pitch) if ref.pitch is not None else np.zeros(len(td))
        C_nb = euler_zyx_dcm(roll, pitch, np.interp(td, tr, ref.yaw))
        v_n_other, against = np.einsum("kij,kj->ki", C_nb, vb), "the DVL rotated into n"
    tg = _s(gv.t_ns, t0)
    if trial.info.get("gnss_from") == "reference" and td is tr:
        vg = gv["v_n"]   # the GNSS leg is the reference: the same point, compared as it is
    else:
        vg = _gnss_at_imu(trial, ref, t0, tg, gv["v_n"])
    sel = (td > tg[0] + LAG_RANGE_S) & (td < tg[-1] - LAG_RANGE_S)
    if sel.sum() < 20 or np.std(np.unwrap(np.arctan2(vg[:, 1], vg[:, 0]))) < 0.1:
        return 0.0

    tt, v_other = td[sel], v_n_other[sel, :2]

    def residuals_on(mask):
        def residuals(lag):
            if mask.sum() < 10:
                return None
            # the GNSS velocity valid at tt is stamped tt + offset = tt - lag
            p = np.column_stack([np.interp(tt[mask] - lag, tg, vg[:, i]) for i in (0, 1)])
            d = p - v_other[mask]
            return (d - d.mean(axis=0)).ravel(order="F")
        return residuals

    # an offset and, from four windows over the GNSS span, a clock rate, as the reference's and the DVL's
    every = np.ones(len(tt), bool)
    lag, se = _lag_with_sigma(residuals_on(every))
    if not math.isfinite(lag):
        return 0.0
    clock = _clock(residuals_on, tt, t0)
    if clock is None or not clock.rate:   # no clock rate: the one offset, its formal error (as before)
        clock = _Clock(-lag, se, 0.0, math.inf, int(gv.t_ns[len(gv) // 2]), [])
    clock.se = math.hypot(clock.se, report.summary.get("reference_clock", {}).get("sd_s", 0.0))
    la = report.summary.get("lever_arm") or {}
    if la.get("significant"):
        # a lever arm found from the data (not stated) is known to its sd, and in a turn at speed u a forward
        # lever arm dx looks like a GNSS lag dx / u (:func:`_lever_arm`): the clock is known no better than that
        u = float(np.median(np.hypot(vg[:, 0], vg[:, 1])))
        if u > 0.1:
            clock.se = math.hypot(clock.se, float(la["sd_m"][0]) / u)
    n_find = len(report.findings)
    _report_clock(report, "gnss_vel", clock, clock.se,
                  f"GNSS velocity (moved to the IMU; the fix shares the receiver's clock) matches {against}",
                  also=("gnss_fix",))
    return clock.offset if any(f.kind == "time_offset" for f in report.findings[n_find:]) else 0.0


def _dvl_mounting(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """DVL yaw misalignment and scale against GNSS velocity (else the reference) on the GNSS leg."""
    if len(trial.dvl) < 20 or ref.roll is None:
        return
    td, vb = _dvl_in_b(trial, t0)
    tr = _s(ref.t_ns, t0)
    gv = trial.gnss_vel
    if len(gv) >= 20:
        tv, vn, source = _s(gv.t_ns, t0), gv["v_n"], "GNSS velocity"
    elif ref.v_n is not None:
        tv, vn, source = tr, ref.v_n, ref.stream
    else:
        return
    sel = (td > max(tv[0], tr[0])) & (td < min(tv[-1], tr[-1]))
    if sel.sum() < 20:
        return
    C_nb = euler_zyx_dcm(np.interp(td[sel], tr, ref.roll), np.interp(td[sel], tr, ref.pitch), np.interp(td[sel], tr, ref.yaw))
    v_n = np.column_stack([np.interp(td[sel], tv, vn[:, i]) for i in range(3)])
    if source == "GNSS velocity":
        v_n = _gnss_at_imu(trial, ref, t0, td[sel], v_n)
    vb_ref = np.einsum("kji,kj->ki", C_nb, v_n)
    z_d = vb[sel, 0] + 1j * vb[sel, 1]
    z_r = vb_ref[:, 0] + 1j * vb_ref[:, 1]
    moving = np.abs(z_r) > 0.5
    if moving.sum() < 20:
        return
    z_d, z_r = z_d[moving], z_r[moving]
    ratio = np.vdot(z_d, z_r) / np.vdot(z_d, z_d)    # z_r = ratio z_d
    resid = z_r - ratio * z_d
    sd = math.sqrt(float(np.mean(np.abs(resid) ** 2)) / 2)
    se = sd / math.sqrt(float(np.sum(np.abs(z_d) ** 2)))
    yaw = math.degrees(math.atan2(ratio.imag, ratio.real))
    scale = abs(ratio)
    se_deg = math.degrees(se)
    n = int(moving.sum())
    report.summary["dvl_against_reference"] = {"yaw_deg": round(yaw, 3), "scale": round(scale, 5), "pings": n,
                                               "source": source}
    if abs(yaw) > MISALIGN_TOL_DEG and abs(yaw) > SIGMAS * se_deg:
        report.findings.append(Finding(
            "dvl", "misalignment_yaw", round(yaw, 3), "deg", _confidence(abs(yaw) / se_deg),
            f"the DVL's horizontal velocity lies {yaw:+.2f} deg (sd {se_deg:.2f}) from the {source} in b "
            f"over {n} pings, beyond the mounting's stated misalignment",
            {"mounting": {"dvl": {"yaw_deg": yaw}}}))
    if abs(scale - 1) > DVL_SCALE_TOL and abs(scale - 1) > SIGMAS * se:
        report.findings.append(Finding(
            "dvl", "scale", round(scale, 5), "", _confidence(abs(scale - 1) / se),
            f"the {source} speed over ground is {scale:.4f} times the DVL's (sd {se:.4f}) over {n} pings",
            {"dvl": {"scale": scale}}))


def _lever_arm(trial: Trial, ref: _Reference, report: Report, t0: int) -> None:
    """The GNSS lever arm beyond the stated one, from the data: the velocity at the GNSS point against the DVL's.

    Rigid body: the velocity of a point at ``r`` (b) from the IMU is
    ``v_imu + C_nb (omega x r)``. The DVL (its stated mounting applied) gives
    the IMU's velocity in b; GNSS velocity (moved to the IMU with the stated
    lever arm) the point's, so at each bottom-lock ping

        y = C_bn v_point_n - v_dvl_b = omega x dr + c + k v + e

    with ``dr`` the lever arm the mounting misses (m, b), and as nuisance a
    constant ``c`` (3) and the DVL's scale, yaw and pitch misalignment
    against the point (``k v``, 3 parameters, on the point's velocity in b
    ``v = C_bn v_point_n``, not the DVL's: a regressor carrying the DVL's own
    noise biases the fit, 1.7 m on a simulated ship's 0.11 m/s DVL), and a
    clock error left over (a lag times ``dv/dt`` in b, and for GNSS the
    n-frame acceleration seen in b: in a steady turn at speed ``u`` a GNSS
    lag ``tau`` looks like a forward lever arm ``u tau``, and only speed
    changes, roll and pitch tell them apart): least squares over the
    pings, one pass dropping residuals over 5 robust sd. A trial whose GNSS
    leg is the reference itself (``gnss_from = "reference"``, A-KIT) has the
    reference at the GNSS point over the whole trial, so the reference's
    velocity is used (all its pings, not only the leg's). Only turning (or
    rolling, pitching) separates ``dr`` from the nuisance: a straight run
    leaves it undetermined (large sd), and nothing is found.

    Covariance ``s^2 (A'A)^-1``, inflated by ``(1 + rho) / (1 - rho)`` with
    ``rho`` the residuals' lag-one autocorrelation (as the clocks' errors).
    The test: ``dr' Cov^-1 dr`` against chi-square with 3 degrees of
    freedom; a finding when it rejects ``dr = 0`` at ``LEVER_P_VALUE`` and a
    component is over ``LEVER_TOL_M`` and ``SIGMAS`` of its sd; the
    correction (``mounting.gnss.lever_arm_m``, added to the stated one)
    carries those components and the ones determined to under half
    ``LEVER_TOL_M`` (sd), the others are left as stated.
    """
    from scipy.stats import chi2

    from nav.dvl_mount import rate_at

    if len(trial.dvl) < 20 or ref is None or ref.roll is None or len(trial.imu) < 100:
        return
    td, v_dvl = _dvl_in_b(trial, t0)
    tr = _s(ref.t_ns, t0)
    if trial.info.get("gnss_from") == "reference" and ref.v_n is not None and not ref.v_from_gnss:
        tv, v_point, source = tr, ref.v_n, f"the {ref.stream} (the GNSS leg's source)"
    elif len(trial.gnss_vel) >= 20:
        gv = trial.gnss_vel
        tv, v_point, source = _s(gv.t_ns, t0), gv["v_n"], "GNSS velocity"
    else:
        return
    sel = (td > max(tv[0], tr[0])) & (td < min(tv[-1], tr[-1])) & np.all(np.isfinite(v_dvl), axis=1)
    if sel.sum() < 20:
        return
    t = td[sel]

    def in_b(tt, vv):
        C = euler_zyx_dcm(np.interp(tt, tr, ref.roll), np.interp(tt, tr, ref.pitch), np.interp(tt, tr, ref.yaw))
        return np.einsum("kji,kj->ki", C, vv)

    def at_pings(tt, x):
        return np.column_stack([np.interp(t, tt, x[:, i]) for i in range(3)])

    stated = device_mounting(trial, "gnss").lever_arm_b
    w = rate_at(trial.imu.t_ns, np.asarray(trial.imu["omega_ib_b"], float), t0 + np.round(t * 1e9).astype(np.int64))
    v = in_b(t, at_pings(tv, v_point))   # the point's velocity in b: the nuisance's regressor (the DVL's noise is not in it)
    # the stated lever arm taken off with the regressor's own rates: a second check of a corrected trial
    # then fits exactly dr less the correction, over the same pings
    y = v - np.cross(w, stated) - v_dvl[sel]
    # a clock error left over is a lag times the rate of change of a velocity: in b (the DVL's, or the
    # reference's, whose attitude and velocity share a clock) and, for GNSS, of the n velocity seen in b
    lags = [at_pings(tv, np.gradient(in_b(tv, v_point), tv, axis=0))]
    if source == "GNSS velocity":
        lags.append(in_b(t, at_pings(tv, np.gradient(v_point, tv, axis=0))))
    n, m = len(t), 9 + len(lags)
    A = np.zeros((n, 3, m))
    # omega x dr = [omega x] dr
    A[:, 0, 1], A[:, 0, 2] = -w[:, 2], w[:, 1]
    A[:, 1, 0], A[:, 1, 2] = w[:, 2], -w[:, 0]
    A[:, 2, 0], A[:, 2, 1] = -w[:, 1], w[:, 0]
    A[:, [0, 1, 2], [3, 4, 5]] = 1.0                               # constant c
    A[:, 0, 6], A[:, 1, 6] = v[:, 0], v[:, 1]                      # DVL scale (horizontal)
    A[:, 0, 7], A[:, 1, 7] = -v[:, 1], v[:, 0]                     # DVL yaw
    A[:, 2, 8] = v[:, 0]                                           # DVL pitch
    for j, g in enumerate(lags):
        A[:, :, 9 + j] = g                                         # a clock error left over
    keep = np.ones(n, bool)
    for _ in range(2):
        M, b = A[keep].reshape(-1, m), y[keep].ravel()
        beta, *_ = np.linalg.lstsq(M, b, rcond=None)
        res = y - np.einsum("kij,j->ki", A, beta)
        mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep], axis=0)), axis=0)
        keep = np.all(np.abs(res) <= 5 * np.maximum(mad, 1e-6), axis=1)
        if keep.sum() < 20:
            return
    M, b = A[keep].reshape(-1, m), y[keep].ravel()
    beta, *_ = np.linalg.lstsq(M, b, rcond=None)
    res = (b - M @ beta).reshape(-1, 3)
    s2 = float(np.sum(res ** 2)) / max(res.size - m, 1)
    rho = max(float(np.clip(np.dot(res[1:, i], res[:-1, i]) / max(float(res[:, i] @ res[:, i]), 1e-300), 0.0, 0.99))
              for i in range(3))
    cov = s2 * np.linalg.pinv(M.T @ M)[:3, :3] * (1 + rho) / (1 - rho)
    dr, sd = beta[:3], np.sqrt(np.maximum(np.diag(cov), 0.0))
    try:
        stat = float(dr @ np.linalg.solve(cov, dr))
    except np.linalg.LinAlgError:
        return
    p = float(chi2.sf(stat, 3))
    comps = (np.abs(dr) > LEVER_TOL_M) & (np.abs(dr) > SIGMAS * sd)
    significant = bool(p < LEVER_P_VALUE and comps.any())
    # proposed: the components found significant and those the data determine well (sd under half the
    # tolerance), so that a corrected trial checks clean; an undetermined component stays as stated
    proposed = np.where(comps | (sd < 0.5 * LEVER_TOL_M), dr, 0.0) if significant else np.zeros(3)
    turn = float(np.sqrt(np.mean(w[keep, 2] ** 2)))
    report.summary["lever_arm"] = {
        "device": "gnss", "source": source, "pings": int(keep.sum()), "stated_m": [round(float(x), 3) for x in stated],
        "found_m": [round(float(x), 3) for x in dr], "sd_m": [round(float(x), 3) for x in sd],
        "chi2": round(stat, 2), "dof": 3, "p_value": float(f"{p:.3g}"), "significant": significant,
        "proposed_m": [round(float(x), 3) for x in stated + proposed],
        "yaw_rate_rms_deg_s": round(math.degrees(turn), 3)}
    if not significant:
        return
    axes = ", ".join(f"{'xyz'[i]} {dr[i]:+.2f} (sd {sd[i]:.2f})" for i in range(3))
    p_text = f"p {p:.1g}" if p > 0 else "p < 1e-300"
    report.findings.append(Finding(
        "gnss", "lever_arm", [round(float(x), 3) for x in stated + proposed], "m",
        _confidence(float(np.max(np.abs(dr[comps]) / np.maximum(sd[comps], 1e-9)))),
        f"{source} and the DVL (IMU to DVL as stated) differ by omega x dr over {int(keep.sum())} pings, dr = {axes} m "
        f"in b (chi-square {stat:.0f} on 3 dof, {p_text}): the GNSS point sits at "
        f"{np.round(stated + proposed, 2).tolist()} m from the IMU, not the stated {np.round(stated, 2).tolist()} m",
        {"mounting": {"gnss": {"lever_arm_m": [float(x) for x in proposed]}}}))


def _rates(trial: Trial, report: Report) -> None:
    rates = {}
    for name, s in trial.streams.items():
        if len(s) < 3 or name.startswith("truth_"):
            continue
        dt = np.diff(s.t_ns) * 1e-9
        med = float(np.median(dt))
        if med <= 0:
            continue
        jitter = float(np.std(dt[dt < GAP_FACTOR * med]))
        gaps = np.flatnonzero(dt > GAP_FACTOR * med)
        rates[name] = {"rate_hz": round(1 / med, 4), "jitter_s": round(jitter, 6), "gaps": int(len(gaps))}
        if len(gaps):
            worst = int(gaps[np.argmax(dt[gaps])])
            report.findings.append(Finding(
                name, "gaps", int(len(gaps)), "", 0.99,
                f"{len(gaps)} interval(s) over {GAP_FACTOR:g} x the median {med:.4g} s; the longest "
                f"{dt[worst]:.3f} s at {(s.t_ns[worst] - trial.start_ns) * 1e-9:.1f} s", None))
    report.summary["streams"] = rates


def _lever_arms(trial: Trial, report: Report) -> None:
    length = None
    vessel = trial.info.get("vessel")
    if isinstance(vessel, dict):
        length = vessel.get("length_m")
    limit = float(length) if length else 100.0
    for dev, m in trial.mounting.items():
        r = np.asarray(m.get("lever_arm_m", [0, 0, 0]), float)
        if r.shape == (3,) and np.linalg.norm(r) > limit:
            report.findings.append(Finding(
                dev, "lever_arm", round(float(np.linalg.norm(r)), 3), "m", 0.9,
                f"lever arm {r.tolist()} m is {np.linalg.norm(r):.1f} m long, more than the vessel "
                f"({limit:g} m): a unit (mm, cm?) or a sign is wrong", None))


def _imu_grade(trial: Trial, report: Report) -> None:
    """The gyros' white noise on the record, its grade, and a finding when it exceeds the error model the dataset names.

    First differences of successive samples carry the vehicle's own motion;
    third differences cancel it up to a quadratic in time over three
    samples, and of white noise of sd ``sigma`` they have sd
    ``sqrt(20) sigma``: ``arw = sigma sqrt(dt)``. The grade is read from the
    first-difference figure, as before; the third-difference one is what
    the record's samples carry (vibration included), and when it is over
    ``ARW_FACTOR`` times the angle random walk of the grade or ``imu_noise``
    table the dataset names for Method 2's error model, a finding proposes
    it (``calibration.imu_noise``; Method 2 then takes the larger of the two).
    """
    imu = trial.imu
    if len(imu) < 100:
        return
    dt = float(np.median(np.diff(imu.t_ns))) * 1e-9
    w = imu["omega_ib_b"]
    # white noise from first differences of successive samples: sd(diff) / sqrt(2) = sigma
    sigma = np.std(np.diff(w, axis=0), axis=0) / math.sqrt(2)
    arw = sigma * math.sqrt(dt) * (180 / math.pi) * 60.0  # deg/sqrt(h)
    worst = float(np.max(arw))
    grade = ("navigation (FOG/RLG)" if worst < 0.01 else "tactical" if worst < 0.1 else
             "industrial MEMS" if worst < 0.5 else "consumer MEMS")
    arw3 = np.std(np.diff(w, n=3, axis=0), axis=0) / math.sqrt(20) * math.sqrt(dt) * (180 / math.pi) * 60.0
    report.summary["imu_grade"] = {"angle_random_walk_deg_rth": [round(float(a), 4) for a in arw], "grade": grade,
                                   "white_noise_third_differences_deg_rth": [round(float(a), 4) for a in arw3]}
    stated, named = _stated_gyro_arw(trial)
    if stated is None:
        return
    if np.any(arw3 > ARW_FACTOR * stated):
        report.findings.append(Finding(
            "imu.gyro", "white_noise", [round(float(a), 4) for a in arw3], "deg/sqrt(h)", 0.9,
            f"the gyros' samples carry {np.round(arw3, 3).tolist()} deg/sqrt(h) of white noise (third differences of "
            f"{len(w)} samples at {1 / dt:.0f} Hz, the vehicle's motion cancelled), over {ARW_FACTOR:g} times the "
            f"{np.round(stated, 3).tolist()} of {named}: Method 2's error model takes the record's",
            {"imu_noise": {"gyro_arw_deg_rth": [float(a) for a in arw3]}}))


def _stated_gyro_arw(trial: Trial) -> tuple[np.ndarray | None, str]:
    """The gyro angle random walk (deg/sqrt(h), (3,)) of the grade or imu_noise table the dataset names, else None."""
    info = trial.info or {}
    try:
        if info.get("imu_grade"):
            from nav.method2.config import load_imu_grade

            return np.asarray(load_imu_grade(str(info["imu_grade"]))["gyro_arw_deg_rth"], float), f"the grade {info['imu_grade']!r}"
        table = info.get("imu_noise")
        if isinstance(table, dict) and "random_walk_deg_rth" in (table.get("gyro") or {}):
            return np.abs(np.asarray(table["gyro"]["random_walk_deg_rth"], float)), "the dataset's imu_noise"
    except (ValueError, KeyError, TypeError):
        return None, ""
    return None, ""


# --------------------------------------------------------------------------- the whole check


def check(trial: Trial) -> Report:
    """Every check over a loaded trial (see the module docstring); the trial itself is not changed."""
    from nav.calibration import apply

    report = Report()
    trial = apply(trial)  # a calibration stored already is honoured: check what replay would see
    if len(trial.imu) < 100:
        report.summary["note"] = "no IMU stream: nothing is checked against it"
        _rates(trial, report)
        return report
    t0 = int(trial.imu.t_ns[0])
    _rates(trial, report)
    _lever_arms(trial, report)

    def corrected() -> Trial:
        return apply(trial, Report(findings=list(report.findings)).calibration())  # found so far, on the stored

    _span_units(trial, report)
    _angle_units(trial, report)
    work = corrected()
    ref = _reference(work)
    if ref is None:
        _imu_grade(work, report)
        report.summary["note"] = "no reference attitude (truth, heading or GNSS course): axes and clocks not checked"
        return report
    report.summary["reference"] = ref.stream
    # the reference's clock, roughly, first: from the best |correlation| of yaw increments over
    # the lag (blind to the gyro's sign, scale and unit, which the axis checks then find)
    coarse = _coarse_reference_lag(work, ref, t0)
    shifted = _Reference(ref.stream, ref.t_ns - round(coarse * 1e9), ref.roll, ref.pitch, ref.yaw, ref.v_n)
    _axis_checks(work, shifted, report, t0, "gyro")
    work = corrected()  # the accelerometers' reference velocity moves the GNSS antenna to the IMU with the gyro
    # the gyros' white noise on the samples as corrected so far: a unit or scale found is not noise (degrees
    # given as radians read 57 times the stated angle random walk)
    _imu_grade(work, report)
    shifted = _Reference(ref.stream, ref.t_ns - round(coarse * 1e9), ref.roll, ref.pitch, ref.yaw, ref.v_n)
    _axis_checks(work, _with_velocity(work, shifted, t0), report, t0, "accel")
    for step in (_ref_time_offset, _heading_time_offset, _dvl_time_offset, _lever_arm, _gnss_time_offset,
                 _dvl_mounting, _reference_consistency):
        work = corrected()
        ref = _reference(work)
        step(work, ref if step in (_ref_time_offset, _heading_time_offset) else _with_velocity(work, ref, t0), report, t0)
    # the truth's own uncertainty, once stored (check --apply), is a figure of the summary, not a finding again
    cal = trial.info.get("calibration") or {}
    report.findings = [f for f in report.findings
                       if not (f.correction and any(k in f.correction and set(f.correction[k]) <= set(cal.get(k) or {})
                                                    for k in ("reference", "imu_noise")))]
    return report


def _coarse_reference_lag(trial: Trial, ref: _Reference, t0: int) -> float:
    """How late the reference's stamps are (s), roughly: the lag of the best |correlation| of yaw increments with gyro z."""
    imu = trial.imu
    ti = _s(imu.t_ns, t0)
    tr = _s(ref.t_ns, t0)
    cum = _cumulative(ti, imu["omega_ib_b"][:, 2])
    dyaw = np.diff(ref.yaw)
    best = (0.0, 0.0)
    for lag in np.arange(-LAG_RANGE_S, LAG_RANGE_S + 1e-9, 0.02):
        tt = tr + lag
        ok = (tt[:-1] > ti[0]) & (tt[1:] < ti[-1])
        if ok.sum() < 10:
            continue
        d = np.diff(np.interp(tt, ti, cum))[ok]
        c = np.corrcoef(d, dyaw[ok])[0, 1] if np.std(d) > 0 and np.std(dyaw[ok]) > 0 else 0.0
        if abs(c) > abs(best[0]):
            best = (c, float(lag))
    return -best[1]
