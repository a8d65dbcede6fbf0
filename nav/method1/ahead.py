"""Method 1's provisional position: the last final one dead-reckoned on to the newest data. See :mod:`nav.method1`.

Method 1's outputs become final only with the next DVL ping (the speed
filter's velocity at a step is interpolated to it: :func:`nav.method1.latency_ns`,
about 1.25 s with a 1 Hz DVL). The heading (gyro and DZUPT bias), the slip
angle and the crab are causal: the state holds them up to the newest IMU
sample stepped. :func:`provisional` carries the dead reckoning from its last
final sample to the last trace epoch with a heading by the same Eq. 18-19
loop, with the last speed-filter step's velocity (and current) held: what
the state does not know yet is only the velocity since that step. (Carrying
the speed filter's own acceleration state forward instead, a constant
acceleration, did no better: 0.265 m against 0.261 m at most from the final
position over a 280 s outage of the simulated trial, seed 4.) It reads
the state and changes nothing in it (the loop runs on copies of its carried
values), so the final outputs are those of a run without it.
"""

from __future__ import annotations

import numpy as np

from nav.earth import ned_to_lla
from nav.method1.position import _dead_reckon_block, _down0, _measured
from nav.method1.state import State, _step_fill


def provisional(r: State) -> dict | None:
    """The provisional output at the last trace epoch the heading has reached, or None.

    A dict of one-row arrays with the keys of :func:`nav.method1.step`'s
    outputs (``t_ns``, ``lat_rad``, ``lon_rad``, ``ned_m``, ``heading_rad``,
    ``course_rad``, ``speed_mps``, ``bias_rad_s``, ``slip_rad``), plus
    ``final_ns``: the time of the last final sample it was carried from.
    None before the first DVL ping after the outage start (the alignment and
    the speed at the outage are not known yet), after :func:`nav.method1.finish`
    (all is final), and when no trace epoch lies after the last final output.
    """
    if r.finished or not r.calibrated or r.origin is None or r.i0 is None or r.dr_st is None:
        return None
    k0 = len(r.ned_g)                                     # the next sample to dead-reckon
    n_h = min(len(r.psi_g), len(r.heading_g), len(r.beta_g), len(r.hbias_g))
    m = max(1, round(r.imu_rate / float(r.cfg["trace_rate_hz"])))
    k_p = (n_h - 1) // m * m                              # the last trace epoch with a heading
    n_kf = len(r.kf_xs)
    if n_h < 1 or k_p < k0 or n_kf < 1:
        return None
    k1 = k_p + 1
    t_out = r.t_out
    t0 = t_out[0]
    steps = r.step_t_g.view()             # the steps' times
    j0 = int(r.dr_sti[0])
    kf_t_s = (steps[j0:n_kf] - t0) * 1e-9
    kf_x = np.ascontiguousarray(r.vel_xy[j0:n_kf])
    heading = np.ascontiguousarray(r.heading_g.rows(k0)[: k1 - k0])
    beta = np.ascontiguousarray(r.beta_g.rows(k0)[: k1 - k0])
    crab = (np.full(k1 - k0, r.crab_v[0]) if len(r.crab_v) == 1
            else _step_fill(np.asarray(r.crab_t, np.int64), np.asarray(r.crab_v), t_out[k0:k1]))
    cur = np.zeros((1, 2)) if r.current_g is None else np.ascontiguousarray(r.current_g.view()[j0:n_kf])
    st = r.dr_st.copy()
    sti = r.dr_sti.copy()
    sti[0] -= j0
    n = k1 - k0
    speed, v_ne, ned = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
    _dead_reckon_block((t_out[k0:k1] - t0) * 1e-9, kf_t_s, kf_x, heading, beta, crab, r.mode, cur,
                       _measured(r, j0, n_kf), st, sti, speed, v_ne, ned)
    lat, lon, _ = ned_to_lla(_down0(ned[-1:]), *r.origin)
    return {"t_ns": t_out[k_p:k1].copy(), "lat_rad": np.asarray(lat), "lon_rad": np.asarray(lon),
            "ned_m": ned[-1:], "heading_rad": heading[-1:], "course_rad": np.arctan2(v_ne[-1:, 1], v_ne[-1:, 0]),
            "speed_mps": speed[-1:], "bias_rad_s": r.hbias_g.at(np.array([k_p])),
            "slip_rad": beta[-1:], "final_ns": int(t_out[k0 - 1]) if k0 else int(t0)}


__all__ = ["provisional"]
