"""Method 1, the ship's drift models: slip from the yaw rate, crab, sea current, and the GNSS leg's verdict on them. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np

from nav import direction_kf, slip
from nav.earth import lla_to_ned
from nav.method1.config import DEG
from nav.method1.position import _dead_reckon
from nav.method1.state import State, _Grow, _SpilledTail, _Tail
from nav.mounting import device_mounting


def _slip_calibration(r: State) -> None:
    """5. The slip model's scale from the turns of the GNSS leg; the low-passed yaw rate over the leg."""
    cfg, n = r.cfg, r.n_pre
    t_s = (r.imu_t[:n] - r.imu_t[0]) * 1e-9
    x = r.wz[:n] - r.bias_imu_pre
    r.rate_lp_g.extend(slip.lowpass(t_s, x, float(cfg["slip_lag_s"])), fresh=True)
    r.ship = cfg["drift"] in ("auto", "model")          # the ship's drift model (slip, crab, current) is asked for
    r.use_slip = bool(cfg["slip"]) and r.ship
    if r.use_slip:
        if cfg["slip_full_rate_deg_s"] is not None:
            r.full_rate = float(cfg["slip_full_rate_deg_s"]) * DEG
        else:
            rate_2s = direction_kf.trailing_mean(t_s, x, 2.0)
            r.full_rate = slip.calibrate_full_rate(t_s, rate_2s, float(cfg["slip_min_turn_deg"]))
        if r.full_rate is None or r.full_rate <= 0:
            r.trace.event(r.outage_start_ns, "slip", "no turn of 90 deg or more before the outage to scale the slip "
                          "model on, and no slip_full_rate_deg_s in the config: slip correction off", "warning")
            r.use_slip = False
        else:
            r.slip_gain = slip.gain_for_half_turn(r.full_rate, float(cfg["slip_max_deg"]) * DEG, float(cfg["slip_lag_s"]))


def _slip(r: State) -> None:
    """5. The low-passed yaw rate (less the bias in use) and the slip angle over the outage samples with a heading."""
    k0, k1 = len(r.rate_lp_g), r.i0 + len(r.psi_g)
    if k0 >= k1:
        return
    t_s = (r.imu_t[k0 - 1:k1] - r.imu_t[0]) * 1e-9
    x = r.wz_g.rows(k0)[: k1 - k0] - r.hbias_g.rows(k0 - r.i0)
    y = slip.lowpass_block(t_s[1:], np.ascontiguousarray(x), float(r.cfg["slip_lag_s"]), float(r.rate_lp_g.at(k0 - 1)),
                           t_s[0])
    r.rate_lp_g.extend(y, fresh=True)
    r.beta_g.extend(slip.slip_angle(y, r.slip_gain, float(r.cfg["slip_sign"])) if r.use_slip else np.zeros(len(y)), fresh=True)


def _current_start(r: State) -> None:
    """6. The sea current's pings of the GNSS leg (heading from the gyro carried back from the aligned heading)."""
    cfg = r.cfg
    if not (r.ship and cfg["current"] == "vector" and r.has_water):
        r.current_g = None
    else:
        t = r.dvl_raw_t.a
        pre = _current_pings(r, 0, len(t)) & (t < r.outage_start_ns)
        if pre.sum() < 10:
            r.current_g = None
        else:
            r.current_g = _Grow((2,)) if r.store is None else _SpilledTail(_Grow((2,)), r.store)
            _current_add(r, np.flatnonzero(pre), _leg_heading(r, t[pre]))
            r.n_dvl_cur = int(np.searchsorted(t, r.outage_start_ns, "left"))
    if r.current_g is None:
        r.trace.event(r.outage_start_ns, "current", "no DVL water track before the outage: the current is taken as "
                      "the crab angle at the outage instead of a vector", "warning")


def _current_pings(r: State, i0: int, i1: int) -> np.ndarray:
    """Raw DVL pings i0:i1 that measure the current: bottom and water lock, finite, within the window before the outage."""
    t = r.dvl_raw_t.a[i0:i1]
    v, wv = r.dvl_raw_v.a[i0:i1], r.dvl_raw_wv.a[i0:i1]
    ok = (r.dvl_raw_lock.a[i0:i1] & r.dvl_raw_wlock.a[i0:i1] & np.all(np.isfinite(v), axis=1)
          & np.all(np.isfinite(wv), axis=1) & (t >= r.outage_start_ns - int(float(r.cfg["current_window_s"]) * 1e9)))
    if not r.cfg["current_track"]:
        ok &= t < r.outage_start_ns
    return ok


def _current_add(r: State, idx: np.ndarray, psi: np.ndarray) -> None:
    """Pings ``idx`` (raw) of the current with the heading at each: rotated to n, their trailing mean (causal)."""
    t = r.dvl_raw_t.a[idx]
    c_b = (r.dvl_raw_v.a[idx] - r.dvl_raw_wv.a[idx]) @ r.C_bd.T
    c, s = np.cos(psi), np.sin(psi)
    c_n = np.column_stack([c * c_b[:, 0] - s * c_b[:, 1], s * c_b[:, 0] + c * c_b[:, 1]])
    n0 = len(r.cur_t)
    r.cur_cs.extend_cumsum(c_n)
    r.cur_t.extend(t)
    tt, cs = r.cur_t.a, np.concatenate([np.zeros((1, 2)), r.cur_cs.a])
    idx_all = np.arange(n0 + 1, len(tt) + 1)
    lo = np.searchsorted(tt, tt[n0:] - int(float(r.cfg["current_window_s"]) * 1e9), "right")
    r.cur_mean.extend((cs[idx_all] - cs[lo]) / (idx_all - lo)[:, None], fresh=True)


def _current(r: State) -> None:
    """6. The current at the filtered steps: its pings up to each (heading of the moment), the last mean held."""
    if r.current_g is None:
        return
    k1 = len(r.kf_xs)
    t_last = int(r.step_t_g.view()[k1 - 1])
    t = r.dvl_raw_t.a
    i1 = int(np.searchsorted(t, t_last, "right"))
    if i1 > r.n_dvl_cur:
        ok = np.flatnonzero(_current_pings(r, r.n_dvl_cur, i1)) + r.n_dvl_cur
        if len(ok):
            t_out, n_h = r.t_out, len(r.psi_g)    # the outage samples with a heading
            lo = max(0, min(int(t_out.searchsorted(t[ok[0]], "left")), n_h) - 1)
            _current_add(r, ok, np.interp(t[ok], t_out[lo:n_h], r.psi_g.rows(lo)))
        r.n_dvl_cur = i1
    k0 = len(r.current_g)
    if k0 < k1:
        j = np.searchsorted(r.cur_t.a, r.step_t_g.view()[k0:k1], "right") - 1
        r.current_g.extend(r.cur_mean.a[np.clip(j, 0, len(r.cur_t) - 1)], fresh=True)


def _choose(r: State) -> None:
    """6. The GNSS leg's verdict on the ship model: the dead reckoning's mode, the slip and the crab at the outage."""
    cfg = r.cfg
    mode = 2 if not r.ship else (1 if r.current_g is not None else 0)
    if r.current_g is not None:
        c0 = r.current_g.a[min(int(np.searchsorted(r.kf_t, r.outage_start_ns)), len(r.current_g) - 1)]
        r.trace.event(r.outage_start_ns, "current", f"current from DVL bottom minus water track at the outage: "
                      f"{np.hypot(*c0):.2f} m/s toward {np.degrees(np.arctan2(c0[1], c0[0])) % 360:.0f} deg")
    if r.ship:
        i0 = r.i0
        rate_lp = r.rate_lp_g.a
        beta_leg = slip.slip_angle(rate_lp[:i0], r.slip_gain, float(cfg["slip_sign"])) if r.use_slip else np.zeros(i0)
        r.fit = _ship_model_fit(r, beta_leg, mode)
        r.use_slip, r.ship_applied = _choose_ship_model(r.trace, r.fit, r.use_slip, mode, r.outage_start_ns, cfg)
        if not r.use_slip:
            n = len(r.beta_g)
            r.beta_g = _Tail(())
            r.beta_g.extend(np.zeros(n))
        if not r.ship_applied:
            mode = 2
    r.mode = mode
    if mode == 2:
        r.ned_plain_g = r.ned_g            # the baseline is the solution
    crab0 = r.drift0 - (r.beta_g.a[0] if len(r.beta_g) else 0.0)
    r.crab_t, r.crab_v = [r.outage_start_ns], [crab0]
    r.dr_st, r.dr_sti = np.zeros(3), np.zeros(2, np.int64)
    r.dr_plain_st, r.dr_plain_sti = np.zeros(3), np.zeros(2, np.int64)


def _crab_windows(r: State) -> None:
    """The crab re-read from the DVL on each DZUPT straight window the speed filter has passed (``crab_update``)."""
    if not (r.ship_applied and r.cfg["crab_update"]):
        return
    k1 = len(r.kf_xs)
    s_t, s_x = r.step_t_g.view(), r.vel_xy
    t_last = int(s_t[k1 - 1])
    while r.n_windows_crab < len(r.windows) and (r.windows[r.n_windows_crab][1] <= t_last or r.finished):
        ws, we = r.windows[r.n_windows_crab][:2]
        r.n_windows_crab += 1
        # on each DZUPT straight window the slip model is nil: the drift the DVL measures there is the crab
        lo, hi = int(s_t.searchsorted(ws, "left")), min(int(s_t.searchsorted(we, "right")), k1)   # ws <= t <= we
        if hi - lo < 10:
            continue
        a = np.arctan2(s_x[lo:hi, 1], s_x[lo:hi, 0])
        r.crab_t.append(int(we))
        r.crab_v.append(float(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))))


def _choose_ship_model(trace, fit, use_slip, mode, outage_start_ns, cfg) -> tuple[bool, bool]:
    """(slip used, ship model used) after the GNSS leg's verdict (:func:`_ship_model_fit`), said in the events.

    ``drift="model"`` keeps both as asked (the paper's literal method);
    ``"auto"`` keeps the slip model only when it fits the leg better than no
    slip, and the ship model (crab or current, with the slip if kept) only
    when it fits better than the DVL's own drift angle, each by
    ``ship_model_margin`` (10 %): the models' parameters (the slip's scale from
    the leg's turns, the crab at the outage, the current) are fitted on the
    same leg they are judged on, the DVL's drift angle has none, so a model
    that only matches it is noise fitted (on ``tokyo-bay``, before the crab was
    judged held from each window's start, the model fitting the leg 1-6 %
    better ended 630-770 m off where the DVL's drift angle ended 90-170 m off).
    A leg too short to judge on keeps the models only with ``drift="model"``.
    Used, the models stand in for the DVL only where it has no bottom lock
    (:func:`nav.method1.position._dead_reckon_block`).
    """
    forced = cfg["drift"] == "model"
    if fit is None:
        trace.event(outage_start_ns, "ship-model", "the GNSS leg is too short to check the ship drift model on "
                    "(a 10 s window after the speed filter has settled): "
                    + ("kept (drift=model)" if forced else "not used, dead reckoning with the gyro heading and the "
                       "DVL's drift angle"), "warning")
        return (use_slip, True) if forced else (False, False)
    keep = 1.0 - float(cfg["ship_model_margin"])
    w = f"{fit.get('window_s', cfg['ship_model_window_s']):g} s"
    if use_slip and not fit["slip_fits"]:
        text = (f"slip model does not fit the GNSS leg ({fit['model_rms_m']:.1f} m RMS error over {w} windows with "
                f"it, {fit['no_slip_rms_m']:.1f} m without; it must be {100 * (1 - keep):g} % better)")
        trace.event(outage_start_ns, "slip", text + (": kept (drift=model)" if forced else ": slip correction off"),
                    "warning")
        use_slip = forced
    best = fit["model_rms_m"] if use_slip or fit["no_slip_rms_m"] is None else fit["no_slip_rms_m"]
    said = (f"ship drift model ({'slip, ' if use_slip else ''}{'current vector' if mode == 1 else 'crab angle'}) "
            f"on the GNSS leg: {best:.1f} m RMS error over {w} windows against {fit['dvl_rms_m']:.1f} m with the "
            f"DVL's own drift angle (it must be {100 * (1 - keep):g} % better)")
    if best <= keep * fit["dvl_rms_m"]:
        trace.event(outage_start_ns, "ship-model", said + ": used")
        return use_slip, True
    if forced:
        trace.event(outage_start_ns, "ship-model", said + ": kept (drift=model)", "warning")
        return use_slip, True
    trace.event(outage_start_ns, "ship-model", said + ": the data do not support it, dead reckoning with the gyro "
                "heading and the DVL's drift angle instead", "warning")
    return False, False


def _leg_heading(r: State, t_ns: np.ndarray, heading0: float | None = None) -> np.ndarray:
    """Heading at times ``t_ns`` before the outage: the aligned heading (``heading0``, default the state's) less
    the gyro's turn since then, rad."""
    imu_t, wz, bias_pre, i0 = r.imu_t, r.wz, r.bias_imu_pre, r.i0
    heading0 = r.heading0 if heading0 is None else heading0
    outage_start_ns = int(imu_t[i0])
    tt = imu_t[:i0]
    dt = np.diff(tt, append=outage_start_ns) * 1e-9
    turned = np.cumsum(((wz[:i0] - bias_pre) * dt)[::-1])[::-1]   # angle turned from sample k to the outage
    return heading0 - np.interp(t_ns, tt, turned)


def _leg_windows(r: State, heading0: float) -> dict | None:
    """The GNSS leg's fixes cut into windows for :func:`_leg_rms`: each window's displacement by GNSS.

    The fixes after the speed filter has settled (``gate_window_s`` from the first IMU sample), moved from the
    antenna to the reference point with the heading carried back from ``heading0`` (a level vehicle). Windows
    of ``ship_model_window_s`` (120 s; half the leg when the leg is shorter than two of them, none under 10 s)
    start every 10 s. None when the leg holds no window.
    """
    cfg, gfix, imu_t, i0 = r.cfg, r.gfix, r.imu_t, r.i0
    r_ant = device_mounting(r.trial, cfg["gnss_device"]).lever_arm_b
    t_out = int(imu_t[i0])
    q = np.asarray(gfix["quality"]) if "quality" in gfix else np.ones(len(gfix))
    ok = (gfix.t_ns < t_out) & (q > 0) & np.isfinite(gfix["lat_rad"]) & np.isfinite(gfix["lon_rad"])
    ok &= gfix.t_ns >= imu_t[0] + int(float(cfg["gate_window_s"]) * 1e9)   # the speed filter has settled
    t_f = gfix.t_ns[ok]
    if len(t_f) < 3:
        return None
    span_s = (t_f[-1] - t_f[0]) * 1e-9
    window_s = min(float(cfg["ship_model_window_s"]), 0.5 * span_s)
    if window_s < 10.0:
        return None
    lat, lon = np.asarray(gfix["lat_rad"], float)[ok], np.asarray(gfix["lon_rad"], float)[ok]
    p_ant = lla_to_ned(lat, lon, np.zeros(len(t_f)), lat[0], lon[0], 0.0)[:, :2]
    heading = _leg_heading(r, t_f, heading0)
    c, s_ = np.cos(heading), np.sin(heading)
    p_gnss = p_ant - np.column_stack([c * r_ant[0] - s_ * r_ant[1], s_ * r_ant[0] + c * r_ant[1]])  # level vehicle
    t_s = (t_f - t_f[0]) * 1e-9
    starts = np.flatnonzero(np.diff(np.floor(t_s / 10.0), prepend=-1.0) > 0)          # one window start per 10 s
    ends = np.searchsorted(t_s, t_s[starts] + window_s - 1e-6, "left")
    keep = ends < len(t_f)
    starts, ends = starts[keep], ends[keep]
    if not len(starts):
        return None
    return {"t_f": t_f, "t_s": t_s, "heading": heading, "starts": starts, "ends": ends,
            "d_gnss": p_gnss[ends] - p_gnss[starts], "kf_t": (r.kf_t - t_f[0]) * 1e-9, "window_s": window_s}


def _leg_rms(w: dict, vel: np.ndarray, beta: np.ndarray, crab: np.ndarray, mode: int, cur: np.ndarray) -> float:
    """RMS over the windows ``w`` (:func:`_leg_windows`) of the dead-reckoned displacement less the GNSS one, m:
    the velocity ``vel`` (K, >=2) at the speed filter's steps, turned by ``mode`` (:func:`_dead_reckon_block`),
    the model everywhere (also where the DVL has bottom lock: whether the model explains the motion)."""
    ned = _dead_reckon(w["t_s"], w["kf_t"], np.ascontiguousarray(vel), w["heading"], beta, crab, mode, cur,
                       np.zeros(len(vel), dtype=np.bool_))[2][:, :2]
    e = (ned[w["ends"]] - ned[w["starts"]]) - w["d_gnss"]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def _leg_rms_held_crab(r: State, w: dict, vel: np.ndarray, beta: np.ndarray) -> float:
    """:func:`_leg_rms` of the crab model with the crab read at each window's start and held over it (as the
    outage holds the crab read at its start): the drift angle the velocity measures over the ``align_window_s``
    before the start, less the slip there. A crab held through turns in a current is wrong by the current's
    change of side; the outage's crab applied to the whole leg would hide that."""
    kt_s, t_s = w["kf_t"], w["t_s"]
    drift = np.arctan2(vel[:, 1], vel[:, 0])
    cs, cc = np.concatenate([[0.0], np.cumsum(np.sin(drift))]), np.concatenate([[0.0], np.cumsum(np.cos(drift))])
    win = float(r.cfg["align_window_s"])
    errs = []
    for a, b, dg in zip(w["starts"], w["ends"], w["d_gnss"]):
        hi = int(np.searchsorted(kt_s, t_s[a], "right"))
        lo = int(np.searchsorted(kt_s, t_s[a] - win, "right"))
        lo = min(lo, hi - 1) if hi > 0 else 0
        crab0 = float(np.arctan2(cs[hi] - cs[lo], cc[hi] - cc[lo])) - float(beta[a]) if hi > 0 else 0.0
        sl = slice(a, b + 1)
        n = b + 1 - a
        ned = _dead_reckon(t_s[sl], kt_s, np.ascontiguousarray(vel), w["heading"][sl], np.ascontiguousarray(beta[sl]),
                           np.full(n, crab0), 0, np.zeros((1, 2)), np.zeros(len(vel), dtype=np.bool_))[2]
        errs.append(ned[-1, :2] - ned[0, :2] - dg)
    e = np.asarray(errs)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def _ship_model_fit(r: State, beta_leg: np.ndarray, mode: int) -> dict | None:
    """Does the ship's drift model explain the GNSS leg better than the DVL's own drift angle?

    On the GNSS leg the track is known. Both ways of turning the heading into
    a direction of motion are dead-reckoned over the leg at the GNSS fixes,
    with the heading carried back from the outage by the gyro: the ship model
    (``mode`` 0/1: crab, slip from the yaw rate, current) and the plain one
    (mode 2: the drift angle the DVL measures). Over every window of
    :func:`_leg_windows` each track's displacement is held against the GNSS
    fixes' (moved to the reference point). None when the leg holds no
    window. ``beta_leg`` (i0,) is the slip model's angle at the IMU samples
    before the outage (zeros without slip), rad. The verdict is
    :func:`_choose_ship_model`'s.
    """
    imu_t, i0 = r.imu_t, r.i0
    vel = r.vel_xy
    current_n = None if r.current_g is None else r.current_g.a
    drift0, slip0 = r.drift0, (r.beta_g.a[0] if len(r.beta_g) else 0.0)
    w = _leg_windows(r, r.heading0)
    if w is None:
        return None
    t_f = w["t_f"]
    beta_f = beta_leg[np.clip(np.searchsorted(imu_t[:i0], t_f), 0, max(i0 - 1, 0))] if i0 else np.zeros(len(t_f))
    cur = np.zeros((1, 2)) if current_n is None else current_n
    rms = {}
    for name, m, beta in (("model", mode, beta_f), ("model_no_slip", mode, np.zeros(len(t_f))), ("dvl", 2, beta_f)):
        if name == "model_no_slip" and not np.any(beta_f):
            continue
        if m == 0:
            # the crab is held from the window's start as from the outage's (the drift there less the slip there):
            # judged on the windows after it was read, as the outage will judge it
            rms[name] = _leg_rms_held_crab(r, w, vel, beta)
            continue
        crab = np.full(len(t_f), drift0 - (slip0 if beta is beta_f else 0.0))
        rms[name] = _leg_rms(w, vel, beta, crab, m, cur)
    keep = 1.0 - float(r.cfg["ship_model_margin"])
    slip_fits = "model_no_slip" not in rms or rms["model"] <= keep * rms["model_no_slip"]
    best = rms["model"] if slip_fits else rms["model_no_slip"]
    return {"model_rms_m": rms["model"], "no_slip_rms_m": rms.get("model_no_slip"), "dvl_rms_m": rms["dvl"],
            "slip_fits": slip_fits, "fits": best <= keep * rms["dvl"], "windows": int(len(w["starts"])),
            "window_s": w["window_s"]}
