"""Simulated tier for nav.strapdown: free-inertial navigation on a noise-free simulated trial follows the truth."""

from __future__ import annotations

import numpy as np

from nav import earth
from nav.strapdown import strapdown


def test_free_inertial_follows_the_truth_on_an_ideal_trial(sim_result):
    """Turns, waves, heave, sideslip: 10 minutes of free inertial navigation from the true initial state.

    With error-free IMU samples (the exact interval means of the truth) the
    NED mechanization stays within centimetres of the simulator's trajectory.
    """
    r = sim_result("tokyo-bay-clean", seed=1, duration_s=1200.0, ideal=True)
    trial = r.as_trial()
    imu, tru = trial.imu, trial.truth
    assert tru.t_ns[0] == imu.t_ns[0]
    n = 60_001
    t = (imu.t_ns[:n] - imu.t_ns[0]) * 1e-9
    q, v, llh = strapdown(tru["q_nb_wxyz"][0], tru["v_n"][0], tru["lat_rad"][0], tru["lon_rad"][0],
                          tru["height_m"][0], t, imu["omega_ib_b"][:n], imu["f_ib_b"][:n])
    # compare at the truth epochs (10 Hz) inside the 10 minutes
    kt = np.nonzero(np.isin(tru.t_ns, imu.t_ns[:n]))[0]
    ki = np.searchsorted(imu.t_ns[:n], tru.t_ns[kt])
    ned = np.array([earth.lla_to_ned(llh[i, 0], llh[i, 1], llh[i, 2], tru["lat_rad"][k], tru["lon_rad"][k],
                                     tru["height_m"][k]) for i, k in zip(ki[::50], kt[::50])])
    assert np.abs(ned[:, :2]).max() < 0.05   # m
    assert np.abs(ned[:, 2]).max() < 0.1     # m, the unaided vertical channel
    dv = v[ki] - tru["v_n"][kt]
    assert np.abs(dv).max() < 1e-3           # m/s
    # attitude: the quaternions agree (up to sign) to 1e-7 rad
    dq = np.minimum(np.abs(q[ki] - tru["q_nb_wxyz"][kt]).max(axis=1), np.abs(q[ki] + tru["q_nb_wxyz"][kt]).max(axis=1))
    assert dq.max() < 1e-7
    # and the trajectory is not trivial: the ship turned and rolled
    yaw = np.unwrap(tru["yaw_rad"][kt])
    assert np.ptp(yaw) > np.deg2rad(80) and np.ptp(tru["roll_rad"][kt]) > np.deg2rad(2)
