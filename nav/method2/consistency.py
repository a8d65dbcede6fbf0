"""Consistency of Method 2 against truth: NEES of the navigation and INS states (Bar-Shalom et al. 5.4.2).

The method never sees truth; the replay runner calls :func:`evaluate_consistency`
with the full trial after ``nav.evaluate``.

Epochs: the truth's own. The estimate is interpolated to them from the
filter's output epochs (``output_hz``: linear in position, velocity and
biases, attitude angles unwrapped), its covariance linearly between the
full covariances recorded after each DVL epoch (a convex combination of two
covariances is one). Taking the nearest snapshot to a truth epoch instead,
as this did before, compared states up to half a truth interval apart: on a
trial whose truth comes at 1 Hz (A-KIT) that is half a second of a turn, a
degree of heading against a FOG's 0.1 deg sd.
"""

from __future__ import annotations

import numpy as np

from nav import earth
from nav.error_model import STATE_NAMES
from nav.kalman import chi2_bounds
from nav.spill import release_mapped, rows_around, unwrap_rows
from nav.evaluate import truth_at_imu  # noqa: F401  (its home is nav.evaluate: both methods' errors use it)
from nav.trace import Trace


def _nearest(t_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    k = np.clip(np.searchsorted(t_src, t_query), 1, len(t_src) - 1)
    return np.where(np.abs(t_src[k - 1] - t_query) <= np.abs(t_src[k] - t_query), k - 1, k)


def error_state_against_truth(t_ns, nav, q_nb, truth, imu_truth=None, C_bs=None):
    """True-minus-estimate error state (N, 9) or (N, 15) in the filter's convention (nav.error_model).

    ``nav`` (N, >=9): lat, lon, h, v_n (3), gyro bias (3), accel bias (3)...; ``q_nb`` (N, 4) the
    estimated attitude as ``q_nb_wxyz``, or (N, 3, 3) as ``C_nb``.
    Attitude error from ``C_true C_est^T = I + [phi x]``; position in NED metres. ``C_bs`` (3, 3): the
    IMU case s rotated from the truth's body frame (``v_b = C_bs v_s``), when the truth knows one: the filter
    estimates the attitude of the frame its IMU measures in, so ``C_true = C_nb_truth C_bs``.
    """

    k = _nearest(truth.t_ns, t_ns)
    lat_t, lon_t, h_t = truth["lat_rad"][k], truth["lon_rad"][k], truth["height_m"][k]
    R_N, R_E = earth.radii(nav[:, 0])
    e = np.zeros((len(t_ns), 15 if imu_truth else 9))
    q_nb = np.asarray(q_nb, float)
    C_est = q_nb if q_nb.ndim == 3 else _dcms(q_nb)
    C_true = _dcms(np.asarray(truth["q_nb_wxyz"], float)[k])
    if C_bs is not None:
        C_true = C_true @ C_bs
    E = C_true @ np.swapaxes(C_est, 1, 2)
    e[:, 0:3] = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1)
    e[:, 3:6] = truth["v_n"][k] - nav[:, 3:6]
    e[:, 6] = (lat_t - nav[:, 0]) * (R_N + nav[:, 2])
    e[:, 7] = earth.wrap_pi(lon_t - nav[:, 1]) * (R_E + nav[:, 2]) * np.cos(nav[:, 0])
    e[:, 8] = -(h_t - nav[:, 2])
    if imu_truth:
        kb = _nearest(imu_truth.t_ns, t_ns)
        e[:, 9:12] = imu_truth["gyro_bias_b"][kb] - nav[:, 6:9]
        e[:, 12:15] = imu_truth["accel_bias_b"][kb] - nav[:, 9:12]
    return e


def _dcms(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``C_nb`` of (N, 4) ``q_nb_wxyz``: :func:`nav.strapdown.quat_to_dcm` row by row, at once."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)], axis=1),
        np.stack([2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)], axis=1),
        np.stack([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)], axis=1),
    ], axis=1)


def nees_against_truth(t_ns, nav, q_nb, P, truth, imu_truth=None, C_bs=None):
    """NEES of the 9 navigation states and, with IMU-error truth, of the 15 INS states.

    Bar-Shalom et al. section 5.4.2; its mean is the number of states for a
    consistent filter. Returns ``(nees_nav (N,), nees_15 (N,) or None, z (N, 9 or 15))``
    with ``z`` each state's error over its sd.
    """
    from nav.kalman import nees

    e = error_state_against_truth(t_ns, nav, q_nb, truth, imu_truth, C_bs)
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(P[:, :15, :15].reshape(len(P), -1)), axis=1)
    nn = np.full(len(t_ns), np.nan)
    nn[ok] = nees(e[ok, :9], P[ok, :9, :9])
    nf = None
    if imu_truth:
        nf = np.full(len(t_ns), np.nan)
        nf[ok] = nees(e[ok, :15], P[ok, :15, :15])
    m = e.shape[1]
    z = e / np.sqrt(np.maximum(np.diagonal(P[:, :m, :m], axis1=1, axis2=2), 1e-300))
    return nn, nf, z


def _interp_columns(t, tp, x):
    """Each column of ``x`` (N, k) at ``t``, linearly (``tp`` increasing)."""
    return np.column_stack([np.interp(t, tp, x[:, j]) for j in range(x.shape[1])])


def _interp_covariance(t, tp, P):
    """(M, n, n) covariances at ``t``: linear between the two recorded at ``tp`` around each (clamped at the ends)."""
    k = np.clip(np.searchsorted(tp, t, side="right"), 1, len(tp) - 1)
    if len(tp) == 1:
        return np.repeat(P[:1], len(t), axis=0)
    t0, t1 = tp[k - 1].astype(float), tp[k].astype(float)
    w = np.clip((t.astype(float) - t0) / np.maximum(t1 - t0, 1.0), 0.0, 1.0)[:, None, None]
    return (1.0 - w) * P[k - 1] + w * P[k]


def estimate_at(t_ns, inp, unwrapped=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's estimate at ``t_ns`` (inside the output and snapshot spans): ``(nav (M, 12), C_nb (M, 3, 3), P (M, 21, 21))``.

    ``nav``: lat, lon, h, v_n (3), gyro bias (3), accel bias (3), as
    :func:`error_state_against_truth` reads it. ``unwrapped``: the output attitude (roll, pitch, yaw) unwrapped
    over the whole run (``np.unwrap(inp["out_nav"][:, 6:9], axis=0)``), when the caller asks for many pieces.
    Only the output rows around ``t_ns`` are read (np.interp between the same two rows: the same numbers as
    over the whole run).
    """
    from nav.rotations import euler_zyx_to_dcm

    to, xo = inp["out_t_ns"], inp["out_nav"]
    if unwrapped is None:
        unwrapped = np.unwrap(xo[:, 6:9], axis=0)
    rows = slice(None)
    if len(t_ns):
        rows = rows_around(to, np.min(t_ns), np.max(t_ns))
    to = to[rows]
    nav = np.empty((len(t_ns), 12))
    nav[:, 0:6] = _interp_columns(t_ns, to, xo[rows, 0:6])
    nav[:, 6:12] = _interp_columns(t_ns, to, inp["out_xe"][rows, 0:6])
    ang = _interp_columns(t_ns, to, unwrapped[rows])
    C_nb = euler_zyx_to_dcm(ang[:, 0], ang[:, 1], ang[:, 2])
    return nav, C_nb, _interp_covariance(t_ns, inp["t_ns"], inp["P"])


def imu_case_mounting(trial) -> np.ndarray | None:
    """``C_bs`` (3, 3) of the IMU case from the truth's body frame, when the trial's truth metadata has one, else None.

    A simulated IMU strapped on by eye (``imu.mounting_misalignment_deg``)
    measures in its case frame s, which no dataset mounting carries: the
    filter's attitude is that of s, the truth's that of the ship. Compared
    as they were, tokyo-bay's 0.3-0.5 deg put the tilt's normalized errors
    at 230-290 (NEES nav 1013 on seed 1; 86 with the mounting taken into
    account).
    """
    from nav.rotations import euler_zyx_to_dcm

    model = (getattr(trial, "info", None) or {}).get("imu_error_model") or {}
    mis = model.get("mounting_misalignment_rad")
    if mis is None:
        return None
    mis = np.asarray(mis, dtype=float)
    if mis.shape != (3,) or not np.any(mis):
        return None
    return euler_zyx_to_dcm(mis[0], mis[1], mis[2])


def truth_covariance(truth, trial, t_ns, outage_start_ns=None, time_sd_s=0.0, velocity_sd_mps=0.0):
    """The truth's own error covariance (N, 9, 9) at ``t_ns`` in the error state's order, from its stated uncertainty.

    A reference that is a measurement (A-KIT's post-processed INS) has
    errors of its own, and the NEES of a filter against it is
    ``e' (P + P_truth)^-1 e`` (Bar-Shalom et al. 5.4.2 assume a perfect
    truth). ``seatrial check`` measures two, from the data alone (not from
    any filter's errors), and ``--apply`` stores them
    (``calibration.reference``):

    - ``time_sd_s``: its time tags wander that much about its clock, so each
      epoch's states are off by their rate of change times it:
      ``sd_t^2 x_dot x_dot'`` with ``x_dot`` = (attitude rate in n from the
      gyro and the truth's attitude, the truth's acceleration, its velocity);
    - ``velocity_sd_mps``: its position drifts from its own integrated
      velocity by that much; which of the two is off the data cannot say, so
      both are allowed for: ``v^2`` on the horizontal velocity and
      ``(v tau)^2`` on the horizontal position, ``tau`` the time since the
      outage start (before it the filter is tied to the reference).
    """
    from nav.dvl_mount import rate_at
    from nav.rotations import euler_zyx_to_dcm

    n = len(t_ns)
    Pt = np.zeros((n, 9, 9))
    if n == 0 or (time_sd_s <= 0 and velocity_sd_mps <= 0):
        return Pt
    tt = truth.t_ns
    k = _nearest(tt, t_ns)
    if time_sd_s > 0:
        ts = (tt - tt[0]).astype(float) * 1e-9
        v = np.asarray(truth["v_n"], float)
        a = np.gradient(v, ts, axis=0) if len(ts) > 1 else np.zeros_like(v)
        zeros = np.zeros(len(tt))
        C = euler_zyx_to_dcm(np.asarray(truth.get("roll_rad", zeros), float)[k],
                             np.asarray(truth.get("pitch_rad", zeros), float)[k], np.asarray(truth["yaw_rad"], float)[k])
        imu = trial.imu
        w = rate_at(imu.t_ns, np.asarray(imu["omega_ib_b"], float), t_ns) if len(imu) else np.zeros((n, 3))
        xdot = np.column_stack([np.einsum("kij,kj->ki", C, w), a[k], v[k]])
        Pt += time_sd_s ** 2 * xdot[:, :, None] * xdot[:, None, :]
    if velocity_sd_mps > 0:
        tau = np.zeros(n) if outage_start_ns is None else np.maximum(t_ns - outage_start_ns, 0) * 1e-9
        for i in (3, 4):
            Pt[:, i, i] += velocity_sd_mps ** 2
        for i in (6, 7):
            Pt[:, i, i] += (velocity_sd_mps * tau) ** 2
    return Pt


#: NEES is evaluated at the truth's epochs, at most one in each NEES_EPOCH_NS
NEES_EPOCH_NS = 1_000_000_000
#: epochs whose NEES is computed together (memory: their interpolated covariances and the truth rows around
#: them, about 100 MB at 4096 epochs of a 100 Hz truth; every figure is a row's own: the same at any piece size)
NEES_PIECE = 4096


def nees_epochs(t_ns: np.ndarray, lo: int, hi: int, rows: int = 1 << 20) -> np.ndarray:
    """The truth epochs the NEES is evaluated at: those of ``t_ns`` within [lo, hi], at most one a second (the
    first of each ``NEES_EPOCH_NS`` from the first): NEES ten times a second is the same statistic (its samples
    are correlated over far longer) at ten times the cost (1.1 s of a 70-min replay). Read ``rows`` at a time
    (a day of a 100 Hz truth is 8.6 million epochs: the masks and seconds of all of them at once, 200 MB)."""
    kept, t0, last = [], None, None
    for a in range(0, len(t_ns), rows):
        t = np.asarray(t_ns[a:a + rows])
        t = t[(t >= lo) & (t <= hi)]
        if not len(t):
            continue
        if t0 is None:
            t0 = t[0]
        sec = (t - t0) // NEES_EPOCH_NS
        first = np.r_[sec[0] != last if last is not None else True, sec[1:] != sec[:-1]]
        kept.append(t[first])
        last = sec[-1]
        release_mapped()          # a truth on disk (the block replay's): the pages of this piece let go
    return np.concatenate(kept) if kept else np.zeros(0, np.asarray(t_ns[:0]).dtype)


def evaluate_consistency(trace: Trace, trial, outage_start_ns: int | None = None, after_piece=None) -> dict:
    """NEES of a Method 2 trace against the trial's truth, at the truth's epochs (at most one a second);
    adds ``consistency/*`` series.

    The replay runner calls this with the full (unblinded) trial after
    ``nav.evaluate`` (the method itself never sees truth). Returns summary
    keys: ``nees_mean`` (15 INS states with IMU-error truth, else the 9
    navigation states; a consistent filter gives its dof, ``nees_dof``),
    ``nees_nav_mean`` and ``nees_nav_mean_outage``. Empty without truth.
    When the dataset states the truth's own uncertainty (:func:`truth_covariance`),
    the navigation NEES allows for it, ``truth_sd`` says what was used, and
    ``nees_nav_mean_filter_only`` / ``nees_nav_mean_outage_filter_only`` keep
    the figures with the filter's covariance alone.

    ``after_piece``: called with no argument after each piece of :data:`NEES_PIECE` epochs (the block replay
    lets go there of the pages it read of its arrays on disk: :meth:`nav.spill.Spill.release`).
    """
    inp = getattr(trace, "consistency_input", None)
    truth = trial.streams.get("truth")
    if not inp or not truth or len(inp["t_ns"]) == 0 or len(inp.get("out_t_ns", ())) < 2:
        return {}
    imu_truth = trial.streams.get("truth_imu_error") or None
    truth = truth_at_imu(truth, trial, inp.get("r_ant"))
    lo = max(int(inp["t_ns"][0]), int(inp["out_t_ns"][0]))
    hi = min(int(inp["t_ns"][-1]), int(inp["out_t_ns"][-1]))
    t = nees_epochs(truth.t_ns, lo, hi)
    if len(t) == 0:
        return {}
    out: dict = {}
    # the truth's own uncertainty, when the dataset states it (seatrial check --apply: calibration.reference)
    stated = ((getattr(trial, "info", None) or {}).get("calibration") or {}).get("reference") or {}
    time_sd, vel_sd = float(stated.get("time_sd_s", 0.0)), float(stated.get("velocity_sd_mps", 0.0))
    C_bs = imu_case_mounting(trial)

    unwrapped = unwrap_rows(inp["out_nav"][:, 6:9])            # once, not a piece (np.unwrap's, by pieces)
    if after_piece is not None:
        after_piece()

    def piece(tp):
        nav, C_nb, P = estimate_at(tp, inp, unwrapped)
        nn, nf, ze = nees_against_truth(tp, nav, C_nb, P, truth, imu_truth, C_bs)
        wt = None
        if time_sd > 0 or vel_sd > 0:
            from nav.kalman import nees

            Pt = truth_covariance(truth, trial, tp, outage_start_ns, time_sd, vel_sd)
            e = error_state_against_truth(tp, nav, C_nb, truth, None, C_bs)[:, :9]
            Ps = P[:, :9, :9] + Pt
            ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(Ps.reshape(len(Ps), -1)), axis=1)
            wt = np.full(len(tp), np.nan)
            wt[ok] = nees(e[ok], Ps[ok])
        if after_piece is not None:
            after_piece()
        return nn, nf, ze, wt

    # in pieces of NEES_PIECE epochs: a day's covariances at once would be 18 x 18 x 86,400 doubles, several times
    parts = [piece(t[a:a + NEES_PIECE]) for a in range(0, len(t), NEES_PIECE)]
    nees_nav = np.concatenate([p[0] for p in parts])
    nees_full = None if parts[0][1] is None else np.concatenate([p[1] for p in parts])
    zerr = np.concatenate([p[2] for p in parts])
    with_truth = None if parts[0][3] is None else np.concatenate([p[3] for p in parts])
    del parts
    if with_truth is not None:
        out["truth_sd"] = {"time_sd_s": time_sd, "velocity_sd_mps": vel_sd, "source": "dataset calibration (seatrial check)"}
        out["nees_nav_mean_filter_only"] = float(np.nanmean(nees_nav))
        if outage_start_ns is not None and np.any(t >= outage_start_ns):
            out["nees_nav_mean_outage_filter_only"] = float(np.nanmean(nees_nav[t >= outage_start_ns]))
        nees_nav = with_truth
    trace.add("consistency/nees_nav", t, nees_nav, "", role="statistic", bounds=chi2_bounds(9))
    trace.add("consistency/normalized_error", t, zerr, "", STATE_NAMES[: zerr.shape[1]])
    out["nees_nav_mean"] = float(np.nanmean(nees_nav))
    out["nees_nav_dof"] = 9
    if nees_full is not None:
        trace.add("consistency/nees", t, nees_full, "", role="statistic")
        out["nees_mean"] = float(np.nanmean(nees_full))
        out["nees_dof"] = 15
    else:
        out["nees_mean"] = out["nees_nav_mean"]
        out["nees_dof"] = 9
    if outage_start_ns is not None:
        after = t >= outage_start_ns
        if after.any():
            out["nees_nav_mean_outage"] = float(np.nanmean(nees_nav[after]))
    trace.summary.update(out)
    return out
