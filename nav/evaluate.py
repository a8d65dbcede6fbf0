"""Errors of a navigation trace against the trial's reference, and the summary metrics.

Interface (used by :mod:`nav.replay`; keep it stable)::

    evaluate(trace, trial, outage_start_ns) -> dict

Reference
    ``truth`` for simulated trials (``/truth/pose``, at the IMU, the reference
    point; a truth that is also the GNSS leg, ``gnss_from = "reference"``, sits
    at the GNSS mounting's point and is moved to the IMU, :func:`truth_at_imu`); otherwise RTK GNSS (fix quality RTK fixed or float) from the
    outage start on, moved from the antenna to the reference point with the
    mounting lever arm (``Trial.mounting["gnss"]``) and the attitude of the
    moment (the gyrocompass heading and the FOG roll and pitch when the trial
    has them, else the trace's own heading and a level ship). The reference
    heading is the truth yaw, else the gyrocompass; the reference speed is the
    truth's horizontal speed, else GNSS speed over ground moved to the
    reference point (``v_imu = v_ant - C_nb (omega x r)``).
Plane
    Positions are compared in the local tangent plane (NED) at the reference
    origin, the reference position at the outage start
    (:func:`nav.earth.lla_to_ned`).
Epochs
    The trace's solution epochs from the outage start on; the reference is
    interpolated to them (positions linearly in the plane, angles unwrapped).
    Solution epochs outside the reference's span are left out.

It adds to the trace: ``error/horizontal_m``, ``error/north_m``,
``error/east_m``, ``error/heading_rad``, ``error/speed_mps``,
``error/dvl_speed_mps`` (the DVL alone, at its pings, against the same
reference), ``error/roll_rad`` / ``error/pitch_rad`` (when the trace has
``solution/roll_rad`` / ``solution/pitch_rad``), and ``reference/*`` (the
reference track in the same plane, speed and heading) for viz.

Returns the metrics (JSON-able): ``final_horizontal_error_m``,
``max_horizontal_error_m``, ``p95_horizontal_error_m``, ``runtime_s``,
``final_north_error_m``, ``final_east_error_m``, ``max_heading_error_deg``,
``speed_error_sd_mps``, ``speed_error_max_mps``, ``dvl_speed_error_sd_mps``,
``outage_s``, ``max_roll_error_deg`` / ``max_pitch_error_deg`` when
available, ``reference`` ("truth" or "rtk-gnss"), merged with the method's
own ``trace.summary`` (its keys win only where evaluate has none).

The DVL-alone speed uses the trial's bottom-track pings with the mounting
misalignment and lever arm applied (the gyro's rate for omega x r), so that
both methods are compared with one and the same figure.
"""

from __future__ import annotations

import numpy as np

from nav.dataset import Trial
from nav.dvl_mount import dvl_velocity_at_reference, rate_at
from nav.mounting import device_mounting
from nav.rotations import euler_zyx_to_dcm
from nav.earth import lla_to_ned, ned_to_lla, wrap_pi
from nav.spill import release_mapped, rows_around, unwrap_rows
from nav.trace import Trace

DEG = np.pi / 180.0
RTK_QUALITIES = (4, 5)  # FixQuality RTK fixed, RTK float


class EvaluationError(Exception):
    """No reference to evaluate against (no truth, no RTK GNSS after the outage start)."""


def _interp_angle(t, tp, ang, unwrapped: bool = False):
    return wrap_pi(np.interp(t, tp, ang if unwrapped else np.unwrap(ang)))


#: the truth rows read a piece at a time when only some are kept (:func:`reference`'s ``at``)
TRUTH_PIECE_ROWS = 1 << 16


def bracket_rows(tp: np.ndarray, at: list) -> np.ndarray:
    """The rows of ``tp`` (sorted, strictly increasing) on either side of each time in ``at`` (arrays of times; the
    row itself for a time on a row), and its first and last: ``np.interp(x, tp[rows], fp[rows])`` is
    ``np.interp(x, tp, fp)``, bit for bit, for every such x (numpy's interp reads the two rows around x only,
    and its slope from them; at a row, that row's value)."""
    n = len(tp)
    if n < 3:
        return np.arange(n)
    mark = np.zeros(n + 1, bool)
    mark[[0, n - 1]] = True
    seen = set()
    for q in at:
        if id(q) in seen:             # series share their times
            continue
        seen.add(id(q))
        q = np.asarray(q)
        if q.size:
            j = np.clip(np.searchsorted(tp, q.ravel(), "right") - 1, 0, n - 2)
            mark[j] = True
            mark[(j + 1)[tp[j] != q.ravel()]] = True     # a time on a row reads that row only
    return np.flatnonzero(mark[:n])


def reference(trial: Trial, outage_start_ns: int, heading_hint: tuple[np.ndarray, np.ndarray] | None = None,
              at: list | None = None) -> dict:
    """The reference from the outage start on: dict of t_ns, lat, lon, height, heading (or None), speed, roll, pitch, kind.

    ``at`` (a list of arrays of times, ns): a truth reference only at its rows around those times
    (:func:`bracket_rows`; its heading already unwrapped, ``heading_unwrapped``), the values the
    interpolations to those times read, bit for bit: a day of a 100 Hz truth is not computed whole."""
    if trial.has_truth:
        tr = truth_at_imu(trial.truth, trial, device_mounting(trial, "gnss").lever_arm_b)
        tr = tr.between(outage_start_ns - 1_000_000_000, None)
        if at is not None:
            return _truth_at_rows(tr, bracket_rows(tr.t_ns, at))
        v = np.asarray(tr["v_n"], float)
        return {"kind": "truth", "t_ns": tr.t_ns, "lat": tr["lat_rad"], "lon": tr["lon_rad"], "height": tr["height_m"],
                "heading": tr["yaw_rad"], "speed": np.hypot(v[:, 0], v[:, 1]),
                "roll": tr.get("roll_rad"), "pitch": tr.get("pitch_rad")}
    fix = trial.gnss_fix.between(outage_start_ns - 1_000_000_000, None)
    if len(fix) == 0:
        raise EvaluationError("no reference: the trial has no truth and no GNSS after the outage start")
    rtk = np.isin(np.asarray(fix["quality"]), RTK_QUALITIES)
    fix = fix.slice(rtk)
    if len(fix) < 2:
        raise EvaluationError("no reference: no RTK (fixed or float) GNSS fix after the outage start")
    t = fix.t_ns
    hdg_s = trial.heading.between(outage_start_ns - 10_000_000_000, None) if len(trial.heading) else None
    if hdg_s is not None and len(hdg_s) > 1:
        valid = np.asarray(hdg_s["valid"], bool)
        heading_ref = _interp_angle(t, hdg_s.t_ns[valid], np.asarray(hdg_s["heading_rad"], float)[valid])
        heading_t, heading_v = hdg_s.t_ns[valid], np.asarray(hdg_s["heading_rad"], float)[valid]
    elif heading_hint is not None and len(heading_hint[0]) > 1:
        heading_ref = _interp_angle(t, *heading_hint)
        heading_t, heading_v = None, None
    else:
        heading_ref = np.zeros(len(t))
        heading_t, heading_v = None, None
    att = trial.attitude_ref
    if len(att) > 1:
        roll = np.interp(t, att.t_ns, att["roll_rad"])
        pitch = np.interp(t, att.t_ns, att["pitch_rad"])
    else:
        roll = pitch = np.zeros(len(t))
    r_ant = device_mounting(trial, "gnss").lever_arm_b
    lever_n = euler_zyx_to_dcm(roll, pitch, heading_ref) @ r_ant if np.any(r_ant) else np.zeros((len(t), 3))
    lat0, lon0, h0 = float(fix["lat_rad"][0]), float(fix["lon_rad"][0]), float(fix["height_m"][0])
    ned_ant = lla_to_ned(fix["lat_rad"], fix["lon_rad"], fix["height_m"], lat0, lon0, h0)
    lat, lon, hgt = ned_to_lla(ned_ant - lever_n, lat0, lon0, h0)
    out = {"kind": "rtk-gnss", "t_ns": t, "lat": lat, "lon": lon, "height": hgt,
           "heading": None if heading_t is None else (heading_t, heading_v),
           "speed": None, "roll": None, "pitch": None}
    vel = trial.gnss_vel.between(outage_start_ns - 1_000_000_000, None)
    if len(vel) > 1:
        v = np.asarray(vel["v_n"], float)
        hd = _interp_angle(vel.t_ns, t, heading_ref) if len(t) > 1 else np.zeros(len(vel))
        w = rate_at(trial.imu.t_ns, np.asarray(trial.imu["omega_ib_b"], float), vel.t_ns) if len(trial.imu) else np.zeros((len(vel), 3))
        wxr_b = np.cross(w, r_ant)
        c, s = np.cos(hd), np.sin(hd)
        wxr_n = np.column_stack([c * wxr_b[:, 0] - s * wxr_b[:, 1], s * wxr_b[:, 0] + c * wxr_b[:, 1]])
        v_imu = v[:, :2] - wxr_n
        out["speed_t"] = vel.t_ns
        out["speed"] = np.hypot(v_imu[:, 0], v_imu[:, 1])
    if len(att) > 1:
        out["att_t"], out["roll"], out["pitch"] = att.t_ns, np.asarray(att["roll_rad"], float), np.asarray(att["pitch_rad"], float)
    return out


def _truth_at_rows(tr, rows: np.ndarray) -> dict:
    """:func:`reference` of the truth ``tr`` at its ``rows`` (sorted): every column but the heading taken at the
    rows (each value a row's own), the heading unwrapped over every row (a running sum) piece by piece; each
    piece's values written into arrays of the rows' length (no list of pieces joined at the end: that held
    every column twice), the speed taken from a piece's velocity at once (elementwise: the same bits)."""
    n = len(rows)
    cols = [c for c in ("lat_rad", "lon_rad", "height_m", "roll_rad", "pitch_rad") if c in tr]

    def empty(a):
        a = np.asarray(a[:1])
        return np.empty((n,) + a.shape[1:], a.dtype)

    got = {c: empty(tr[c]) for c in cols}
    t_ns = np.empty(n, tr.t_ns.dtype)
    heading = np.empty(n)
    speed = np.empty(n)
    yaw, carry, k = tr["yaw_rad"], None, 0
    for a in range(0, len(yaw), TRUTH_PIECE_ROWS):
        b, lo = min(a + TRUTH_PIECE_ROWS, len(yaw)), max(a - 1, 0)
        r = rows[(rows >= a) & (rows < b)]
        m = k + len(r)
        for c in cols:
            got[c][k:m] = tr[c][r]
        t_ns[k:m] = tr.t_ns[r]
        v = np.asarray(tr["v_n"][r], float).reshape(len(r), -1)
        speed[k:m] = np.hypot(v[:, 0], v[:, 1])
        # the piece and the row before it, np.unwrap's running sum of corrections carried from there
        up, carry = unwrap_rows(np.asarray(yaw[lo:b], float), carry=carry, with_carry=True)
        heading[k:m] = up[r - lo]
        k = m
        release_mapped()          # a truth on disk (the block replay's): the pages of this piece let go
    return {"kind": "truth", "t_ns": t_ns, "lat": got["lat_rad"], "lon": got["lon_rad"],
            "height": got["height_m"], "heading": heading, "heading_unwrapped": True,
            "speed": speed, "roll": got.get("roll_rad"), "pitch": got.get("pitch_rad")}


def truth_at_imu(truth, trial, r_ant):
    """The truth moved to the IMU when the trial's GNSS is its reference (``gnss_from = "reference"``), else as it is.

    A trial whose GNSS leg is the reference itself (A-KIT's) has its truth at
    the point the GNSS mounting names: a method, told the reference sits at
    ``r_ant`` (m, b) from the IMU, estimates the IMU's position and velocity,
    so the truth is moved the same way, for the errors (:func:`reference`)
    and Method 2's NEES (``p_imu = p_ref - C_nb r``,
    ``v_imu = v_ref - d(C_nb r)/dt``) before the two are compared.
    """
    from nav import earth
    from nav.dataset import Stream
    from nav.strapdown import quat_to_dcm as q2c

    r = np.asarray(r_ant if r_ant is not None else np.zeros(3), float)
    if (getattr(trial, "info", None) or {}).get("gnss_from") != "reference" or not np.any(r):
        return truth
    if "q_nb_wxyz" in truth:
        la = np.array([q2c(np.asarray(q, float)) @ r for q in truth["q_nb_wxyz"]])   # (N, 3) NED m
    else:
        zeros = np.zeros(len(truth))
        C_nb = euler_zyx_to_dcm(np.asarray(truth.get("roll_rad", zeros), float), np.asarray(truth.get("pitch_rad", zeros), float),
                                np.asarray(truth["yaw_rad"], float))
        la = C_nb @ r
    t = truth.t_ns.astype(float) * 1e-9
    dla = np.gradient(la, t, axis=0) if len(t) > 1 else np.zeros_like(la)
    lat, h = np.asarray(truth["lat_rad"], float), np.asarray(truth["height_m"], float)
    R_N, R_E = earth.radii(lat)
    out = Stream(truth)
    out["lat_rad"] = lat - la[:, 0] / (R_N + h)
    out["lon_rad"] = np.asarray(truth["lon_rad"], float) - la[:, 1] / ((R_E + h) * np.cos(lat))
    out["height_m"] = h + la[:, 2]
    out["v_n"] = np.asarray(truth["v_n"], float) - dla
    return out


def dvl_speed(trial: Trial, device: str = "dvl") -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed (m/s) of the reference point from the DVL alone, at its bottom-lock pings: (t_ns, speed)."""
    dvl = trial.dvl
    if len(dvl) == 0 or len(trial.imu) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    ok = np.asarray(dvl["bottom_lock"], bool) & np.all(np.isfinite(np.asarray(dvl["v_d"], float)), axis=1)
    m = device_mounting(trial, device)
    r, C_bd = m.lever_arm_b, m.C_b_device
    t = dvl.t_ns[ok]
    v = dvl_velocity_at_reference(np.asarray(dvl["v_d"], float)[ok],
                                  rate_at(trial.imu.t_ns, np.asarray(trial.imu["omega_ib_b"], float), t), C_bd, r)
    return t, np.hypot(v[:, 0], v[:, 1])


#: the rows of a piece of :func:`_ned` (its temporaries: about ten arrays of a piece)
NED_PIECE_ROWS = 1 << 16


def _ned(lat, lon, height, lat0, lon0, h0) -> np.ndarray:
    """:func:`nav.earth.lla_to_ned` over pieces of ``NED_PIECE_ROWS`` points (the same bits: each point's
    coordinates are its own), so that a day's 10 Hz epochs cost a piece's temporaries; ``height`` an array
    or one value."""
    n = len(lat)
    if n <= NED_PIECE_ROWS:
        return lla_to_ned(lat, lon, height, lat0, lon0, h0)
    out = np.empty((n, 3))
    one = np.ndim(height) == 0
    for a in range(0, n, NED_PIECE_ROWS):
        b = a + NED_PIECE_ROWS
        out[a:b] = lla_to_ned(lat[a:b], lon[a:b], height if one else height[a:b], lat0, lon0, h0)
        release_mapped()          # a solution on disk (the block replay's): the pages of this piece let go
    return out


def _f(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _span(t: np.ndarray, lo, hi) -> slice:
    """The rows of the sorted times ``t`` with ``lo <= t <= hi`` (what the mask ``(t >= lo) & (t <= hi)``
    selects, as a view: a trace's series are in time order)."""
    return slice(int(np.searchsorted(t, lo, "left")), int(np.searchsorted(t, hi, "right")))


def _column(store):
    """A column of ``store`` (on disk past its limit), or one growing in memory without a store."""
    from nav.spill import Spill

    return (store if store is not None else Spill(None)).column()


class _Unwrapped:
    """``np.unwrap`` of a column over all its rows (the truth's yaw), bit for bit, computed piece by piece in
    order as rows are asked for (:func:`nav.spill.unwrap_rows`, its running sum carried); the last piece kept
    (with the row before it), so that rows asked in non-decreasing order cost one piece's memory."""

    def __init__(self, p):
        self.p = p
        self._restart()

    def _restart(self) -> None:
        self.lo = self.end = 0
        self.up = self.carry = None

    def at(self, rows: np.ndarray) -> np.ndarray:
        if self.up is not None and len(rows) and rows[0] < self.lo:   # asked backwards: from the start again
            self._restart()
        out = np.empty(len(rows))
        k = 0
        while k < len(rows):
            if self.up is not None:
                m = int(np.searchsorted(rows, self.end, "left"))
                out[k:m] = self.up[rows[k:m] - self.lo]
                k = m
                if k == len(rows):
                    break
            a = self.end
            b, lo = min(a + TRUTH_PIECE_ROWS, len(self.p)), max(a - 1, 0)
            # the piece and the row before it, np.unwrap's running sum of corrections carried from there
            self.up, self.carry = unwrap_rows(np.asarray(self.p[lo:b], float), carry=self.carry, with_carry=True)
            self.lo, self.end = lo, b
            release_mapped()
        return out


class _TruthReference:
    """The truth from the outage start on, read only at the rows around the epochs of each piece asked for
    (:func:`bracket_rows`): ``np.interp`` of its values there is the interpolation of the whole truth, bit for
    bit, and a day of a 100 Hz truth is never computed whole (each row's value is its own: the plane
    coordinates elementwise, the heading unwrapped over every row by :class:`_Unwrapped`)."""

    kind = "truth"

    def __init__(self, trial: Trial, outage_start_ns: int):
        tr = truth_at_imu(trial.truth, trial, device_mounting(trial, "gnss").lever_arm_b)
        self.tr = tr.between(outage_start_ns - 1_000_000_000, None)
        self.t = self.tr.t_ns
        if len(self.t) == 0:
            raise EvaluationError("no reference: the truth ends before the outage start")
        self.first_ns, self.last_ns = int(self.t[0]), int(self.t[-1])
        self.has_heading = len(self.t) > 1
        self.has_speed = True
        self.has = {axis: f"{axis}_rad" in self.tr for axis in ("roll", "pitch")}
        self._yaw = _Unwrapped(self.tr["yaw_rad"])
        self.origin = None

    def _rows(self, q) -> np.ndarray:
        near = rows_around(self.t, q[0], q[-1])
        return bracket_rows(self.t[near], [q]) + near.start

    def _at(self, q, column: str):
        r = self._rows(q)
        return np.interp(q, self.t[r], self.tr[column][r])

    def set_origin(self, t_ns: int) -> tuple[float, float, float]:
        q = np.array([t_ns])
        self.origin = tuple(float(self._at(q, c)[0]) for c in ("lat_rad", "lon_rad", "height_m"))
        return self.origin

    def ned(self, q) -> tuple[np.ndarray, np.ndarray]:
        """North and east (m) in the plane at the origin, at the sorted times ``q``."""
        r = self._rows(q)
        ned = lla_to_ned(self.tr["lat_rad"][r], self.tr["lon_rad"][r], self.tr["height_m"][r], *self.origin)
        tp = self.t[r]
        return np.interp(q, tp, ned[:, 0]), np.interp(q, tp, ned[:, 1])

    def heading(self, q) -> np.ndarray:
        """The heading at ``q``, interpolated unwrapped (rad, wrapped by the caller)."""
        r = self._rows(q)
        return np.interp(q, self.t[r], self._yaw.at(r))

    def speed(self, q) -> np.ndarray:
        r = self._rows(q)
        v = np.asarray(self.tr["v_n"][r], float).reshape(len(r), -1)
        return np.interp(q, self.t[r], np.hypot(v[:, 0], v[:, 1]))

    def speed_span(self) -> tuple[int, int]:
        return self.first_ns, self.last_ns

    def angle(self, axis: str, q) -> np.ndarray:
        return self._at(q, f"{axis}_rad")

    def angle_span(self, axis: str) -> tuple[int, int]:
        return self.first_ns, self.last_ns


class _ArraysReference:
    """A reference held whole (:func:`reference`'s arrays: the RTK GNSS of a real trial, a few hertz), asked as
    :class:`_TruthReference` is."""

    def __init__(self, ref: dict):
        self.ref, self.kind, self.t = ref, ref["kind"], ref["t_ns"]
        self.first_ns, self.last_ns = int(self.t[0]), int(self.t[-1])
        h = ref["heading"]
        self._heading = None if h is None else (h[0], np.unwrap(h[1]))   # what _interp_angle unwraps, once
        self.has_heading = self._heading is not None and len(self._heading[0]) > 1
        self.has_speed = ref["speed"] is not None
        self.has = {axis: ref[axis] is not None for axis in ("roll", "pitch")}
        self.origin = self._ned = None

    def set_origin(self, t_ns: int) -> tuple[float, float, float]:
        self.origin = tuple(float(np.interp(t_ns, self.t, self.ref[c])) for c in ("lat", "lon", "height"))
        self._ned = _ned(self.ref["lat"], self.ref["lon"], self.ref["height"], *self.origin)
        return self.origin

    def ned(self, q):
        return np.interp(q, self.t, self._ned[:, 0]), np.interp(q, self.t, self._ned[:, 1])

    def heading(self, q):
        return np.interp(q, *self._heading)

    def speed(self, q):
        return np.interp(q, self.ref.get("speed_t", self.t), self.ref["speed"])

    def speed_span(self):
        t = self.ref.get("speed_t", self.t)
        return int(t[0]), int(t[-1])

    def angle(self, axis, q):
        return np.interp(q, self.ref.get("att_t", self.t), self.ref[axis])

    def angle_span(self, axis):
        t = self.ref.get("att_t", self.t)
        return int(t[0]), int(t[-1])


def _pieces(n: int):
    for a in range(0, n, NED_PIECE_ROWS):
        yield a, min(a + NED_PIECE_ROWS, n)


def _errors_over(trace: Trace, name: str, t, values, err_of, unit: str, store) -> np.ndarray | None:
    """``err_of(times, values)`` over pieces of the epochs ``t`` (a view) into one column added to the trace as
    ``name`` (the times as they are, on disk when ``store`` puts them there); the column, None if no epoch."""
    if len(t) == 0:
        return None
    col = _column(store)
    for a, b in _pieces(len(t)):
        col.add(err_of(t[a:b], values[a:b]))
        release_mapped()
    err = col.whole()
    trace.add(name, store.put(t) if store is not None else t, err, unit, role="error")
    return err


def _max_abs(a: np.ndarray) -> float:
    """``np.max(np.abs(a))``, a piece of ``a`` at a time (a maximum is exact, a NaN carried: the same value)."""
    out = float(np.max([np.max(np.abs(a[i:j])) for i, j in _pieces(len(a))]))
    release_mapped()
    return out


def _baseline_errors(trace: Trace, ref, lat0, lon0, h0, outage_start_ns: int) -> dict:
    """Final and max horizontal error of a method's plain baseline track (``baseline/lat_rad``, ``lon_rad``), if any.

    A method may carry, beside its solution, the simplest navigation of the
    same data (Method 1: the gyro heading and the DVL velocity integrated, no
    ship model), so that the summary shows what its models gain.
    """
    if "baseline/lat_rad" not in trace or "baseline/lon_rad" not in trace:
        return {}
    lat_b, lon_b = trace["baseline/lat_rad"], trace["baseline/lon_rad"]
    span = _span(lat_b.t_ns, max(outage_start_ns, ref.first_ns), ref.last_ns)
    t, lat, lon = lat_b.t_ns[span], lat_b.values[span], lon_b.values[span]
    if len(t) == 0:
        return {}
    worst, final = [], None
    for a, b in _pieces(len(t)):
        ned = lla_to_ned(lat[a:b], lon[a:b], h0, lat0, lon0, h0)
        ref_n, ref_e = ref.ned(t[a:b])
        hor = np.hypot(ned[:, 0] - ref_n, ned[:, 1] - ref_e)
        worst.append(hor.max())
        final = float(hor[-1])
        release_mapped()
    return {"baseline_final_horizontal_error_m": final, "baseline_max_horizontal_error_m": float(np.max(worst))}


def evaluate(trace: Trace, trial: Trial, outage_start_ns: int, store=None) -> dict:
    """Compare ``trace``'s solution with the reference; add error series to it; return the metrics.

    Every series is computed over pieces of its epochs (``NED_PIECE_ROWS``), the truth read at the rows
    around each piece only (:class:`_TruthReference`): the values are the whole computation's, bit for bit.
    ``store`` (optional; the block replay's :class:`nav.spill.Spill`): each series written into a column of
    it as its pieces come (on disk past its limit), the metrics taken from the columns, so that a day's
    errors at the trace rate are not held in memory; without it, in memory."""
    outage_start_ns = int(outage_start_ns)
    for name in ("solution/lat_rad", "solution/lon_rad"):
        if name not in trace:
            raise EvaluationError(f"{trace.method}: the trace has no {name}")
    lat_s, lon_s = trace["solution/lat_rad"], trace["solution/lon_rad"]
    if trial.has_truth:
        ref = _TruthReference(trial, outage_start_ns)
    else:
        hint = (trace["solution/heading_rad"].t_ns, trace["solution/heading_rad"].values) if "solution/heading_rad" in trace else None
        ref = _ArraysReference(reference(trial, outage_start_ns, hint))
    release_mapped()
    span = _span(lat_s.t_ns, max(outage_start_ns, ref.first_ns), ref.last_ns)
    t, lat, lon = lat_s.t_ns[span], lat_s.values[span], lon_s.values[span]
    if len(t) == 0:
        raise EvaluationError(f"{trace.method}: no solution epoch within the reference's span after the outage start")
    # reference origin: the reference at the outage start
    lat0, lon0, h0 = ref.set_origin(max(outage_start_ns, ref.first_ns))
    cols = [_column(store) for _ in range(4)]      # north, east, horizontal, the reference's (north, east)
    for a, b in _pieces(len(t)):
        ref_n, ref_e = ref.ned(t[a:b])
        sol_ned = lla_to_ned(lat[a:b], lon[a:b], h0, lat0, lon0, h0)
        dn, de = sol_ned[:, 0] - ref_n, sol_ned[:, 1] - ref_e
        for col, x in zip(cols, (dn, de, np.hypot(dn, de), np.column_stack([ref_n, ref_e]))):
            col.add(x)
        del sol_ned, dn, de, ref_n, ref_e
        release_mapped()
    dn, de, hor, ref_ne = (c.whole() for c in cols)
    t_keep = store.put(t) if store is not None else t
    trace.add("error/north_m", t_keep, dn, "m", role="error")
    trace.add("error/east_m", t_keep, de, "m", role="error")
    trace.add("error/horizontal_m", t_keep, hor, "m", role="error")
    trace.add("reference/ned_m", t_keep, ref_ne, "m", ("north", "east"),
              role="truth", of="position/ned_m" if "position/ned_m" in trace else None)
    del ref_ne
    baseline = _baseline_errors(trace, ref, lat0, lon0, h0, outage_start_ns)
    m: dict = {
        "reference": ref.kind,
        "outage_s": (int(t[-1]) - outage_start_ns) * 1e-9,
        "final_horizontal_error_m": float(hor[-1]),
        "max_horizontal_error_m": _max_abs(hor),
        **baseline,
        "p95_horizontal_error_m": float(np.percentile(hor, 95)),
        "final_north_error_m": float(dn[-1]),
        "final_east_error_m": float(de[-1]),
        "runtime_s": trace.summary.get("runtime_s"),
    }
    del dn, de, hor
    release_mapped()
    # heading
    m["max_heading_error_deg"] = None
    if "solution/heading_rad" in trace and ref.has_heading:
        hs = trace["solution/heading_rad"]
        inside = _span(hs.t_ns, int(t[0]), int(t[-1]))
        err = _errors_over(trace, "error/heading_rad", hs.t_ns[inside], hs.values[inside],
                           lambda q, v: wrap_pi(v - wrap_pi(ref.heading(q))), "rad", store)
        if err is not None:
            m["max_heading_error_deg"] = _max_abs(err) / DEG
        del err
    # speed
    m["speed_error_sd_mps"] = m["speed_error_max_mps"] = m["dvl_speed_error_sd_mps"] = None
    if ref.has_speed:
        lo, hi = ref.speed_span()
        lo = max(outage_start_ns, lo)
        if "solution/speed_mps" in trace:
            ss = trace["solution/speed_mps"]
            k = _span(ss.t_ns, lo, hi)
            err = _errors_over(trace, "error/speed_mps", ss.t_ns[k], ss.values[k], lambda q, v: v - ref.speed(q),
                               "m/s", store)
            if err is not None:
                m["speed_error_sd_mps"] = float(np.std(err))
                m["speed_error_max_mps"] = _max_abs(err)
            del err
        dt_, dv_ = dvl_speed(trial)
        release_mapped()          # what it read of the IMU rows on disk (the block replay's)
        k = _span(dt_, lo, hi)
        err = _errors_over(trace, "error/dvl_speed_mps", dt_[k], dv_[k], lambda q, v: v - ref.speed(q), "m/s", store)
        if err is not None:
            m["dvl_speed_error_sd_mps"] = float(np.std(err))
        del err
        release_mapped()
    # roll and pitch
    for axis in ("roll", "pitch"):
        key = f"solution/{axis}_rad"
        if key in trace and ref.has[axis]:
            s_ = trace[key]
            lo, hi = ref.angle_span(axis)
            k = _span(s_.t_ns, max(outage_start_ns, lo), hi)
            err = _errors_over(trace, f"error/{axis}_rad", s_.t_ns[k], s_.values[k],
                               lambda q, v, axis=axis: wrap_pi(v - ref.angle(axis, q)), "rad", store)
            if err is not None:
                m[f"max_{axis}_error_deg"] = _max_abs(err) / DEG
            del err
            release_mapped()
    for k, v in trace.summary.items():
        m.setdefault(k, v)
    m = {k: (_f(v) if isinstance(v, (float, np.floating)) else (int(v) if isinstance(v, np.integer) else v)) for k, v in m.items()}
    trace.summary.update({k: v for k, v in m.items() if k not in trace.summary})
    return m
