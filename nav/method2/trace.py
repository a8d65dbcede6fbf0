"""What Method 2 puts into its :class:`nav.trace.Trace`: series, events (warnings) and summary keys.

:func:`build` takes the run's state, its event table and the kernel's
outputs (concatenated over the steps) and writes: ``solution/*`` (smoothed
when asked), ``bias/*``, ``dvl_mount/*``, ``covariance/sd``, per-kind
innovations and NIS (``dvl/*``, ``gnss/*``, ``heading/*``), body-frame
velocities, attitude comparisons, the consistency input for
:func:`nav.method2.consistency.evaluate_consistency`, and the warnings
(DVL rejections, bottom lock, no DVL after the outage, short alignment)
described in docs/method2.md.
"""

from __future__ import annotations

import time

import numpy as np

from nav import earth
from nav.error_model import BA, BG, BGC, DKS, DPSI, KGZ, MXZ, STATE_NAMES
from nav.kalman import chi2_bounds, chi2_gate
from nav.measurements.dvl import misalignment_dcm
from nav.method2.consistency import evaluate_consistency
from nav.spill import interp_sorted, map_rows, unwrap_rows
from nav.method2.models import APPLIED, DVL, GNSS_POSITION, GNSS_VELOCITY, HEADING, HELD, NO_LOCK, NOT_SEEN, REJECTED, REOPENED
from nav.trace import Trace

NAME = "method2"

#: the rate of the complementary filter's roll and pitch series (its first sample in each 1/rate bin)
ATTITUDE_SERIES_HZ = 10.0

#: a run with more than this fraction of its locked DVL pings rejected gets a warning (18-55 of 4200 is normal)
_UNUSUAL_REJECTED = 0.05


def _distinct(value: float, limit: float) -> tuple[str, str]:
    """``value`` and ``limit`` printed with as many decimals (1 to 6) as it takes to tell them apart."""
    for d in range(1, 7):
        a, b = f"{value:.{d}f}", f"{limit:.{d}f}"
        if a != b:
            break
    return a, b


def per_kind(ev, out, kind: int, n_rows: int) -> dict:
    """One kind's records by its rows: nu (n, 3), s (n, 3), nis, status (3 where never seen), extra (n, 3)."""
    sel = ev.kind == kind
    rows = ev.row[sel]
    rec = {"nu": np.full((n_rows, 3), np.nan), "s": np.full((n_rows, 3), np.nan), "nis": np.full(n_rows, np.nan),
           "status": np.full(n_rows, NOT_SEEN, np.int64), "extra": np.full((n_rows, 3), np.nan)}
    for name, col in (("nu", out.e_nu), ("s", out.e_s), ("nis", out.e_nis), ("status", out.e_status), ("extra", out.e_extra)):
        rec[name][rows] = col[sel]
    return rec


def build(state, ev, out) -> Trace:
    """The trace of a finished run; see the module docstring."""
    cfg, inp, al, trial = state.config, state.inp, state.al, state.trial
    t0 = inp.t0

    def ns(t_rel):
        return t0 + np.round(np.asarray(t_rel) * 1e9).astype(np.int64)

    tr = Trace(method=NAME)
    store = getattr(state, "spill", None)     # the block replay's nav.spill.Spill: its pages let go between parts
    release = store.release if store is not None else (lambda: None)
    T = ns(out.t)
    sol_T, sol_nav, smoothed = _solution(tr, state, out, T, ns)
    release()
    _states(tr, cfg, out, T, store)
    release()
    dvl = per_kind(ev, out, DVL, len(inp.dv_t))
    Td = ns(inp.dv_t)
    _dvl(tr, state, dvl, Td)
    gp = per_kind(ev, out, GNSS_POSITION, len(inp.gp_t))
    gv = per_kind(ev, out, GNSS_VELOCITY, len(inp.gv_t))
    if len(inp.gp_t):
        s = gp["status"] != NOT_SEEN
        tr.add("gnss/position_innovation_m", ns(inp.gp_t)[s], gp["nu"][s], "m", ("north", "east", "down"))
        tr.add("gnss/position_nis", ns(inp.gp_t)[s], gp["nis"][s], "", role="statistic", bounds=chi2_bounds(3))
    if len(inp.gv_t):
        s = gv["status"] != NOT_SEEN
        tr.add("gnss/velocity_innovation_mps", ns(inp.gv_t)[s], gv["nu"][s], "m/s", ("north", "east", "down"))
        tr.add("gnss/velocity_nis", ns(inp.gv_t)[s], gv["nis"][s], "", role="statistic", bounds=chi2_bounds(3))
    hd = per_kind(ev, out, HEADING, len(state.hd_t))
    summary = _attitude(tr, state, out, T, ns, hd, sol_T, sol_nav)
    release()

    # consistency against truth (NEES): here when the trial has truth, else by the runner's
    # post-evaluation hook (nav.replay blinds the trial: no truth for the method)
    # (the state after each DVL epoch the filter reached: one snapshot per DVL ping seen, in order)
    # (and the output epochs, at output_hz: the estimate NEES interpolates to the truth's own epochs)
    tr.consistency_input = {"t_ns": Td[ev.row[ev.snap]], "nav": out.c_nav, "q_nb": out.c_q, "P": out.c_P,
                            "out_t_ns": T, "out_nav": out.nav, "out_xe": out.xe,
                            "r_ant": np.asarray(inp.r_ant, float)}
    if trial.streams.get("truth"):
        summary.update(evaluate_consistency(tr, trial, state.outage_start_ns))
    if state.outage_start_ns is not None:
        tr.event(int(state.outage_start_ns), "outage-start", "GNSS outage starts: INS/DVL from here on")
    tr.event(int(ns(al.t_start)), "aligned",
             f"Method 2 starts: INS/GNSS alignment (heading {np.degrees(al.yaw0) % 360:.1f} deg = course minus "
             f"sideslip {al.sideslip_deg:.1f} deg, turning {al.yaw_rate_deg_s:.1f} deg/s"
             + (f"; waited {al.waited_s:.1f} s for a steady epoch)" if al.waited_s > 0 else ")"))
    _summary(tr, state, summary, out, T, Td, dvl, gp, gv, hd, smoothed)
    tr.summary.update(summary)
    return tr


def _solution(tr, state, out, T, ns):
    """``solution/*``: the filter's, or the RTS smoother's when asked; returns (times, nav, smoothed or None)."""
    sol_T, sol_nav, smoothed = T, out.nav, None
    if state.config.smooth and len(out.s_t) > 1:
        from nav.smoother import rts_error_state

        active = np.nonzero(np.diag(state.P0) > 0)[0]
        smoothed = rts_error_state(out.s_Pm, out.s_Pp, out.s_Phi, out.s_dx, out.s_q, out.s_nav, out.s_xe, active)
        sol_T = ns(out.s_t)
        sol_nav = smoothed["nav"]
        tr.add("filter/lat_rad", T, out.nav[:, 0], "rad")
        tr.add("filter/lon_rad", T, out.nav[:, 1], "rad")
        tr.add("filter/heading_rad", T, out.nav[:, 8], "rad")
        tr.add("smoother/position_sd_m", sol_T, smoothed["pos_sd"], "m", ("north", "east"), role="sd")
    tr.add("solution/lat_rad", sol_T, sol_nav[:, 0], "rad")
    tr.add("solution/lon_rad", sol_T, sol_nav[:, 1], "rad")
    tr.add("solution/height_m", sol_T, sol_nav[:, 2], "m")
    tr.add("solution/v_n_mps", sol_T, sol_nav[:, 3:6], "m/s", ("north", "east", "down"))
    tr.add("solution/speed_mps", sol_T, np.hypot(sol_nav[:, 3], sol_nav[:, 4]), "m/s")
    tr.add("solution/roll_rad", sol_T, sol_nav[:, 6], "rad")
    tr.add("solution/pitch_rad", sol_T, sol_nav[:, 7], "rad")
    tr.add("solution/heading_rad", sol_T, np.mod(sol_nav[:, 8], 2 * np.pi), "rad")
    return sol_T, sol_nav, smoothed


def _sd(pd: np.ndarray) -> np.ndarray:
    """The sd of a covariance diagonal (negative rounding taken as 0), computed in place of its copy."""
    sd = np.maximum(pd, 0.0)
    np.sqrt(sd, out=sd)
    return sd


def _states(tr, cfg, out, T, store=None) -> None:
    """Biases, DVL mount estimates and the covariance diagonal, with sd (``store``, a :class:`nav.spill.Spill`:
    computed piece by piece onto its disk, :func:`nav.spill.map_rows`)."""

    sd = map_rows(store, _sd, out.pd)   # one array the size of the run's covariance diagonal, not two
    tr.add("bias/gyro_rad_s", T, out.xe[:, 0:3], "rad/s", ("x", "y", "z"), panel="bias")
    tr.add("bias/gyro_sd_rad_s", T, sd[:, BG:BG + 3], "rad/s", ("x", "y", "z"), role="sd", of="bias/gyro_rad_s")
    tr.add("bias/accel_mps2", T, out.xe[:, 3:6], "m/s^2", ("x", "y", "z"), panel="bias")
    tr.add("bias/accel_sd_mps2", T, sd[:, BA:BA + 3], "m/s^2", ("x", "y", "z"), role="sd", of="bias/accel_mps2")
    if cfg.heading_aid == "gyrocompass":
        tr.add("bias/gyrocompass_rad", T, out.xe[:, 6], "rad", panel="bias")
        tr.add("bias/gyrocompass_sd_rad", T, sd[:, BGC], "rad", role="sd", of="bias/gyrocompass_rad")
    if cfg.estimate_dvl_scale:
        tr.add("dvl_mount/scale_error", T, out.xe[:, 7], "")
        tr.add("dvl_mount/scale_error_sd", T, sd[:, DKS], "", role="sd", of="dvl_mount/scale_error")
    if cfg.estimate_dvl_misalignment:
        tr.add("dvl_mount/misalignment_yaw_rad", T, out.xe[:, 8], "rad")
        tr.add("dvl_mount/misalignment_yaw_sd_rad", T, sd[:, DPSI], "rad", role="sd", of="dvl_mount/misalignment_yaw_rad")
    if cfg.gyro_scale_factor_sd_ppm > 0:
        tr.add("imu_calibration/gyro_scale_factor_z", T, out.xe[:, 9], "")
        tr.add("imu_calibration/gyro_scale_factor_z_sd", T, sd[:, KGZ], "", role="sd",
               of="imu_calibration/gyro_scale_factor_z")
    if cfg.gyro_cross_coupling_sd_mrad > 0:
        tr.add("imu_calibration/gyro_coupling_z_rad", T, out.xe[:, 10:12], "rad", ("xz", "yz"))
        tr.add("imu_calibration/gyro_coupling_z_sd_rad", T, sd[:, MXZ:MXZ + 2], "rad", ("xz", "yz"), role="sd",
               of="imu_calibration/gyro_coupling_z_rad")
    tr.add("covariance/sd", T, sd, "", STATE_NAMES, role="sd")


def _dvl(tr, state, dvl, Td) -> None:
    """DVL innovations, NIS, rejections (events), bottom lock, and body-frame velocities."""
    cfg, inp = state.config, state.inp
    status = dvl["status"]
    reopened, rejected, nolock = status == REOPENED, status == REJECTED, status == NO_LOCK
    axes = ("x", "y", "z")[: cfg.dvl_axes]
    seen = status != NOT_SEEN
    tr.add("dvl/innovation_mps", Td[seen], dvl["nu"][seen, : cfg.dvl_axes], "m/s", axes)
    tr.add("dvl/innovation_sd_mps", Td[seen], dvl["s"][seen, : cfg.dvl_axes], "m/s", axes, role="sd", of="dvl/innovation_mps")
    tr.add("dvl/nis", Td[seen], dvl["nis"][seen], "", role="statistic", bounds=chi2_bounds(cfg.dvl_axes))
    tr.add("dvl/rejected", Td[rejected], dvl["nis"][rejected], "", role="marker", of="dvl/nis")
    tr.add("dvl/bottom_lock", Td[seen], (~nolock[seen]).astype(float), "")
    gate = chi2_gate(cfg.dvl_axes, cfg.dvl_gate_probability)
    for k in np.nonzero(rejected)[0]:
        a, b = _distinct(dvl["nis"][k], gate)
        tr.event(int(Td[k]), "dvl-rejected", f"DVL rejected by the chi-square gate: NIS {a} > {b}")
    for k in np.nonzero(reopened)[0]:
        tr.event(int(Td[k]), "dvl-gate-reopened",
                 f"DVL gate reopened after {state.dvl_reopen_n} rejections: filter had diverged "
                 f"(velocity re-initialized from the DVL, NIS {dvl['nis'][k]:.1f})", "warning")
    n_locked = int(np.sum(seen & ~nolock))
    if n_locked and np.sum(rejected) > max(20, _UNUSUAL_REJECTED * n_locked):
        tr.event(int(Td[np.nonzero(rejected)[0][0]]), "dvl-rejected-many",
                 f"{int(np.sum(rejected))} of {n_locked} DVL pings rejected by the chi-square gate "
                 f"(usually under {100 * _UNUSUAL_REJECTED:.0f} %): check the DVL and the mounting", "warning")
    lock_seen = ~nolock[seen]
    Tls = Td[seen]
    for k in range(1, len(lock_seen)):
        if lock_seen[k - 1] and not lock_seen[k]:
            tr.event(int(Tls[k]), "bottom-lock-lost", "DVL bottom lock lost: DVL updates suspended", "warning")
        elif not lock_seen[k - 1] and lock_seen[k]:
            tr.event(int(Tls[k]), "bottom-lock-regained", "DVL bottom lock regained")
    # body-frame velocity, INS against the DVL (in b) and the reference
    tr.add("velocity_b/ins_mps", Td[seen], dvl["extra"][seen], "m/s", ("x", "y", "z"))
    if inp.dv_ok.any():
        C_bd, _ = misalignment_dcm(*inp.mis_dvl)
        tr.add("velocity_b/dvl_mps", Td[inp.dv_ok], inp.dv_v[inp.dv_ok] @ C_bd.T, "m/s", ("x", "y", "z"))
    truth = state.trial.streams.get("truth")
    if truth:
        tr.add("velocity_b/reference_mps", truth.t_ns, truth["v_b"], "m/s", ("x", "y", "z"), role="truth", of="velocity_b/ins_mps")


def _attitude(tr, state, out, T, ns, hd, sol_T, sol_nav) -> dict:
    """Heading against the gyrocompass, roll/pitch against the FOG and the complementary filter; summary keys."""
    from nav.method2.runner import _decimate

    trial, inp, cf = state.trial, state.inp, state.complementary
    heading = trial.streams.get("heading")
    if heading:
        tr.add("heading/gyrocompass_rad", heading.t_ns, heading["heading_rad"], "rad")
        yaw_i = np.interp(heading.t_ns.astype(float), T.astype(float), unwrap_rows(out.nav[:, 8]))
        tr.add("heading/ins_minus_gyrocompass_rad", heading.t_ns, earth.wrap_pi(yaw_i - heading["heading_rad"]), "rad")
    if len(state.hd_t):
        s = hd["status"] != NOT_SEEN
        tr.add("heading/innovation_rad", ns(state.hd_t)[s], hd["nu"][s, 0], "rad")
        tr.add("heading/nis", ns(state.hd_t)[s], hd["nis"][s], "", role="statistic", bounds=chi2_bounds(1))
    cf_idx = _decimate(inp.imu_t, ATTITUDE_SERIES_HZ)
    tr.add("attitude/complementary_roll_rad", ns(inp.imu_t[cf_idx]), cf[cf_idx, 0], "rad")
    tr.add("attitude/complementary_pitch_rad", ns(inp.imu_t[cf_idx]), cf[cf_idx, 1], "rad")
    summary: dict = {}
    att = trial.streams.get("attitude_ref")
    if att:
        tr.add("attitude/fog_roll_rad", att.t_ns, att["roll_rad"], "rad")
        tr.add("attitude/fog_pitch_rad", att.t_ns, att["pitch_rad"], "rad")
        ta = att.t_ns.astype(float)
        inside = (ta >= float(sol_T[0])) & (ta <= float(sol_T[-1]))
        if state.outage_start_ns is not None:
            inside &= att.t_ns >= state.outage_start_ns
        if inside.any():
            # (the solution's rows around the FOG's epochs only, each piece's pages of it let go: nav.spill)
            sol_t = sol_T.astype(float)
            er = earth.wrap_pi(interp_sorted(ta[inside], sol_t, sol_nav[:, 6]) - att["roll_rad"][inside])
            ep = earth.wrap_pi(interp_sorted(ta[inside], sol_t, sol_nav[:, 7]) - att["pitch_rad"][inside])
            del sol_t
            tr.add("attitude/roll_error_rad", att.t_ns[inside], er, "rad")
            tr.add("attitude/pitch_error_rad", att.t_ns[inside], ep, "rad")
            summary["max_roll_error_vs_fog_deg"] = float(np.degrees(np.max(np.abs(er))))
            summary["max_pitch_error_vs_fog_deg"] = float(np.degrees(np.max(np.abs(ep))))
            # (the IMU's times as the interpolation reads them, onto disk piece by piece; read at the rows
            # around the FOG's epochs only: the same bits, nav.spill)
            t_imu = map_rows(getattr(state, "spill", None), lambda t: t * 1e9 + inp.t0, inp.imu_t)
            cfr = interp_sorted(ta[inside], t_imu, cf[:, 0]) - att["roll_rad"][inside]
            cfp = interp_sorted(ta[inside], t_imu, cf[:, 1]) - att["pitch_rad"][inside]
            del t_imu
            summary["complementary_max_roll_error_deg"] = float(np.degrees(np.max(np.abs(cfr))))
            summary["complementary_max_pitch_error_deg"] = float(np.degrees(np.max(np.abs(cfp))))
    return summary


def _summary(tr, state, summary, out, T, Td, dvl, gp, gv, hd, smoothed) -> None:
    """Summary keys and the warnings: no DVL after the outage start, alignment too short or too uncertain."""
    cfg, inp, al, outage = state.config, state.inp, state.al, state.outage_start_ns
    status = dvl["status"]
    used, rejected, nolock = (status == APPLIED) | (status == REOPENED), status == REJECTED, status == NO_LOCK
    after_ns = outage if outage is not None else -1
    in_out = Td >= after_ns
    k_out = min(max(np.searchsorted(T, after_ns), 0), len(T) - 1) if outage is not None else len(T) - 1
    n_dvl_out = int(np.sum(used & in_out))
    summary["dvl_updates_after_outage"] = n_dvl_out
    summary["imu_noise"] = state.imu_noise
    if state.imu_noise:
        summary["imu_noise_used"] = (f"{state.imu_noise['grade']} ({state.imu_noise['source']})"
                                     if state.imu_noise["grade"] else state.imu_noise["source"])
    mon = state.monitor
    if mon is not None:
        summary.update(mon.summary())
        acted = [x for x in mon.alarms if x[5] != "-"]
        mild = [x for x in mon.alarms if x[5] == "-"]
        if acted:
            t_s, kind, mean, bound, factor, what = acted[0]
            done = (f"{kind.replace('_', ' ')} measurement noise (sd) scaled x{np.sqrt(factor):.2f} from here on"
                    if what == "R" else
                    f"covariance of attitude, velocity, position and IMU biases inflated x{factor:.1f}")
            more = len(acted) - 1
            tr.event(int(inp.t0 + round(t_s * 1e9)), "inconsistent",
                     f"the filter's {kind.replace('_', ' ')} innovations over {mon.window_s:g} s: mean NIS {mean:.1f} "
                     f"per degree of freedom against a bound of {bound:.2f}: its model is wrong; {done}"
                     + (f" ({more} more such window(s) in this run, summary nis_alarms)" if more else ""), "warning")
        if mild:
            t_s, kind, mean, bound, _, _ = mild[0]
            tr.event(int(inp.t0 + round(t_s * 1e9)), "nis-high",
                     f"{len(mild)} window(s) of {mon.window_s:g} s with innovations over their chi-square bound, "
                     f"under {mon.act_ratio:g} x their dof (not acted on); the first: {kind.replace('_', ' ')}, "
                     f"mean NIS {mean:.2f} per dof against {bound:.2f}")
    n = state.imu_noise
    if n:
        tr.event(int(inp.t0 + round(al.t_start * 1e9)), "imu-noise",
                 f"IMU noise: {('grade ' + n['grade'] + ' (' + n['source'] + ')') if n['grade'] else n['source']}: "
                 f"gyro ARW {n['gyro_arw_deg_rth']} deg/sqrt(h), bias instability {n['gyro_bias_instability_deg_h']} deg/h, "
                 f"rate random walk {n['gyro_rate_random_walk_deg_h_rth']} deg/h/sqrt(h)"
                 + (f"; platform: {n['platform']}" if n.get("platform") else ""))
    summary["dvl_gate_reopened"] = int(np.sum(status == REOPENED))
    if outage is not None and n_dvl_out == 0:
        if not state.trial.streams.get("dvl"):
            why = "the dataset has no /dvl stream"
        elif not np.any(inp.dv_ok & in_out):
            why = "the DVL has no bottom lock after the outage start"
        else:
            why = "every DVL ping after the outage start was rejected or unusable"
        tr.event(int(outage), "no-dvl",
                 f"no DVL update after the outage start ({why}): Method 2 is free-inertial through the outage, "
                 "its error grows to kilometres", "warning")
    # alignment check, on the filter's own covariance: the heading sd at the outage start
    align_s = float(inp.gp_t[-1] - al.t_start)
    heading_sd_deg = float(np.degrees(np.sqrt(max(out.pd[k_out, 2], 0.0))))
    summary["alignment_s"] = align_s
    summary["heading_sd_at_outage_deg"] = heading_sd_deg
    if outage is not None and (heading_sd_deg > cfg.alignment_heading_sd_warn_deg or align_s < cfg.min_alignment_s):
        why = []
        if align_s < cfg.min_alignment_s:
            why.append(f"the GNSS leg before the outage is only {align_s:.0f} s (at least {cfg.min_alignment_s:.0f} s "
                       "needed)")
        if heading_sd_deg > cfg.alignment_heading_sd_warn_deg:
            why.append(f"the filter's heading sd at the outage start is {heading_sd_deg:.1f} deg (over "
                       f"{cfg.alignment_heading_sd_warn_deg:g} deg)")
        tr.event(int(outage), "short-alignment",
                 f"Method 2 has not aligned before the outage: {' and '.join(why)}; "
                 f"{int(np.sum(gp['status'] == APPLIED))} GNSS fixes used; expect a large error", "warning")
    summary.update({
        "dvl_used": int(np.sum(used)),
        "dvl_rejected": int(np.sum(rejected)),
        "dvl_rejected_outage": int(np.sum(rejected & in_out)),
        "dvl_no_lock": int(np.sum(nolock)),
        "dvl_held": int(np.sum(status == HELD)),
        "dvl_nis_mean": float(np.nanmean(dvl["nis"][used])) if used.any() else None,
        "gnss_position_used": int(np.sum(gp["status"] == APPLIED)),
        "gnss_velocity_used": int(np.sum(gv["status"] == APPLIED)),
        "heading_aid": cfg.heading_aid,
        "roll_pitch_source": cfg.roll_pitch,
        "smoothed": bool(smoothed is not None),
        "propagation_hz": float(1.0 / (state.sched.n_prop * inp.dt_nom)),
        "filter_loop_s": float(state.loop_s),
        "method2_runtime_s": float(time.perf_counter() - state.t_wall),
    })
    if cfg.heading_aid == "gyrocompass" and len(state.hd_t):
        ok = hd["status"] == APPLIED
        summary["heading_nis_mean"] = float(np.nanmean(hd["nis"][ok])) if ok.any() else None
        summary["gyrocompass_bias_at_outage_deg"] = float(np.degrees(out.xe[k_out, 6]))
    summary["dvl_scale_error_at_outage"] = float(out.xe[k_out, 7])
    summary["dvl_misalignment_yaw_at_outage_deg"] = float(np.degrees(out.xe[k_out, 8]))
    summary["gyro_bias_z_at_outage_deg_h"] = float(np.degrees(out.xe[k_out, 2]) * 3600.0)
    if cfg.gyro_scale_factor_sd_ppm > 0:
        summary["gyro_scale_factor_z_at_outage_ppm"] = float(out.xe[k_out, 9] * 1e6)
        summary["gyro_scale_factor_z_sd_at_outage_ppm"] = float(np.sqrt(max(out.pd[k_out, KGZ], 0.0)) * 1e6)
    if cfg.gyro_cross_coupling_sd_mrad > 0:
        summary["gyro_coupling_z_at_outage_mrad"] = [float(x * 1e3) for x in out.xe[k_out, 10:12]]
        summary["gyro_coupling_z_sd_at_outage_mrad"] = [float(np.sqrt(max(out.pd[k_out, i], 0.0)) * 1e3)
                                                        for i in (MXZ, MXZ + 1)]

