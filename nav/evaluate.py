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
from nav.spill import release_mapped, unwrap_rows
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


def _baseline_errors(trace: Trace, ref_ned, rt, lat0, lon0, h0, outage_start_ns: int) -> dict:
    """Final and max horizontal error of a method's plain baseline track (``baseline/lat_rad``, ``lon_rad``), if any.

    A method may carry, beside its solution, the simplest navigation of the
    same data (Method 1: the gyro heading and the DVL velocity integrated, no
    ship model), so that the summary shows what its models gain.
    """
    if "baseline/lat_rad" not in trace or "baseline/lon_rad" not in trace:
        return {}
    lat_b, lon_b = trace["baseline/lat_rad"], trace["baseline/lon_rad"]
    t = lat_b.t_ns
    sel = (t >= outage_start_ns) & (t >= rt[0]) & (t <= rt[-1])
    if not sel.any():
        return {}
    ned = _ned(lat_b.values[sel], lon_b.values[sel], h0, lat0, lon0, h0)
    hor = np.hypot(ned[:, 0] - np.interp(t[sel], rt, ref_ned[:, 0]), ned[:, 1] - np.interp(t[sel], rt, ref_ned[:, 1]))
    return {"baseline_final_horizontal_error_m": float(hor[-1]), "baseline_max_horizontal_error_m": float(hor.max())}


def evaluate(trace: Trace, trial: Trial, outage_start_ns: int, put=None) -> dict:
    """Compare ``trace``'s solution with the reference; add error series to it; return the metrics.

    ``put`` (optional; the block replay's :meth:`nav.spill.Spill.put`): each series' arrays handed to it as
    they are added (on disk, the same values), the metrics taken from them before, so that a day's errors at
    the trace rate are not held in memory one after the other until the evaluation ends."""
    keep = put if put is not None else (lambda a: a)
    outage_start_ns = int(outage_start_ns)
    for name in ("solution/lat_rad", "solution/lon_rad"):
        if name not in trace:
            raise EvaluationError(f"{trace.method}: the trace has no {name}")
    lat_s, lon_s = trace["solution/lat_rad"], trace["solution/lon_rad"]
    hint = (trace["solution/heading_rad"].t_ns, trace["solution/heading_rad"].values) if "solution/heading_rad" in trace else None
    # the times the reference is interpolated to (a truth is computed at its rows around them only)
    at = [lat_s.t_ns, np.array([outage_start_ns])] + [trace[k].t_ns for k in (
        "baseline/lat_rad", "solution/heading_rad", "solution/speed_mps", "solution/roll_rad", "solution/pitch_rad")
        if k in trace]
    dvl_sp = dvl_speed(trial) if trial.has_truth else None
    release_mapped()          # what it read of the IMU rows on disk (the block replay's)
    if dvl_sp is not None:
        at.append(dvl_sp[0])
    ref = reference(trial, outage_start_ns, hint, at=at)
    release_mapped()
    unwrapped = bool(ref.get("heading_unwrapped"))
    rt = ref["t_ns"]
    t = lat_s.t_ns
    sel = (t >= outage_start_ns) & (t >= rt[0]) & (t <= rt[-1])
    if not sel.any():
        raise EvaluationError(f"{trace.method}: no solution epoch within the reference's span after the outage start")
    t = t[sel]
    # reference origin: the reference at the outage start
    t_org = max(outage_start_ns, int(rt[0]))
    lat0 = float(np.interp(t_org, rt, ref["lat"]))
    lon0 = float(np.interp(t_org, rt, ref["lon"]))
    h0 = float(np.interp(t_org, rt, ref["height"]))
    ref_ned = _ned(ref["lat"], ref["lon"], ref["height"], lat0, lon0, h0)
    ref_n = np.interp(t, rt, ref_ned[:, 0])
    ref_e = np.interp(t, rt, ref_ned[:, 1])
    ref["lat"] = ref["lon"] = ref["height"] = None     # read no more (a day's solution epochs: 7 MB a column)
    sol_ned = _ned(lat_s.values[sel], lon_s.values[sel], h0, lat0, lon0, h0)
    dn, de = sol_ned[:, 0] - ref_n, sol_ned[:, 1] - ref_e
    del sol_ned
    release_mapped()
    hor = np.hypot(dn, de)
    t = keep(t)
    trace.add("error/north_m", t, keep(dn), "m", role="error")
    trace.add("error/east_m", t, keep(de), "m", role="error")
    trace.add("error/horizontal_m", t, keep(hor), "m", role="error")
    trace.add("reference/ned_m", t, keep(np.column_stack([ref_n, ref_e])), "m", ("north", "east"),
              role="truth", of="position/ned_m" if "position/ned_m" in trace else None)
    baseline = _baseline_errors(trace, ref_ned, rt, lat0, lon0, h0, outage_start_ns)
    del ref_ned
    release_mapped()
    m: dict = {
        "reference": ref["kind"],
        "outage_s": (int(t[-1]) - outage_start_ns) * 1e-9,
        "final_horizontal_error_m": float(hor[-1]),
        "max_horizontal_error_m": float(hor.max()),
        **baseline,
        "p95_horizontal_error_m": float(np.percentile(hor, 95)),
        "final_north_error_m": float(dn[-1]),
        "final_east_error_m": float(de[-1]),
        "runtime_s": trace.summary.get("runtime_s"),
    }
    del dn, de, hor, ref_n, ref_e
    # heading
    m["max_heading_error_deg"] = None
    if "solution/heading_rad" in trace and ref["heading"] is not None:
        hs = trace["solution/heading_rad"]
        inside = (hs.t_ns >= t[0]) & (hs.t_ns <= t[-1])
        th = hs.t_ns[inside]
        hv = hs.values[inside]
        del inside
        if isinstance(ref["heading"], tuple):
            h_t, h_v = ref["heading"]
        else:
            h_t, h_v = rt, ref["heading"]
        if len(th) and len(h_t) > 1:
            if not (unwrapped and not isinstance(ref["heading"], tuple)):
                h_v = np.unwrap(h_v)         # what _interp_angle unwraps, once
            # over pieces of the epochs (np.interp's and wrap_pi's values are each epoch's own: the same bits)
            err = np.empty(len(th))
            for a in range(0, len(th), NED_PIECE_ROWS):
                b = a + NED_PIECE_ROWS
                err[a:b] = wrap_pi(hv[a:b] - _interp_angle(th[a:b], h_t, h_v, True))
            m["max_heading_error_deg"] = float(np.max(np.abs(err)) / DEG)
            trace.add("error/heading_rad", keep(th), keep(err), "rad", role="error")
            del err
        del th, hv
        release_mapped()
    # speed
    m["speed_error_sd_mps"] = m["speed_error_max_mps"] = m["dvl_speed_error_sd_mps"] = None
    if ref["speed"] is not None:
        sp_t = ref.get("speed_t", rt)
        if "solution/speed_mps" in trace:
            ss = trace["solution/speed_mps"]
            k = (ss.t_ns >= max(outage_start_ns, sp_t[0])) & (ss.t_ns <= sp_t[-1])
            if k.any():
                err = ss.values[k] - np.interp(ss.t_ns[k], sp_t, ref["speed"])
                m["speed_error_sd_mps"] = float(np.std(err))
                m["speed_error_max_mps"] = float(np.max(np.abs(err)))
                trace.add("error/speed_mps", keep(ss.t_ns[k]), keep(err), "m/s", role="error")
                del err
        dt_, dv_ = dvl_sp if dvl_sp is not None else dvl_speed(trial)
        k = (dt_ >= max(outage_start_ns, sp_t[0])) & (dt_ <= sp_t[-1])
        if k.any():
            err = dv_[k] - np.interp(dt_[k], sp_t, ref["speed"])
            m["dvl_speed_error_sd_mps"] = float(np.std(err))
            trace.add("error/dvl_speed_mps", keep(dt_[k]), keep(err), "m/s", role="error")
            del err
        release_mapped()
    # roll and pitch
    for axis in ("roll", "pitch"):
        key = f"solution/{axis}_rad"
        if key in trace and ref[axis] is not None:
            s_ = trace[key]
            a_t = ref.get("att_t", rt)
            k = (s_.t_ns >= max(outage_start_ns, a_t[0])) & (s_.t_ns <= a_t[-1])
            if k.any():
                err = wrap_pi(s_.values[k] - np.interp(s_.t_ns[k], a_t, ref[axis]))
                m[f"max_{axis}_error_deg"] = float(np.max(np.abs(err)) / DEG)
                trace.add(f"error/{axis}_rad", keep(s_.t_ns[k]), keep(err), "rad", role="error")
                del err
            release_mapped()
    for k, v in trace.summary.items():
        m.setdefault(k, v)
    m = {k: (_f(v) if isinstance(v, (float, np.floating)) else (int(v) if isinstance(v, np.integer) else v)) for k, v in m.items()}
    trace.summary.update({k: v for k, v in m.items() if k not in trace.summary})
    return m
