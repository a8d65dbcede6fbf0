"""The compiled loop of Method 2: strapdown, covariance propagation and one update path for every measurement.

:func:`run_block` advances the filter over a block of IMU samples and the
measurement events those samples close, in place on a :class:`FilterState`.
Its inputs are named bundles (namedtuples of arrays; numba compiles field
access to a load, and two arrays swapped are two fields swapped, not a
silent positional mix-up):

============ ===============================================================
``imu``      :class:`ImuBlock`: the block's samples and where they sit
``st``       :class:`FilterState`: everything the loop carries from one sample
             to the next (so blocks of any length give the same numbers)
``sched``    :class:`Schedule`: first sample, propagation and output steps
``noise``    :class:`Noise`: PSDs and Gauss-Markov correlation times
``aids``     :class:`nav.method2.models.Aids`: the measurements
``ev``       :class:`nav.method2.events.Events`: the block's events in order
``out``      :class:`Outputs`: what the block writes for the trace
============ ===============================================================

Every event goes the same way: :func:`nav.method2.models.measure` gives
``(nu, H, R, ok)`` (and ``extra``), :func:`gated_update` gates (chi-square) and
applies the Joseph update, :func:`_apply_correction` feeds the estimate back
(closed loop), and the event's row of ``out`` records it.

The velocity corrections of an epoch's updates count, in the next
propagation's F, as that interval's velocity change (the heading error's
column, ``-[f_n x] e_z``, gets them as specific force): body-frame DVL
velocity sees the heading error only with the velocity error it has made,
``C_bn (dv + [v x] phi)``, and the next DVL update's H is taken at the
corrected velocity, so an F that ignores the correction carries that
combination with the wrong velocity and the filter gains heading
information that is not in the data (the EKF inconsistency of an
unobservable direction: Huang, Mourikis and Roumeliotis, IEEE T-RO 26(5),
2010; the modified velocity error ``dv + [v x] phi`` of psi-angle error
models has it by construction). Without it the heading sd of a straight
outage stopped growing at 2 deg with the error at 4-5 sd
(tests/test_method2_heading_unobservable.py, docs/method2.md).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from nav.error_model import (
    DKS,
    DPSI,
    N_STATES,
    _sparse_matmul,
    mv3,
    noise_covariance,
    propagate_covariance,
    scale_factor_column,
    system_matrix,
)
from nav.kalman import innovation_stats, joseph_update_schmidt
from nav.method2.models import APPLIED, HELD, REJECTED, REOPENED, UNUSABLE, held, measure
from nav.strapdown import (
    dcm_to_euler,
    gravity_scalar,
    quat_from_rotvec,
    quat_mul,
    quat_to_dcm,
    radii_scalar,
    strapdown_update,
)

#: samples whose mean rate gives the body rate at an epoch (for the lever arms)
N_RECENT = 4

#: t (n,) s from the trial's t0, w (n, 3) rad/s, f (n, 3) m/s^2; i_first the index of t[0] in the trial's
#: samples; final: the last sample of this block ends the run (propagate and output there)
ImuBlock = namedtuple("ImuBlock", "t w f i_first final")
#: i0 the alignment sample; propagate every n_prop samples (and at every event), output every n_outstep
Schedule = namedtuple("Schedule", "i0 n_prop n_outstep smooth")
#: qdiag (15,) white-noise PSDs (nav.error_model.noise_covariance), Gauss-Markov tau (3,), (3,), (3,) s;
#: n_est: the states from n_est on are consider parameters (carried in P, never corrected; N_STATES: none)
Noise = namedtuple("Noise", "qdiag tau_g tau_a tau_x n_est")
#: nav (10,) q_nb_wxyz, v_n, lat, lon, h (strapdown order); xe (12,) gyro bias, accel bias, gyrocompass bias,
#: DVL scale, DVL yaw, z-gyro scale factor, x and y gyros' coupling to the z rate; P, Phi_acc (21, 21);
#: prev (2, 3) last angle and velocity increments; fn_sum (8,) the velocity increments in n and the angle
#: increments in b summed since the last propagation (for F), and the horizontal velocity corrections of the
#: updates since then (north, east, m/s);
#: ring (N_RECENT, 3), ring_dt (N_RECENT,); f64 [dt_sum, t_prev]; i64 [cnt, first, next_event];
#: n_rej (kinds,) consecutive gate rejections
FilterState = namedtuple("FilterState", "nav xe P Phi_acc prev fn_sum ring ring_dt f64 i64 n_rej")
DT_SUM, T_PREV = 0, 1
CNT, FIRST = 0, 1
#: per output epoch t, nav (lat, lon, h, v_n, roll, pitch, yaw), xe, P diagonal; per event e_*; per snapshot
#: event (after each DVL epoch) c_*: nav (lat, lon, h, v_n, xe), q, P; per update epoch s_* for the smoother;
#: counts [outputs, snapshots, smoother epochs] written
Outputs = namedtuple("Outputs", "t nav xe pd e_nu e_s e_nis e_status e_extra c_nav c_q c_P "
                                "s_t s_Pm s_Pp s_Phi s_dx s_q s_nav s_xe counts")


@njit(cache=True)
def _put(dst, offset, src):
    """``dst[offset:offset + len(src)] = src`` element by element.

    A slice assignment from an array makes numba compile its shape-mismatch
    error message (string formatting: seconds of compile on a fresh
    checkout for each dimensionality); a loop does not. Callers give
    ``offset`` as ``np.int64(k)``: a literal ``k`` compiles one
    specialization per value (numba types a constant argument as its literal).
    """
    for j in range(src.shape[0]):
        dst[offset + j] = src[j]


@njit(cache=True)
def _put2(dst, src):
    """``dst[:, :] = src`` element by element (see :func:`_put`)."""
    for a in range(src.shape[0]):
        for b in range(src.shape[1]):
            dst[a, b] = src[a, b]


@njit(cache=True)
def _apply_correction(q, v, lat, lon, h, xe, dx):
    """Feed the error estimate back into the nominal state (closed loop); returns the new state."""
    q = quat_mul(quat_from_rotvec(dx[0:3]), q)
    q = q / np.sqrt(np.sum(q * q))
    v = v + dx[3:6]
    R_N, R_E = radii_scalar(lat)
    lat_new = lat + dx[6] / (R_N + h)
    lon_new = lon + dx[7] / ((R_E + h) * np.cos(lat))
    h_new = h - dx[8]
    xe = xe + dx[9:N_STATES]
    return q, v, lat_new, lon_new, h_new, xe


@njit(cache=True)
def _reinitialize_velocity(P, nu, H, R, v):
    """The covariance reset of a filter found divergent (DVL gate reopening), in place on P and H.

    After ``reopen_n`` updates in a row rejected the filter, not the sensor
    (a DVL jump lasts a ping or two), has diverged: the horizontal velocity
    error is decorrelated from the other states with variance the
    measurement's plus the innovation and the speed squared (any
    direction); the DVL scale and misalignment are left out of this one
    update (their H columns zeroed): the innovation is the filter's
    divergence, not a mount error.
    """
    m = nu.shape[0]
    var = R[0, 0]
    for j in range(m):
        var += nu[j] * nu[j]
    var += v[0] * v[0] + v[1] * v[1]
    for a in range(3, 5):
        for b in range(N_STATES):
            P[a, b] = 0.0
            P[b, a] = 0.0
        P[a, a] = var
    for a in (DKS, DPSI):
        for j in range(m):
            H[j, a] = 0.0


@njit(cache=True)
def gated_update(P, nu, H, R, gate, reopen_n, n_rej, v, dx, n_est):
    """Chi-square gated Joseph update of P in place (the correction into dx): the one update of every kind.

    Returns ``(status, nis, S, n_rej, applied)``: the status code
    (nav.method2.models: applied, rejected, unusable when S is not positive
    definite, reopened), the NIS, the innovation covariance S (m, m) (before a
    reopening's reset), the count of consecutive rejections, and whether dx holds a correction.
    ``gate = inf`` never rejects; ``reopen_n > 0`` takes the measurement after
    that many rejections in a row, with the velocity re-initialized. The states from ``n_est`` on are
    consider parameters (:func:`nav.kalman.joseph_update_schmidt`).
    """
    S, L, nis = innovation_stats(P, nu, H, R)
    if np.isnan(nis):
        return UNUSABLE, nis, S, n_rej, False
    if nis > gate and (reopen_n <= 0 or n_rej < reopen_n):
        return REJECTED, nis, S, n_rej + 1, False
    status = APPLIED
    nis_now = nis
    if nis > gate:
        _reinitialize_velocity(P, nu, H, R, v)
        _S, L, nis_now = innovation_stats(P, nu, H, R)
        status = REOPENED
    applied = not np.isnan(nis_now)
    if applied:
        joseph_update_schmidt(P, nu, H, R, L, dx, n_est)
    return status, nis, S, 0, applied


@njit(cache=True, nogil=True)
def run_block(imu, st, sched, noise, aids, ev, out):
    """Advance the filter over one block; see the module docstring. Returns nothing: st and out are written."""
    nav = st.nav
    q = nav[0:4].copy()
    v = nav[4:7].copy()
    lat, lon, h = nav[7], nav[8], nav[9]
    xe = st.xe.copy()
    P = st.P
    Phi_acc = st.Phi_acc.copy()
    dth_prev = st.prev[0].copy()
    dv_prev = st.prev[1].copy()
    fn_sum = st.fn_sum
    ring = st.ring
    ring_dt = st.ring_dt
    dt_sum = st.f64[DT_SUM]
    t_prev = st.f64[T_PREV]
    cnt = st.i64[CNT]
    first = st.i64[FIRST] != 0
    n_rej = st.n_rej

    I18 = np.eye(N_STATES)
    Phi_tmp = np.zeros((N_STATES, N_STATES))
    dth = np.zeros(3)
    dvb = np.zeros(3)
    state = np.empty(10)
    work = np.zeros((7, N_STATES, N_STATES))
    dx = np.zeros(N_STATES)
    extra = np.zeros(3)
    n = imu.t.shape[0]
    n_ev = ev.t.shape[0]
    k = 0
    n_out = 0
    n_snap = 0
    n_s = 0
    for ii in range(n):
        i = imu.i_first + ii
        t_now = imu.t[ii]
        dt = t_now - t_prev
        t_prev = t_now
        if dt <= 0.0:
            continue
        # rates corrected for the bias and the z gyro's scale factor (nav.error_model, state 18)
        # and the x and y gyros' coupling to the z rate (states 19, 20)
        dth[2] = (imu.w[ii, 2] * (1.0 - xe[9]) - xe[2]) * dt
        dth[0] = (imu.w[ii, 0] - xe[10] * dth[2] / dt - xe[0]) * dt
        dth[1] = (imu.w[ii, 1] - xe[11] * dth[2] / dt - xe[1]) * dt
        for j in range(3):
            dvb[j] = (imu.f[ii, j] - xe[3 + j]) * dt
            fn_sum[3 + j] += dth[j]
        if first:
            _put(dth_prev, np.int64(0), dth)
            _put(dv_prev, np.int64(0), dvb)
            first = False
        # specific force into n with the attitude at the start of the interval (for F)
        qw, qx, qy, qz = q[0], q[1], q[2], q[3]
        fn_sum[0] += (1.0 - 2.0 * (qy * qy + qz * qz)) * dvb[0] + 2.0 * (qx * qy - qw * qz) * dvb[1] + 2.0 * (qx * qz + qw * qy) * dvb[2]
        fn_sum[1] += 2.0 * (qx * qy + qw * qz) * dvb[0] + (1.0 - 2.0 * (qx * qx + qz * qz)) * dvb[1] + 2.0 * (qy * qz - qw * qx) * dvb[2]
        fn_sum[2] += 2.0 * (qx * qz - qw * qy) * dvb[0] + 2.0 * (qy * qz + qw * qx) * dvb[1] + (1.0 - 2.0 * (qx * qx + qy * qy)) * dvb[2]
        _put(state, np.int64(0), q)
        _put(state, np.int64(4), v)
        state[7], state[8], state[9] = lat, lon, h
        strapdown_update(state, dth, dvb, dth_prev, dv_prev, dt)
        for j in range(4):
            q[j] = state[j]
        for j in range(3):
            v[j] = state[4 + j]
        lat, lon, h = state[7], state[8], state[9]
        _put(dth_prev, np.int64(0), dth)
        _put(dv_prev, np.int64(0), dvb)
        for j in range(3):
            ring[i % N_RECENT, j] = dth[j]
        ring_dt[i % N_RECENT] = dt
        dt_sum += dt
        cnt += 1

        last = imu.final and ii == n - 1
        due = k < n_ev and ev.i[k] <= i
        do_prop = cnt >= sched.n_prop or due or last
        do_out = (i - sched.i0) % sched.n_outstep == 0 or last
        if not (do_prop or do_out):
            continue
        if do_prop:
            # ---- covariance propagation over the accumulated interval (nav.error_model)
            C_nb = quat_to_dcm(q)
            R_N, R_E = radii_scalar(lat)
            g = gravity_scalar(lat, h)
            f_n = fn_sum[0:3] / dt_sum
            w_b = fn_sum[3:6] / dt_sum
            F = system_matrix(C_nb, f_n, v, lat, h, R_N, R_E, g, noise.tau_g, noise.tau_a, noise.tau_x, w_b)
            # the heading error's coupling into the horizontal velocity error, -[f_n x] e_z, with the velocity
            # corrections of the updates since the last propagation counted as velocity change (module docstring)
            F[3, 2] -= fn_sum[7] / dt_sum
            F[4, 2] += fn_sum[6] / dt_sum
            GQG = noise_covariance(C_nb, noise.qdiag)
            Phi = propagate_covariance(P, F, GQG, dt_sum, work)
            if sched.smooth:
                _sparse_matmul(Phi, Phi_acc, Phi_tmp)
                _put2(Phi_acc, Phi_tmp)
            w_mean = np.zeros(3)
            for j in range(3):
                w_mean[j] = np.sum(ring[:, j]) / np.sum(ring_dt)
            fn_sum[:] = 0.0
            dt_sum = 0.0
            cnt = 0

            if due:
                P_prior = P.copy()
                dx_tot = np.zeros(N_STATES)
                # omega_nb_b for lever arms (mean of the last N_RECENT samples): body rate minus the rotation of n
                R_N, R_E = radii_scalar(lat)
                w_ie = np.array([7.292115e-5 * np.cos(lat), 0.0, -7.292115e-5 * np.sin(lat)])
                w_en = np.array([v[1] / (R_E + h), -v[0] / (R_N + h), -v[1] * np.tan(lat) / (R_E + h)])
                w_nb = w_mean - mv3(C_nb.T.copy(), w_ie + w_en)  # C layout: mv3 compiles once
                # ---- every event this sample closes, in the table's order: model, gate, update, record
                while k < n_ev and ev.i[k] <= i:
                    kind = ev.kind[k]
                    C_nb = quat_to_dcm(q)
                    nu, H, R, ok = measure(kind, ev.row[k], aids, C_nb, v, lat, lon, h, xe, w_nb, extra)
                    scale_factor_column(H, w_mean[2])
                    for j in range(nu.shape[0]):
                        out.e_nu[k, j] = nu[j]
                    for j in range(3):
                        out.e_extra[k, j] = extra[j]
                    if ok and held(kind, ev.row[k], aids):
                        out.e_status[k] = HELD
                    elif not ok:
                        out.e_status[k] = aids.unusable[kind]
                    else:
                        status, nis, S, rej, applied = gated_update(
                            P, nu, H, R, aids.gate[kind], aids.reopen_n[kind], n_rej[kind], v, dx, noise.n_est)
                        n_rej[kind] = rej
                        out.e_status[k] = status
                        out.e_nis[k] = nis
                        for j in range(nu.shape[0]):
                            out.e_s[k, j] = np.sqrt(S[j, j])
                        if applied:
                            q, v, lat, lon, h, xe = _apply_correction(q, v, lat, lon, h, xe, dx)
                            dx_tot += dx
                            # the horizontal velocity correction moves the point the next interval's F is
                            # linearized about: counted as that interval's velocity change (module docstring)
                            fn_sum[6] += dx[3]
                            fn_sum[7] += dx[4]
                    if ev.snap[k]:  # the state after a DVL epoch, for NEES and the trace
                        for a in range(N_STATES):
                            for b in range(N_STATES):
                                out.c_P[n_snap, a, b] = P[a, b]
                        out.c_nav[n_snap, 0], out.c_nav[n_snap, 1], out.c_nav[n_snap, 2] = lat, lon, h
                        _put(out.c_nav[n_snap], np.int64(3), v)
                        _put(out.c_nav[n_snap], np.int64(6), xe)
                        _put(out.c_q[n_snap], np.int64(0), q)
                        n_snap += 1
                    k += 1
                if sched.smooth:
                    out.s_t[n_s] = t_now
                    _put2(out.s_Pm[n_s], P_prior)
                    _put2(out.s_Pp[n_s], P)
                    _put2(out.s_Phi[n_s], Phi_acc)
                    _put(out.s_dx[n_s], np.int64(0), dx_tot)
                    _put(out.s_q[n_s], np.int64(0), q)
                    out.s_nav[n_s, 0], out.s_nav[n_s, 1], out.s_nav[n_s, 2] = lat, lon, h
                    _put(out.s_nav[n_s], np.int64(3), v)
                    _put(out.s_xe[n_s], np.int64(0), xe)
                    n_s += 1
                    Phi_acc = I18.copy()

        # ---- output epoch (output_hz, independent of the propagation rate)
        if not do_out:
            continue
        C_nb = quat_to_dcm(q)
        roll, pitch, yaw = dcm_to_euler(C_nb)
        out.t[n_out] = t_now
        out.nav[n_out, 0], out.nav[n_out, 1], out.nav[n_out, 2] = lat, lon, h
        _put(out.nav[n_out], np.int64(3), v)
        out.nav[n_out, 6], out.nav[n_out, 7], out.nav[n_out, 8] = roll, pitch, yaw
        _put(out.xe[n_out], np.int64(0), xe)
        for a in range(N_STATES):
            out.pd[n_out, a] = P[a, a]
        n_out += 1

    _put(nav, np.int64(0), q)
    _put(nav, np.int64(4), v)
    nav[7], nav[8], nav[9] = lat, lon, h
    _put(st.xe, np.int64(0), xe)
    _put2(st.Phi_acc, Phi_acc)
    _put(st.prev[0], np.int64(0), dth_prev)
    _put(st.prev[1], np.int64(0), dv_prev)
    st.f64[DT_SUM] = dt_sum
    st.f64[T_PREV] = t_prev
    st.i64[CNT] = cnt
    st.i64[FIRST] = 1 if first else 0
    out.counts[0], out.counts[1], out.counts[2] = n_out, n_snap, n_s
