"""On a straight course a DVL-aided INS cannot see its heading: Method 2 must not come to believe it does.

Body-frame DVL velocity sees the heading error only together with the
velocity error it has made (``C_bn (dv + [v x] phi)``); the combination the
filter keeps for that is moved, update by update, by the velocity
corrections, and an extended Kalman filter whose next interval's F ignores
them gains heading information that is not in the data (the EKF
inconsistency of an unobservable direction, Huang, Mourikis and Roumeliotis
2010). Before the fix (nav/method2/kernel.py, the correction counted as
that interval's velocity change) the heading sd stopped growing at 2 deg
while the heading error reached 4 to 5 sd. A noise-free trial but for the
z gyro's bias random walk (30 deg/h/sqrt(h)), white IMU noise and a DVL of
0.01 m/s (the sharper the DVL, the more the spurious information), 10
minutes of GNSS and a turn, then 40 minutes straight without GNSS; the
filter is given exactly that model. Two seeds.
"""

from __future__ import annotations

import numpy as np
import pytest

import sim
from nav import method2
from nav.method2.consistency import evaluate_consistency
from nav.replay import blind

DURATION_S = 3000.0
SEEDS = (1, 2)
OVERRIDES = {
    "imu.gyro.random_walk_deg_rth": [0.3, 0.3, 0.3],
    "imu.accel.random_walk_mps_rth": [0.05, 0.05, 0.05],
    "imu.gyro.rate_random_walk_deg_h_rth": [0.0, 0.0, 30.0],
    "dvl.noise_mps": [0.01, 0.01, 0.01],
    "sea.waves.roll_amplitude_deg": [0.0, 0.0, 0.0], "sea.waves.pitch_amplitude_deg": [0.0, 0.0],
    "sea.waves.heave_amplitude_m": [0.0, 0.0], "sea.waves.yaw_amplitude_deg": [0.0, 0.0],
    "route.segments": [{"straight_s": 150.0}, {"turn_deg": 90.0}, {"straight_s": 120.0}, {"turn_deg": -120.0},
                       {"straight_s": 4000.0}],
}


def _config(scenario) -> method2.Method2Config:
    g, a = scenario.data["imu"]["gyro"], scenario.data["imu"]["accel"]
    imu = {"gyro": {"random_walk_deg_rth": g["random_walk_deg_rth"], "bias_instability_deg_h": [0.0, 0.0, 0.0],
                    "rate_random_walk_deg_h_rth": g["rate_random_walk_deg_h_rth"], "static_bias_deg_s": [1e-3] * 3},
           "accel": {"random_walk_mps_rth": a["random_walk_mps_rth"], "bias_instability_mps2": [0.0, 0.0, 0.0],
                     "rate_random_walk_mps2_rth": [0.0, 0.0, 0.0], "static_bias_mps2": [1e-3] * 3}}
    return method2.Method2Config.from_dict({"imu": imu, "dvl_sd_mps": [0.01, 0.01, 0.01]})


@pytest.mark.parametrize("seed", SEEDS)
def test_heading_error_stays_within_its_sd_on_a_straight_course(seed):
    scenario = sim.load_scenario("tokyo-bay-rrw").ideal().with_overrides(OVERRIDES)
    trial = sim.simulate(scenario, seed, duration_s=DURATION_S).as_trial()
    t_out = trial.outage_start_ns
    tr = method2.run(blind(trial, t_out), t_out, _config(scenario))
    evaluate_consistency(tr, trial, t_out)
    z = tr["consistency/normalized_error"]
    late = z.t_ns >= t_out + int(25 * 60e9)            # the last 15 minutes of the outage
    z_heading = np.asarray(z.values)[late, 2]
    assert np.abs(z_heading).max() < 3.0, f"seed {seed}: heading error up to {np.abs(z_heading).max():.1f} sd"
    sd = tr["covariance/sd"]
    sd_deg = np.degrees(np.asarray(sd.values)[:, 2])
    k_out, k_end = np.searchsorted(sd.t_ns, [t_out, sd.t_ns[-1]])
    # and its sd grew as the bias wandered: from the leg's fraction of a degree to degrees
    assert sd_deg[k_out] < 0.5 and sd_deg[k_end - 1] > 2.5
