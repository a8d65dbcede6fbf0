"""Allan fit: the rate random walk (the +1/2 slope of the Allan deviation) is recovered from a synthetic record.

A white-noise plus bias-random-walk rate record with known N and K (the
noise of sim/scenarios/tokyo-bay-rrw.toml's z gyro, no bias instability):
the IEEE 952 fit must find K within 25 % (a 6-hour record holds few long
clusters) and N within 10 %, and no bias instability the size of either.
"""

from __future__ import annotations

import numpy as np
import pytest

from nav import allan

pytest.importorskip("allantools")

DEG = np.pi / 180.0
RATE_HZ = 10.0
N_TRUE = 0.28 * DEG / 60.0                # 0.28 deg/sqrt(h) as rad/s/sqrt(Hz)
K_TRUE = 30.0 * DEG / 3600.0 / 60.0       # 30 deg/h/sqrt(h) as rad/s^2/sqrt(Hz)


@pytest.mark.parametrize("seed", [1, 2])
def test_fit_recovers_rate_random_walk(seed):
    rng = np.random.default_rng(seed)
    n = int(6 * 3600 * RATE_HZ)
    dt = 1.0 / RATE_HZ
    white = rng.standard_normal(n) * N_TRUE * np.sqrt(RATE_HZ)
    walk = np.cumsum(rng.standard_normal(n) * K_TRUE * np.sqrt(dt))
    x = 1e-3 + white + walk
    curve = allan.allan_deviation(x, RATE_HZ)
    fit = allan.fit_noise(curve, x, duration_s=n * dt)
    assert fit.rate_random_walk == pytest.approx(K_TRUE, rel=0.25)
    assert fit.random_walk == pytest.approx(N_TRUE, rel=0.10)
    # the walk is not mistaken for a flicker floor: B well under the deviation at the crossover
    tau_x = 3.0 * N_TRUE / K_TRUE
    assert fit.bias_instability * allan.BI_FACTOR < 0.5 * np.sqrt(N_TRUE**2 / tau_x + K_TRUE**2 * tau_x / 3.0)


def test_table1_reports_the_rate_random_walk_in_deg_h_rth():
    rng = np.random.default_rng(7)
    n = int(4 * 3600 * RATE_HZ)
    w = rng.standard_normal((n, 3)) * N_TRUE * np.sqrt(RATE_HZ)
    w[:, 2] += np.cumsum(rng.standard_normal(n) * K_TRUE * np.sqrt(1.0 / RATE_HZ))
    f = rng.standard_normal((n, 3)) * 1e-3 + np.array([0.0, 0.0, -9.80665])
    t = allan.table1(w, f, RATE_HZ)
    rrw = t["gyro"]["rate_random_walk_deg_h_rth"]
    assert rrw[2] == pytest.approx(30.0, rel=0.3)
    assert max(rrw[0], rrw[1]) < 3.0
    assert "rate_random_walk_deg_h_rth = [" in allan.config_snippet(t)
