"""Method 1's outputs at the trace epochs, the trace and the summary. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np

from nav import dzupt, speed_kf
from nav.earth import ned_to_lla
from nav.method1.config import DEG
from nav.method1.position import _down0
from nav.method1.state import P_DIAGONAL, P_PACKED, State
from nav.spill import map_rows, release_mapped


def _outputs(r: State, n0: int) -> dict:
    """The outputs at the trace epochs (every ``trace_rate_hz``-th of the outage samples, and the last one at
    the end) among the outage samples n0 on that the dead reckoning has reached."""
    n1 = len(r.ned_g)
    m = max(1, round(r.imu_rate / float(r.cfg["trace_rate_hz"])))
    sel = np.arange(-(-n0 // m) * m, n1, m, dtype=np.int64)
    if r.finished and r.i0 is not None and n1 == len(r.imu_t_g) - r.i0 and n1 and (len(sel) or n0 < n1) \
            and (not len(sel) or sel[-1] != n1 - 1) and (not len(r.out_sel) or r.out_sel.last() != n1 - 1):
        sel = np.append(sel, n1 - 1)
    ned = r.ned_g.at(sel)
    lat, lon, _ = ned_to_lla(_down0(ned), *r.origin) if len(sel) else (np.zeros(0), np.zeros(0), None)
    v_ne = r.v_ne_g.at(sel)
    heading, speed, bias, beta = r.heading_g.at(sel), r.speed_g.at(sel), r.hbias_g.at(sel), r.beta_g.at(sel)
    # what the trace takes of the outage samples (the samples' rows are let go, _forget)
    t = r.imu_t[r.i0 + sel] if len(sel) else np.zeros(0, np.int64)
    for g, v in ((r.out_sel, sel), (r.out_t, t), (r.out_lat, lat), (r.out_lon, lon), (r.out_heading, heading), (r.out_speed, speed),
                 (r.out_bias, bias), (r.out_beta, beta), (r.out_hrate, r.hrate_g.at(sel)), (r.out_v_ne, v_ne), (r.out_ned, ned),
                 (r.out_ned_plain, r.ned_plain_g.at(sel)),
                 (r.out_rate_lp, r.rate_lp_g.at(r.i0 + sel) if len(sel) else np.zeros(0))):
        g.extend(v)
    return {"t_ns": t, "lat_rad": np.asarray(lat),
            "lon_rad": np.asarray(lon), "ned_m": ned, "heading_rad": heading,
            "course_rad": np.arctan2(v_ne[:, 1], v_ne[:, 0]), "speed_mps": speed,
            "bias_rad_s": bias, "slip_rad": beta}


def _assemble(r: State) -> None:
    """The whole run's arrays for the trace and the summary (the results at the trace epochs, ``out_sel``, but for
    the unwrapped heading: every outage sample)."""
    t_out = r.t_out
    w = r.windows
    ws = np.array([x[0] for x in w], np.int64)
    we = np.array([x[1] for x in w], np.int64)
    psi = r.psi_g.a
    r.h = dzupt.HeadingResult(heading_rad=r.out_heading.a, heading_unwrapped_rad=psi, bias_rad_s=r.out_bias.a,
                              rate_rad_s=r.out_hrate.a, windows_start_ns=ws, windows_end_ns=we,
                              windows_bias_rad_s=np.array([x[2] for x in w]),
                              windows_prev_bias_rad_s=np.array([x[3] for x in w]))
    # (P: the covariance's upper triangle, (K, 10) in the order of state.P_PACKED)
    r.s = speed_kf.SpeedResult(t_ns=r.kf_t, x=r.kf_xs.a, P=r.kf_Ps.a, dvl_t_ns=r.kf_dvl_t.a,
                               dvl_innovation=r.kf_inno.a, dvl_S=r.kf_S.a, dvl_used=r.kf_used.a)
    r.current_n = None if r.current_g is None else r.current_g.a
    r.beta, r.rate_lp = r.out_beta.a, r.out_rate_lp.a
    r.speed, r.v_ne, r.ned, r.ned_plain = r.out_speed.a, r.out_v_ne.a, r.out_ned.a, r.out_ned_plain.a
    r.temp_t, r.temp_1s = r.temp_t_g.a, r.temp_1s_g.a
    r.temp_change = r.temp_change_g.a
    r.dvl_t, r.v_ref_b = r.dvl_t_g.a, r.v_ref_g.a
    assert len(r.ned_g) == len(t_out) and len(r.ned) == len(r.out_sel)


def _let_go(r: State) -> None:
    """The pages read of the arrays on disk let go (the block replay's: a day of 10 Hz results is read whole
    by the trace's series one after the other, each would stay resident until the trace is spilled)."""
    if r.store is not None:
        release_mapped()


def _write_trace(r: State) -> None:
    """Every intermediate into the trace (module docstring), the solution at ``trace_rate_hz``."""
    trace, d, s, h = r.trace, r.d, r.s, r.h
    ts = r.out_t.a                     # the trace epochs: the outputs' (_outputs)
    lat, lon = r.out_lat.a, r.out_lon.a
    trace.add("solution/lat_rad", ts, lat, "rad")
    trace.add("solution/lon_rad", ts, lon, "rad")
    trace.add("solution/heading_rad", ts, h.heading_rad, "rad")
    # (the columns of v_ne[sel], contiguous: the same bits)
    trace.add("solution/course_rad", ts, map_rows(r.store, lambda v: np.arctan2(np.ascontiguousarray(v[:, 1]),
                                                                             np.ascontiguousarray(v[:, 0])), r.v_ne),
              "rad")
    trace.add("solution/speed_mps", ts, r.speed, "m/s")
    trace.add("position/ned_m", ts, r.ned[:, :2], "m", ("north", "east"))
    lat_lon_b = map_rows(r.store, lambda ne: np.column_stack(ned_to_lla(_down0(ne), *r.origin)[:2]), r.ned_plain)
    trace.add("baseline/lat_rad", ts, lat_lon_b[:, 0], "rad")
    trace.add("baseline/lon_rad", ts, lat_lon_b[:, 1], "rad")
    _let_go(r)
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
    trace.add("heading/bias_rad_s", ts, h.bias_rad_s, "rad/s", panel="bias")
    trace.add("heading/yaw_rate_rad_s", ts, h.rate_rad_s, "rad/s")
    trace.add("dzupt/bias_rad_s", np.concatenate([[r.outage_start_ns], h.windows_end_ns]),
              np.concatenate([[r.bias0], h.windows_bias_rad_s]), "rad/s", of="heading/bias_rad_s", panel="bias")
    trace.add("dzupt/window", h.windows_end_ns,
              np.column_stack([(h.windows_end_ns - h.windows_start_ns) * 1e-9, h.windows_prev_bias_rad_s,
                               h.windows_bias_rad_s]) if len(h.windows_end_ns) else np.zeros((0, 3)), "",
              ("duration_s", "previous_bias_rad_s", "bias_rad_s"))
    trace.add("dzupt/window_start_ns", h.windows_end_ns, h.windows_start_ns.astype(np.float64), "ns")
    trace.add("slip/slip_rad", ts, r.beta, "rad")
    trace.add("slip/crab_rad", np.asarray(r.crab_t, dtype=np.int64), np.asarray(r.crab_v), "rad")
    if r.current_n is not None:
        k_out = s.t_ns >= r.outage_start_ns
        trace.add("current/current_n_mps", s.t_ns[k_out], r.current_n[k_out], "m/s", ("north", "east"))
    trace.add("slip/yaw_rate_lp_rad_s", ts, r.rate_lp, "rad/s")
    _write_speed_trace(r)
    after = r.temp_t >= r.outage_start_ns
    trace.add("temperature/imu_c", r.temp_t[after], r.temp_1s[after], "C")
    trace.add("temperature/change_c", r.temp_t[after], r.temp_change, "C")
    _let_go(r)


def _write_speed_trace(r: State) -> None:
    trace, s = r.trace, r.s
    trace.add("speed_kf/state", s.t_ns, s.x, "", ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))
    iu = P_PACKED                        # s.P: the upper triangle of each step's covariance (_assemble)
    sd = map_rows(r.store, lambda P: np.sqrt(np.stack([P[:, k] for k in P_DIAGONAL], axis=1)), s.P)
    trace.add("speed_kf/sd", s.t_ns, sd, "", ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"), role="sd", of="speed_kf/state")
    _let_go(r)
    names = ("vx", "vy", "ax", "ay")
    trace.add("speed_kf/covariance", s.t_ns, s.P, "",
              tuple(f"P_{names[i]}_{names[j]}" for i, j in zip(*iu)))
    trace.add("speed_kf/speed_mps", s.t_ns, map_rows(r.store, lambda x: np.hypot(x[:, 0], x[:, 1]), s.x), "m/s")
    _let_go(r)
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
        "drift_model_used": _drift_model_used(r),
        "velocity_model": r.velocity_model,
        "velocity_leg_rms_m": r.velocity_fit,
        "yaw_rate_model": r.cfg["yaw_rate"],
        "alignment": r.cfg["alignment"],
        "ship_model_applied": bool(r.ship_applied),
        "ship_model_leg_rms_m": None if fit is None else fit["model_rms_m"],
        "no_slip_leg_rms_m": None if fit is None else fit["no_slip_rms_m"],
        "dvl_drift_leg_rms_m": None if fit is None else fit["dvl_rms_m"],
        "dzupt_updates": len(r.h.windows_end_ns),
        "dvl_rejected": int(np.sum(~r.s.dvl_used)),
        "temperature_reference_c": r.temp_ref,
        "temperature_max_change_c": float(np.nanmax(np.abs(tc))) if np.isfinite(tc).any() else None,
    }


def _drift_model_used(r: State) -> str:
    """What turned the heading into the direction of motion over the outage, in words (the GNSS leg's verdict)."""
    if not r.ship_applied:
        return "dvl drift angle"
    parts = (["slip"] if r.use_slip else []) + (["current vector"] if r.mode == 1 else ["crab angle"])
    where = "" if r.cfg["drift"] == "model" else " where the DVL has no bottom lock, its drift angle elsewhere"
    return "ship model (" + ", ".join(parts) + ")" + where
