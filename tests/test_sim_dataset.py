"""The simulated trial as an MCAP dataset: every channel, metadata, and the round trip through nav.dataset."""

from __future__ import annotations

import numpy as np
import pytest

from nav.dataset import load
from schemas.dataset import DatasetReader
from schemas.messages import OUTAGE_START_LABEL
from sim.simulate import CONTRACT_COLUMNS

CHANNELS = {
    "/imu", "/dvl", "/gnss/fix", "/gnss/location", "/gnss/velocity", "/heading", "/attitude/reference", "/depth",
    "/truth/pose", "/truth/imu_error", "/truth/dvl_error", "/truth/heading_error", "/truth/attitude_error",
    "/truth/gnss_error", "/annotations",
}

DURATION_S = 1500.0  # the short_trial fixture: the GNSS leg plus 15 minutes of outage


@pytest.fixture(scope="module")
def short(short_trial, sim_result):
    """The shared short trial (written once per session) and its arrays."""
    return short_trial, sim_result("tokyo-bay-clean", seed=1, duration_s=DURATION_S)


@pytest.fixture(scope="module")
def loaded(short):
    return load(short[0])


def test_every_channel_and_rate(short):
    path, result = short
    summ = DatasetReader(path).summary()
    assert set(summ.channels) == CHANNELS
    rates = {"/imu": 100, "/dvl": 1, "/gnss/fix": 5, "/gnss/location": 5, "/gnss/velocity": 5, "/heading": 5,
             "/attitude/reference": 5, "/depth": 1, "/truth/pose": 10}
    for topic, hz in rates.items():
        assert summ.channels[topic].count == int(DURATION_S * hz), topic
    assert ("config.toml", "application/toml", len(result.scenario.text.encode())) in summ.attachments


def test_round_trip_through_nav_dataset(short, loaded):
    path, result = short
    trial = loaded
    mem = result.as_trial()
    for group, cols in CONTRACT_COLUMNS.items():
        s = trial.streams[group]
        assert set(s) == {"t_ns", *cols}, group
        np.testing.assert_array_equal(s["t_ns"], mem.streams[group]["t_ns"], err_msg=group)
        for c in cols:
            want = np.asarray(mem.streams[group][c]).astype(s[c].dtype)
            if s[c].dtype.kind == "f":  # degrees on the wire for lat/lon: last-bit differences
                np.testing.assert_allclose(s[c], want, rtol=1e-14, atol=0, err_msg=f"{group}.{c}")
            else:
                np.testing.assert_array_equal(s[c], want, err_msg=f"{group}.{c}")
    assert trial.outage_start_ns == result.start_ns + 600 * 10**9
    labels = [a.label for a in trial.annotations]
    assert labels.count(OUTAGE_START_LABEL) == 1 and labels.count("turn") == 4
    assert trial.config_toml == result.scenario.text


def test_metadata(short, loaded):
    path, result = short
    info = loaded.info
    assert info["scenario"] == "tokyo-bay-clean" and info["seed"] == 1
    assert info["outage_start_ns"] == result.outage_start_ns
    assert set(info["sensors"]) == {"imu", "dvl", "gnss", "gyrocompass", "fog", "depth"}
    assert info["sensors"]["gnss"] == {"model": "Trimble SPS855 (simulated)", "rate_hz": 5.0, "topic": "/gnss/fix"}
    assert info["mounting"]["dvl"] == {"lever_arm_m": [18.0, 0.0, 5.0], "misalignment_deg": [0.0, 0.0, 2.6]}
    for dev in ("dvl", "gnss", "gyrocompass", "fog"):
        m = info["mounting"][dev]
        assert len(m["lever_arm_m"]) == 3 and len(m["misalignment_deg"]) == 3
    assert info["origin"]["lat_deg"] == pytest.approx(35.55) and info["origin"]["lon_deg"] == pytest.approx(139.80)
    assert info["vessel"]["length_m"] == 50.0


def test_short_trial_fixture(loaded):
    assert (loaded.end_ns - loaded.start_ns) / 1e9 == pytest.approx(1500.0, abs=0.3)
    assert loaded.outage_start_ns - loaded.start_ns == 600 * 10**9
    assert loaded.has_truth and len(loaded.gnss_fix) == 7500
