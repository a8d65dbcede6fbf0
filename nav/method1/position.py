"""Method 1, position: Eq. 18-19 in the local plane, and the start position at the outage. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np
from numba import njit

from nav.earth import ned_to_lla
from nav.method1.config import Method1Error
from nav.method1.state import State, _step_fill
from nav.mounting import device_mounting


def _dead_reckoning(r: State) -> None:
    """6. Eq. 18-19 over the outage samples whose next speed-filter step is done (all of them at the end)."""
    k0 = len(r.ned_g)
    n_h = len(r.psi_g)
    n_kf = len(r.kf_xs)
    steps = r.step_t_g.view()              # the steps' times
    t_out = r.t_out
    t_last = steps[n_kf - 1]
    k1 = n_h if r.finished and n_kf == len(steps) else min(n_h, int(t_out.searchsorted(t_last, "left")))
    if k1 <= k0:
        return
    t0 = t_out[0]
    t_s = (t_out[k0:k1] - t0) * 1e-9
    j0 = int(r.dr_sti[0])                  # the loops' step: only the steps from it on are passed
    kf_t_s = (steps[j0:n_kf] - t0) * 1e-9
    kf_x = r.vel_xy[j0:n_kf]
    heading = r.heading_g.rows(k0)[: k1 - k0]
    beta = np.ascontiguousarray(r.beta_g.rows(k0)[: k1 - k0])
    crab = (np.full(k1 - k0, r.crab_v[0]) if len(r.crab_v) == 1
            else _step_fill(np.asarray(r.crab_t, np.int64), np.asarray(r.crab_v), t_out[k0:k1]))
    cur = np.zeros((1, 2)) if r.current_g is None else r.current_g.view()[j0:n_kf]
    m = k1 - k0
    r.dr_sti[0] -= j0
    measured = _measured(r, j0, n_kf)
    _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, r.mode, cur, measured, r.dr_st, r.dr_sti,
                       r.speed_g.claim(m), r.v_ne_g.claim(m), r.ned_g.claim(m))
    r.dr_sti[0] += j0
    if r.mode != 2:   # the plain baseline: the same heading, the DVL's own drift angle (no ship model)
        r.dr_plain_sti[0] -= j0
        _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, 2, np.zeros((1, 2)), measured, r.dr_plain_st,
                           r.dr_plain_sti,
                           np.empty(m), np.empty((m, 2)), r.ned_plain_g.claim(m))
        r.dr_plain_sti[0] += j0


def _measured(r: State, j0: int, j1: int) -> np.ndarray:
    """Steps j0:j1 where the ship models give way to the DVL's measured drift (``drift="auto"``): where it has
    bottom lock (:func:`_dead_reckon_block`); none with ``drift="model"``, the paper's models everywhere."""
    if r.cfg["drift"] == "model":
        return np.zeros(j1 - j0, dtype=np.bool_)
    return np.ascontiguousarray(r.measured_k.view()[j0:j1])


@njit(cache=True, nogil=True)
def _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n, measured, st, sti, speed, v_ne, ned):
    """Eq. 18-19 at the IMU rate: speed, velocity over ground (north, east) and the plane north/east.

    The speed filter's (Vx, Vy) is interpolated linearly to each IMU sample;
    V = |(Vx, Vy)| is the speed over ground. The velocity over ground is
    mode 0: V along ``heading + crab + beta`` (drift model, crab angle);
    mode 1: ``u d + c`` with d along ``heading + beta`` (the ship's way through
    the water), c the current vector (given at the speed filter's steps) and
    u >= 0 such that ``|u d + c| = V``;
    mode 2: V along ``heading + atan2(Vy, Vx)`` (the drift the DVL measures).
    Modes 0 and 1 turn to mode 2 at the steps where ``measured`` (K,) bool is true: where the DVL measures the
    velocity over ground (bottom lock), its own drift angle holds the slip, the crab and the current, and the
    models stand in for it only where it does not (all false: the models everywhere, the paper's).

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
        m_k = 2 if measured[j] else mode
        if m_k == 1:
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
            c = heading[k] + (np.arctan2(vy, vx) if m_k == 2 else crab[k] + beta[k])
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


@njit(cache=True, nogil=True)
def _dead_reckon(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n, measured):
    """:func:`_dead_reckon_block` over all the samples at once."""
    n = t_s.shape[0]
    speed, v_ne, ne = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
    # ne its own C-contiguous array (a view ned[:, :2] would compile _dead_reckon_block a second time)
    _dead_reckon_block(t_s, kf_t_s, kf_x, heading, beta, crab, mode, current_n, measured, np.zeros(3), np.zeros(2, np.int64),
                       speed, v_ne, ne)
    ned = np.zeros((n, 3))
    for i in range(n):
        ned[i, 0] = ne[i, 0]
        ned[i, 1] = ne[i, 1]
    return speed, v_ne, ned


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


def _down0(ne: np.ndarray) -> np.ndarray:
    """(N, 3) north, east, down from (N, 2) north, east (the plane: down 0)."""
    return np.column_stack([ne, np.zeros(len(ne))])
