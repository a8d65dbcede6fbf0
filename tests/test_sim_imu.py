"""The simulated IMU: consistent with the WGS-84 strapdown equations, and with the configured noise statistics."""

from __future__ import annotations

import allantools
import numpy as np
import pytest

import sim
from nav import earth
from sim import noise

# --------------------------------------------------------------------------- strapdown consistency


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rv2q(v):
    a = np.linalg.norm(v)
    if a < 1e-12:
        return np.array([1.0, *(0.5 * v)])
    return np.array([np.cos(a / 2), *(np.sin(a / 2) * v / a)])


def _q2C(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_noise_free_imu_integrates_to_the_truth():
    """A textbook strapdown (Savage coning/sculling, Groves Eq. 5.54) on ideal samples follows the truth.

    35 s with waves and a whole 90-degree turn at 5 deg/s: the samples are
    mean rate and mean specific force over each interval, consistent with
    nav.earth's gravity, earth rate and transport rate.
    """
    r = sim.simulate("tokyo-bay-clean", 1, 35.0, ideal=True,
                     overrides={"route.segments": [{"straight_s": 2.0}, {"turn_deg": 90.0, "rate_deg_s": 5.0}]})
    w, f = r.streams["imu"]["omega_ib_b"], r.streams["imu"]["f_ib_b"]
    dt = 0.01
    k0 = r.motion.kinematics(np.array([0.0]))
    q, v = k0["q_nb_wxyz"][0].copy(), k0["v_n"][0].copy()
    lat, lon, h = k0["lat"][0], k0["lon"][0], k0["h"][0]
    dth_prev, dv_prev = w[0] * dt, f[0] * dt
    for i in range(1, len(w)):
        dth, dv = w[i] * dt, f[i] * dt
        coning = np.cross(dth_prev, dth) / 12.0
        sculling = (np.cross(dth_prev, dv) + np.cross(dv_prev, dth)) / 12.0
        w_ie, w_en = earth.omega_ie_n(lat), earth.omega_en_n(lat, h, v)
        w_in = w_ie + w_en
        C = _q2C(q)
        dv_n = C @ (dv + 0.5 * np.cross(dth, dv) + sculling) - 0.5 * np.cross(w_in * dt, C @ dv)
        g = np.array([0.0, 0.0, earth.gravity(lat, h)])
        v_old = v
        v = v + dv_n + (g - np.cross(2 * w_ie + w_en, v)) * dt
        q = _qmul(_rv2q(-w_in * dt), _qmul(q, _rv2q(dth + coning)))
        q /= np.linalg.norm(q)
        R_N, R_E = earth.radii(lat)
        vm = 0.5 * (v + v_old)
        h -= vm[2] * dt
        lat += vm[0] / (R_N + h) * dt
        lon += vm[1] / ((R_E + h) * np.cos(lat)) * dt
        dth_prev, dv_prev = dth, dv
    k = r.motion.kinematics(np.array([(len(w) - 1) * dt]))
    R_N, R_E = earth.radii(lat)
    assert abs(np.rad2deg(k["yaw"][0] - k0["yaw"][0])) > 80  # the turn happened
    north, east = (lat - k["lat"][0]) * R_N, (lon - k["lon"][0]) * R_E * np.cos(lat)
    assert np.hypot(north, east) < 0.005 and abs(h - k["h"][0]) < 0.01
    assert np.max(np.abs(v - k["v_n"][0])) < 2e-4
    qt = k["q_nb_wxyz"][0]
    dq = _qmul(np.array([qt[0], -qt[1], -qt[2], -qt[3]]), q)
    assert np.max(np.abs(2 * dq[1:])) < 1e-7  # rad


def test_ideal_imu_at_rest_senses_earth_rate_and_gravity():
    r = sim.simulate("static", 1, 10.0, ideal=True)
    lat = np.deg2rad(35.6666)
    w = r.streams["imu"]["omega_ib_b"]
    f = r.streams["imu"]["f_ib_b"]
    assert np.linalg.norm(w, axis=1) == pytest.approx(earth.OMEGA_IE, rel=1e-9)
    assert np.linalg.norm(f, axis=1) == pytest.approx(earth.gravity(lat, 36.7 + 5.0), rel=1e-9)
    # the vertical component of earth rate: -OMEGA sin(lat) along down, level IMU
    assert w[:, 2] == pytest.approx(-earth.OMEGA_IE * np.sin(lat), rel=1e-9)


# --------------------------------------------------------------------------- noise statistics (static scenario)


@pytest.fixture(scope="module")
def static_3h(sim_result):
    return sim_result("static", seed=3)


def _adev(x, rate, taus):
    t, ad, _, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=np.asarray(taus, dtype=float))
    return t, ad


def test_allan_deviation_at_1s_matches_the_noise_density(static_3h):
    r = static_3h
    m = r.info["imu_error_model"]
    x = r.streams["imu"]["omega_ib_b"][:360_000]  # the first hour is plenty at tau = 1 s
    a = r.streams["imu"]["f_ib_b"][:360_000]
    for axis in range(3):
        _, ad = _adev(x[:, axis], 100.0, [1.0])
        assert ad[0] == pytest.approx(m["gyro"]["random_walk_rad_s_rthz"][axis], rel=0.10)
        _, ad = _adev(a[:, axis], 100.0, [1.0])
        assert ad[0] == pytest.approx(m["accel"]["random_walk_mps2_rthz"][axis], rel=0.10)


def test_allan_floor_matches_the_bias_instability(static_3h):
    """Between 100 s and 300 s the curve sits on the flicker floor 0.664 B (plus the white-noise slope).

    Three hours give about 100 independent windows at 100 s: each axis within
    30 %, all six axes together within 10 %.
    """
    r = static_3h
    m = r.info["imu_error_model"]
    x = r.streams["imu"]["omega_ib_b"]
    ratios = []
    for data, p, n_key, b_key in ((x, m["gyro"], "random_walk_rad_s_rthz", "bias_instability_rad_s"),
                                  (r.streams["imu"]["f_ib_b"], m["accel"], "random_walk_mps2_rthz", "bias_instability_mps2")):
        for axis in range(3):
            taus, ad = _adev(data[:, axis], 100.0, [100.0, 200.0, 300.0])
            model = np.sqrt(p[n_key][axis] ** 2 / taus + (noise.FLICKER_FLOOR * p[b_key][axis]) ** 2)
            ratios.append(ad / model)
    ratios = np.array(ratios)
    assert np.all(np.abs(ratios - 1.0) < 0.30), ratios
    assert abs(ratios.mean() - 1.0) < 0.10
    # the mean over hours is the static bias plus the earth rate sensed
    w_ie_b = r.motion.kinematics(np.array([0.0]))["omega_ib_b"][0]
    mean = x.mean(axis=0) - w_ie_b
    sd_bi = np.asarray(m["gyro"]["bias_instability_rad_s"]) * 2.0  # generous: a few flicker sd
    assert np.all(np.abs(mean - np.asarray(m["gyro"]["static_bias_rad_s"])) < sd_bi)


def test_flicker_components_are_flat_across_the_band():
    comps = noise.flicker_components(10.0, 3000.0)
    taus = np.logspace(1, np.log10(3000.0), 20)
    adev = np.sqrt(sum(noise.gm_allan_variance(taus, sd, tc) for sd, tc in comps))
    assert np.all(np.abs(adev - 1.0) < 0.05)


def test_gauss_markov_matches_its_closed_form_allan_variance():
    x = noise.gauss_markov(np.random.default_rng(5), 200_000, 0.1, [1.0], 20.0)[:, 0]
    taus, ad = _adev(x, 10.0, [1.0, 10.0, 40.0])
    assert np.allclose(ad, np.sqrt(noise.gm_allan_variance(taus, 1.0, 20.0)), rtol=0.1)


def test_temperature_and_its_bias():
    r = sim.simulate("tokyo-bay-clean", 2, 600.0)
    t = r.imu_truth["temperature_c"]
    assert t[0] == pytest.approx(26.0) and 26.0 < t[-1] < 27.0
    read = r.streams["imu"]["temperature_c"]
    assert np.std(read - t) == pytest.approx(0.02, rel=0.1)
