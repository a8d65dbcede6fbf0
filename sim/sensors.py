"""Sensor error models. Each function returns the sensor's stream and its truth error stream.

Column names follow ``nav.dataset`` (the array contract) so that a SimResult
reads like a loaded Trial. Every error state is kept as truth. Parameters come
from the scenario sections documented in ``sim/scenarios/tokyo-bay-clean.toml``;
each random process draws from its own named stream (:func:`sim.noise.stream`).
"""

from __future__ import annotations

import numpy as np

from nav import earth
from sim import noise
from sim.motion import Motion, rotation_from_deg

DEG_H = np.deg2rad(1.0) / 3600.0  # 1 deg/h in rad/s
STANDARD_G = 9.80665              # m/s^2 per g (g-sensitivity is given per g)
#: (row, column) of the six off-diagonal cross-coupling terms [xy, xz, yx, yz, zx, zy]
_OFF_DIAGONAL = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def _wrap_2pi(a):
    return np.mod(a, 2.0 * np.pi)


def lever_velocity_n(kin: dict, r_b: np.ndarray) -> np.ndarray:
    """Velocity over ground (n) of a point at lever arm r_b (m, b) from the IMU.

    v = v_n + C_nb (omega_eb_b x r_b), omega_eb_b = omega_nb_b + C_bn omega_en_n
    (Groves Eq. 2.165 with the earth-fixed frame).
    """
    C = kin["C_nb"]
    omega_eb_b = kin["omega_nb_b"] + np.einsum("nji,nj->ni", C, kin["omega_en_n"])
    return kin["v_n"] + np.einsum("nij,nj->ni", C, np.cross(omega_eb_b, r_b))


def lever_position(kin: dict, r_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, longitude (rad), height (m) of a point at lever arm r_b from the IMU."""
    d_n = np.einsum("nij,j->ni", kin["C_nb"], r_b)
    return offset_lla(kin["lat"], kin["lon"], kin["h"], d_n)


def offset_lla(lat, lon, h, d_n):
    """Geodetic position moved by a small NED offset d_n (m), shape (N, 3)."""
    R_N, R_E = earth.radii(lat)
    return (lat + d_n[:, 0] / (R_N + h), lon + d_n[:, 1] / ((R_E + h) * np.cos(lat)), h - d_n[:, 2])


# --------------------------------------------------------------------------- IMU


def imu_noise_table(imu: dict) -> dict:
    """The IMU's noise as a datasheet or a bench Allan run states it: the ``[imu]`` table of ``seatrial allan``.

    Angle and velocity random walk (deg/sqrt(h), m/s/sqrt(h)), bias
    instability (deg/h, m/s^2), rate random walk (deg/h/sqrt(h),
    m/s^2/sqrt(h)) and static bias (deg/s, m/s^2: what a bench measures; its
    size is the turn-on uncertainty at sea), per axis x, y, z: the paper's
    Table 1. The dataset's ``imu_noise`` metadata, which Method 2 takes as its
    error model where its configuration leaves the defaults
    (``nav.method2.config.resolve_imu_noise``). The deterministic errors
    (scale factor, axis non-orthogonality, g-sensitivity, temperature,
    mounting) are not in it: no Allan run gives them (they stay truth only,
    ``imu_error_model``). A random walk of zero on an axis is left out: a
    filter cannot take a white noise of zero.
    """
    g, a = imu["gyro"], imu["accel"]
    out = {"gyro": {}, "accel": {}}
    for group, src, keys in (("gyro", g, ("random_walk_deg_rth", "bias_instability_deg_h", "rate_random_walk_deg_h_rth",
                                          "static_bias_deg_s")),
                             ("accel", a, ("random_walk_mps_rth", "bias_instability_mps2", "rate_random_walk_mps2_rth",
                                           "static_bias_mps2"))):
        for k in keys:
            v = [float(x) for x in src[k]]
            if k.startswith("random_walk") and not all(x > 0 for x in v):
                continue
            out[group][k] = v
    return out


def imu_model_si(imu: dict) -> dict:
    """The IMU error parameters in SI units (rad/s, m/s^2, root-PSD per sqrt(Hz))."""
    g, a = imu["gyro"], imu["accel"]
    d2r = np.deg2rad
    return {
        "gyro": {
            "static_bias_rad_s": list(d2r(g["static_bias_deg_s"])),
            "random_walk_rad_s_rthz": list(d2r(g["random_walk_deg_rth"]) / 60.0),
            "bias_instability_rad_s": list(np.asarray(g["bias_instability_deg_h"]) * DEG_H),
            "rate_random_walk_rad_s2_rthz": list(np.asarray(g["rate_random_walk_deg_h_rth"]) * DEG_H / 60.0),
            "scale_factor": list(np.asarray(g["scale_factor_ppm"]) * 1e-6),
            "temperature_coeff_rad_s_per_c": list(d2r(g["temperature_coeff_deg_s_per_c"])),
            "noise_sd_rad_s": list(d2r(g["noise_sd_deg_s"])),
            "nonorthogonality_rad": list(np.asarray(g["nonorthogonality_mrad"]) * 1e-3),
            "g_sensitivity_rad_s_per_mps2": list(d2r(g["g_sensitivity_deg_s_per_g"]) / STANDARD_G),
        },
        "accel": {
            "static_bias_mps2": list(map(float, a["static_bias_mps2"])),
            "random_walk_mps2_rthz": list(np.asarray(a["random_walk_mps_rth"]) / 60.0),
            "bias_instability_mps2": list(map(float, a["bias_instability_mps2"])),
            "rate_random_walk_mps3_rthz": list(np.asarray(a["rate_random_walk_mps2_rth"]) / 60.0),
            "scale_factor": list(np.asarray(a["scale_factor_ppm"]) * 1e-6),
            "temperature_coeff_mps2_per_c": list(map(float, a["temperature_coeff_mps2_per_c"])),
            "noise_sd_mps2": list(map(float, a["noise_sd_mps2"])),
            "nonorthogonality_rad": list(np.asarray(a["nonorthogonality_mrad"]) * 1e-3),
        },
        "mounting_misalignment_rad": list(d2r(imu["mounting_misalignment_deg"])),
        "bias_instability_band_s": list(map(float, imu["bias_instability"]["band_s"])),
        "rate_hz": float(imu["rate_hz"]),
    }


def cross_coupling(scale, nonorthogonality) -> np.ndarray:
    """M = I + diag(scale) + N: the sensed vector is M times the true one (N the off-diagonal terms)."""
    m = np.eye(3) + np.diag(np.asarray(scale, dtype=float))
    for (i, j), v in zip(_OFF_DIAGONAL, nonorthogonality):
        m[i, j] += v
    return m


def lowpass_for_sd(ratio: np.ndarray) -> np.ndarray:
    """Pole a of y_k = a y_k-1 + (1 - a) w_k that scales white noise's sd by ``ratio`` (unit gain at 0 Hz).

    var(y) / var(w) = (1 - a) / (1 + a) = ratio^2, so a = (1 - ratio^2) / (1 + ratio^2).
    """
    r2 = np.asarray(ratio, dtype=float) ** 2
    return (1.0 - r2) / (1.0 + r2)


def _filtered_white(white: np.ndarray, target_sd, white_sd) -> np.ndarray:
    """The white noise through a first-order low-pass per axis whose output sd is target_sd (0: unfiltered)."""
    from scipy.signal import lfilter

    out = white
    for j, (sd, w_sd) in enumerate(zip(target_sd, white_sd)):
        if sd > 0 and w_sd > 0 and sd < w_sd:
            a = float(lowpass_for_sd(sd / w_sd))
            if out is white:
                out = white.copy()
            if len(white):  # start in the filter's steady state: y_0 = w_0 * sd / w_sd
                zi = [white[0, j] * (sd / w_sd - (1.0 - a))]
                out[:, j] = lfilter([1.0 - a], [1.0, -a], white[:, j], zi=zi)[0]
    return out


def imu(motion: Motion, imu_cfg: dict, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """IMU samples: mean rate and mean specific force over each interval, plus errors.

    sample = M * (C_sb mean_true) + bias(t) + G f + white,  M = I + diag(s) + N
    (scale factor s, non-orthogonality N), C_sb the IMU's mounting
    misalignment from the ship's axes, G the gyro's g-sensitivity (gyro only),
    bias = static + flicker (bias instability) + rate random walk + temperature
    coefficient * (T - T_ref), T the temperature curve plus its wander.
    White noise per sample has sd N * sqrt(rate) (N = random walk, root-PSD),
    or, with noise_sd set, that noise through a first-order low-pass to the
    given sd. An error source that is zero is skipped (no arithmetic, no
    random draws), so turning one on leaves every other stream as it was.
    """
    fs = float(imu_cfg["rate_hz"])
    dt = 1.0 / fs
    n = len(t_s)
    m = imu_model_si(imu_cfg)
    band = m["bias_instability_band_s"]
    omega_true, f_true = motion.imu_means(t_s, dt)
    mis = np.asarray(m["mounting_misalignment_rad"])
    if np.any(mis):  # the IMU case frame s, rotated from b: x_s = C_bs^T x_b
        C_bs = rotation_from_deg(np.rad2deg(mis))
        omega_sensed, f_sensed = omega_true @ C_bs, f_true @ C_bs
    else:
        omega_sensed, f_sensed = omega_true, f_true
    tc = imu_cfg["temperature"]
    temp_true = tc["final_c"] + (tc["initial_c"] - tc["final_c"]) * np.exp(-t_s / tc["time_constant_s"])
    if tc["wander_sd_c"] > 0:
        temp_true = temp_true + noise.gauss_markov(noise.stream(seed, "imu.temperature.wander"), n, dt,
                                                   [tc["wander_sd_c"]], tc["wander_tau_s"])[:, 0]
    temp_read = temp_true + noise.white(noise.stream(seed, "imu.temperature"), n, tc["noise_c"])
    out = {}
    for sensor, true, sensed in (("gyro", omega_true, omega_sensed), ("accel", f_true, f_sensed)):
        p = m[sensor]
        if sensor == "gyro":
            arw, bi, rrw, tco = (p["random_walk_rad_s_rthz"], p["bias_instability_rad_s"],
                                 p["rate_random_walk_rad_s2_rthz"], p["temperature_coeff_rad_s_per_c"])
            static, noise_sd = p["static_bias_rad_s"], p["noise_sd_rad_s"]
        else:
            arw, bi, rrw, tco = (p["random_walk_mps2_rthz"], p["bias_instability_mps2"],
                                 p["rate_random_walk_mps3_rthz"], p["temperature_coeff_mps2_per_c"])
            static, noise_sd = p["static_bias_mps2"], p["noise_sd_mps2"]
        bias = (np.asarray(static)[None, :]
                + noise.flicker(seed, f"imu.{sensor}.bias_instability", n, dt, bi, band)
                + noise.random_walk(noise.stream(seed, f"imu.{sensor}.rate_random_walk"), n, dt, rrw)
                + np.outer(temp_true - tc["reference_c"], tco))
        if sensor == "gyro" and np.any(p["g_sensitivity_rad_s_per_mps2"]):
            bias = bias + f_sensed @ np.asarray(p["g_sensitivity_rad_s_per_mps2"]).reshape(3, 3).T
        white_sd = np.asarray(arw) * np.sqrt(fs)
        white = noise.white(noise.stream(seed, f"imu.{sensor}.white"), n, white_sd)
        if np.any(noise_sd):
            white = _filtered_white(white, noise_sd, white_sd)
        if np.any(p["nonorthogonality_rad"]):
            scaled = sensed @ cross_coupling(p["scale_factor"], p["nonorthogonality_rad"]).T
        else:
            scaled = sensed * (1.0 + np.asarray(p["scale_factor"]))
        meas = scaled + bias + white
        if sensor == "accel":
            # the accelerometers' truth bias is their error at the sensed specific force less the white noise:
            # on a level ship the scale factor and axis errors act on gravity as a constant bias would, and no
            # bias state (nor any filter without their own states) can tell them apart
            bias = bias + (scaled - sensed)
        out[sensor] = (meas, bias, white, true)
    stream = {
        "omega_ib_b": out["gyro"][0], "f_ib_b": out["accel"][0], "temperature_c": temp_read,
        "sequence": np.arange(n, dtype=np.int64) & 0xFFFFFFFF, "status": np.zeros(n, dtype=np.int64),
    }
    truth = {
        "gyro_bias_b": out["gyro"][1], "accel_bias_b": out["accel"][1], "temperature_c": temp_true,
        "gyro_white_b": out["gyro"][2], "accel_white_b": out["accel"][2],
        "omega_ib_b": out["gyro"][3], "f_ib_b": out["accel"][3],
    }
    return {"imu": stream, "imu_full_truth": truth}


# --------------------------------------------------------------------------- DVL


def _dvl_jumps(rng: np.random.Generator, cfg: dict, n: int, rate_hz: float) -> np.ndarray:
    """(n, 3) jump vectors in d: Poisson events, each a few pings long, x-y plane."""
    jumps = np.zeros((n, 3))
    rate = cfg["rate_per_h"] / 3600.0
    if rate <= 0 or n == 0:
        return jumps
    t = 0.0
    end = n / rate_hz
    while True:
        gap, u_len, u_mag, u_dir = rng.random(4)
        t += -np.log1p(-gap) / rate
        if t >= end:
            return jumps
        pings = int(cfg["min_pings"] + np.floor(u_len * (cfg["max_pings"] - cfg["min_pings"] + 1)))
        mag = cfg["min_mps"] + u_mag * (cfg["max_mps"] - cfg["min_mps"])
        ang = 2.0 * np.pi * u_dir
        i0 = int(np.ceil(t * rate_hz - 1e-9))
        jumps[i0 : i0 + pings, 0] += mag * np.cos(ang)
        jumps[i0 : i0 + pings, 1] += mag * np.sin(ang)


KNOT = 1852.0 / 3600.0  # m/s


def bridge_display(v_d: np.ndarray, t_s: np.ndarray, display: dict, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The DVL as the paper had it: the bridge display read by eye at irregular moments and transcribed.

    The display shows each ping's Vx, Vy rounded to ``resolution_kn`` knots
    (no vertical speed: written as 0). A person reads it at moments whose
    gaps are uniform in ``read_gap_s``; each record (at the DVL's rate) holds
    the reading last taken at or before it, which shows the last ping at or
    before that moment. Returns the transcribed velocities and, per record,
    the time (s) of the ping its reading showed.
    """
    n = len(t_s)
    out = np.zeros_like(v_d)
    if n == 0:
        return out, np.zeros(0)
    lo, hi = (float(x) for x in display["read_gap_s"])
    end = float(t_s[-1])
    span = end - float(t_s[0])
    gaps = lo + (hi - lo) * rng.random(int(span / lo) + 2)
    reads = float(t_s[0]) + np.concatenate([[0.0], np.cumsum(gaps)])
    reads = reads[reads <= end + 1e-9]
    ping = np.searchsorted(t_s, reads + 1e-9, "right") - 1          # the ping the display shows at each reading
    reading = np.searchsorted(reads, np.asarray(t_s) + 1e-9, "right") - 1  # the reading each record holds
    src = ping[reading]
    step = float(display["resolution_kn"]) * KNOT
    out[:, :2] = np.round(v_d[src, :2] / step) * step
    return out, np.asarray(t_s, dtype=float)[src]


def dvl(motion: Motion, cfg: dict, draft_m: float, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """DVL pings: bottom track and water track velocity of the transducer in d.

    v_meas = (1 + scale) C_db v_dvl_b + noise + jump; bottom lock lost where
    the depth below the transducer exceeds max_bottom_range_m.
    """
    n = len(t_s)
    kin = motion.kinematics(t_s)
    r = np.asarray(cfg["lever_arm_m"], dtype=float)
    C_bd = rotation_from_deg(cfg["misalignment_deg"])
    v_dvl_n = lever_velocity_n(kin, r)
    to_d = lambda v_n: np.einsum("nji,nj->ni", kin["C_nb"], v_n) @ C_bd  # noqa: E731  (C_db C_bn v)
    v_d_true = to_d(v_dvl_n)
    c = motion.current(t_s)
    current_n = np.column_stack([c, np.zeros(n)])
    vw_d_true = to_d(v_dvl_n - current_n)
    scale = cfg["scale_error"]
    bt_noise = noise.white(noise.stream(seed, "dvl.bottom.white"), n, cfg["noise_mps"])
    wt_noise = noise.white(noise.stream(seed, "dvl.water.white"), n, cfg["water_noise_mps"])
    jumps = _dvl_jumps(noise.stream(seed, "dvl.jumps"), cfg["jumps"], n, float(cfg["rate_hz"]))
    depth_bt = motion.sea_depth(t_s) - draft_m
    lock = depth_bt <= cfg["max_bottom_range_m"]
    v_meas = (1.0 + scale) * v_d_true + bt_noise + jumps
    display = cfg["display"]
    reading_t = None
    if display["enabled"]:
        v_meas, reading_t = bridge_display(v_meas, t_s, display, noise.stream(seed, "dvl.display.reads"))
    err = v_meas - v_d_true
    v_meas[~lock] = np.nan
    err[~lock] = np.nan
    water = bool(cfg["water_track"])
    vw = (1.0 + scale) * vw_d_true + wt_noise if water else np.full((n, 3), np.nan)
    alt = depth_bt + noise.white(noise.stream(seed, "dvl.altitude"), n, cfg["altitude_noise_m"])
    alt[~lock] = np.nan
    status = np.where(lock, 2, 0) | (1 if water else 0)
    stream = {
        "v_d": v_meas, "bottom_lock": lock, "water_v_d": vw, "water_lock": np.full(n, water),
        "depth_m": alt, "status": status.astype(np.int64),
    }
    truth = {
        "velocity_error_d": err, "jump_d": jumps, "scale_error": np.full(n, scale),
        "reading_time_s": reading_t if reading_t is not None else np.asarray(t_s, dtype=float),
        "misalignment_yaw_rad": np.full(n, np.deg2rad(cfg["misalignment_deg"][2])), "bottom_lock": lock,
        "v_d_true": v_d_true, "water_v_d_true": vw_d_true, "noise_d": bt_noise,
    }
    return {"dvl": stream, "truth_dvl_error": truth}


# --------------------------------------------------------------------------- GNSS


def gnss(motion: Motion, cfg: dict, geoid_m: float, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """RTK GNSS fixes and velocity of the antenna (lever arm from the IMU)."""
    n = len(t_s)
    dt = 1.0 / float(cfg["rate_hz"])
    kin = motion.kinematics(t_s)
    r = np.asarray(cfg["lever_arm_m"], dtype=float)
    lat, lon, h = lever_position(kin, r)
    v_true = lever_velocity_n(kin, r)
    pos_err = (noise.white(noise.stream(seed, "gnss.position.white"), n, cfg["position_white_m"])
               + noise.gauss_markov(noise.stream(seed, "gnss.position.wander"), n, dt, cfg["position_wander_m"],
                                    cfg["position_wander_tau_s"]))
    vel_err = noise.white(noise.stream(seed, "gnss.velocity.white"), n, cfg["velocity_noise_mps"])
    lat_m, lon_m, h_m = offset_lla(lat, lon, h, pos_err)
    v_m = v_true + vel_err
    # satellites in view: a slow random change each minute, within +/-3 of the nominal count
    per_min = max(1, int(np.ceil(n * dt / 60.0)) + 1)
    steps = noise.stream(seed, "gnss.satellites").integers(-1, 2, per_min)
    sats_min = np.clip(int(cfg["satellites"]) + np.cumsum(steps), int(cfg["satellites"]) - 3, int(cfg["satellites"]) + 3)
    sats = np.clip(sats_min[(t_s // 60.0).astype(int)], 4, 40)
    hdop = np.round(cfg["hdop"] * np.sqrt(cfg["satellites"] / sats), 1)
    sd = cfg["reported_sd_m"]
    fix = {
        "lat_rad": lat_m, "lon_rad": lon_m, "height_m": h_m, "quality": np.full(n, 4, dtype=np.int64),
        "satellites": sats.astype(np.int64), "hdop": hdop,
        "sd_n_m": np.full(n, sd[0]), "sd_e_m": np.full(n, sd[1]), "sd_d_m": np.full(n, sd[2]),
        "geoid_separation_m": np.full(n, geoid_m), "correction_age_s": np.full(n, cfg["correction_age_s"]),
    }
    vel = {
        "v_n": v_m, "speed_mps": np.hypot(v_m[:, 0], v_m[:, 1]),
        "course_rad": _wrap_2pi(np.arctan2(v_m[:, 1], v_m[:, 0])),
        "speed_sd_mps": np.full(n, float(np.hypot(*cfg["velocity_noise_mps"][:2]) / np.sqrt(2.0))),
    }
    truth = {"position_error_n": pos_err, "velocity_error_n": vel_err,
             "lat_rad_true": lat, "lon_rad_true": lon, "height_m_true": h, "v_n_true": v_true}
    return {"gnss_fix": fix, "gnss_vel": vel, "truth_gnss_error": truth}


def gnss_gsv(cfg: dict, t_s: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """The satellites in view (GSV) at times ``t_s``: PRN, elevation, azimuth, C/N0 (dB-Hz; NaN: not tracked).

    ``satellites`` + 4 satellites (the fix uses fewer than are in view), each
    on a slow pass: elevation and azimuth drift by a few degrees in ten
    minutes (folded into 5-85 deg), C/N0 = ``cn0_zenith_dbhz`` less 15 dB
    at the horizon (as the sine of the elevation), plus white noise of
    ``cn0_white_db``; below ``cn0_track_dbhz`` not tracked (NaN). A jammer (sim.attack) pulls every C/N0 down.
    """
    n, k = len(t_s), int(cfg["satellites"]) + 4
    rng = noise.stream(seed, "gnss.gsv.geometry")
    prn = np.sort(rng.choice(np.arange(1, 33), size=min(k, 32), replace=False))
    k = len(prn)
    el0, az0 = rng.uniform(5.0, 85.0, k), rng.uniform(0.0, 360.0, k)
    el_rate, az_rate = rng.uniform(-0.01, 0.01, k), rng.uniform(-0.01, 0.01, k)  # deg/s
    el = el0[None, :] + el_rate[None, :] * t_s[:, None]
    el = 5.0 + np.abs(np.mod(el - 5.0 + 80.0, 160.0) - 80.0)  # folded back into [5, 85]
    az = np.mod(az0[None, :] + az_rate[None, :] * t_s[:, None], 360.0)
    cn0 = (float(cfg["cn0_zenith_dbhz"]) - 15.0 * (1.0 - np.sin(np.deg2rad(el)))
           + noise.stream(seed, "gnss.gsv.cn0").standard_normal((n, k)) * float(cfg["cn0_white_db"]))
    cn0 = np.where(cn0 < float(cfg["cn0_track_dbhz"]), np.nan, cn0)
    return {"prn": np.broadcast_to(prn, (n, k)).copy(), "elevation_deg": el, "azimuth_deg": az, "cn0_dbhz": cn0}


# --------------------------------------------------------------------------- gyrocompass, FOG, depth


def gyrocompass(motion: Motion, cfg: dict, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """True heading + settle-point error + slow wander + white noise; rate of turn + noise."""
    n = len(t_s)
    dt = 1.0 / float(cfg["rate_hz"])
    _, _, yaw = motion.euler(t_s)
    _, _, dyaw = motion.euler(t_s, 1)
    d2r = np.deg2rad
    err = (d2r(cfg["settle_point_error_deg"])
           + noise.gauss_markov(noise.stream(seed, "gyrocompass.wander"), n, dt, [d2r(cfg["wander_sd_deg"])],
                                cfg["wander_tau_s"])[:, 0]
           + noise.white(noise.stream(seed, "gyrocompass.white"), n, d2r(cfg["white_deg"])))
    rot = dyaw + noise.white(noise.stream(seed, "gyrocompass.rot"), n, d2r(cfg["rate_of_turn_noise_deg_min"]) / 60.0)
    mis = d2r(cfg["misalignment_deg"][2])
    stream = {"heading_rad": _wrap_2pi(yaw + mis + err), "rot_rad_s": rot, "valid": np.ones(n, dtype=bool)}
    return {"heading": stream, "truth_heading_error": {"heading_error_rad": err}}


def fog(motion: Motion, cfg: dict, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """Reference roll and pitch: true + bias + slow wander + white noise."""
    n = len(t_s)
    dt = 1.0 / float(cfg["rate_hz"])
    roll, pitch, _ = motion.euler(t_s)
    d2r = np.deg2rad
    err = (d2r(np.asarray(cfg["bias_deg"]))[None, :]
           + noise.gauss_markov(noise.stream(seed, "fog.wander"), n, dt, d2r(cfg["wander_sd_deg"]) * np.ones(2),
                                cfg["wander_tau_s"])
           + noise.white(noise.stream(seed, "fog.white"), n, d2r(cfg["white_deg"]) * np.ones(2)))
    mis = d2r(np.asarray(cfg["misalignment_deg"]))
    stream = {"roll_rad": roll + mis[0] + err[:, 0], "pitch_rad": pitch + mis[1] + err[:, 1]}
    return {"attitude_ref": stream, "truth_attitude_error": {"roll_error_rad": err[:, 0], "pitch_error_rad": err[:, 1]}}


def depth(motion: Motion, cfg: dict, draft_m: float, t_s: np.ndarray, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """Depth below the transducer (at the keel) with white noise; offset = draft (to the waterline)."""
    n = len(t_s)
    d = motion.sea_depth(t_s) - draft_m + noise.white(noise.stream(seed, "depth.white"), n, cfg["noise_m"])
    return {"depth": {"depth_m": d, "offset_m": np.full(n, draft_m)}}
