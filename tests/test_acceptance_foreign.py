"""Acceptance: a dataset from another system, as a user with their own logger would bring it.

A folder of hand-written CSV tables with only the documented columns (no
dataset.json, no truth, no mounting metadata, no outage mark; GNSS velocity
as speed and course only, as a receiver sending VTG gives it) is imported,
inspected and replayed against RTK GNSS.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from seatrial import cli

TRIAL_S = 400.0  # shorter than the GNSS leg: the trial marks no outage


def _write_csv(path, header, columns, fmt):
    """time_ns (int, exact) then the float columns, one row per sample."""
    t_ns, table = columns[0], np.column_stack(columns[1:]).astype(float)
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for t, row in zip(t_ns.tolist(), table):
            fh.write(",".join([str(t)] + [f.format(v) for f, v in zip(fmt[1:], row)]) + "\n")


@pytest.fixture(scope="module")
def foreign_dir(sim_trial, tmp_path_factory):
    """The simulated trial's sensor streams, written as a stranger's logger would: CSV, required columns only."""
    from nav.dataset import load

    trial = load(sim_trial("tokyo-bay-clean", seed=1, duration_s=TRIAL_S))
    d = tmp_path_factory.mktemp("foreign")
    imu, dvl, fix, vel, hdg = trial.imu, trial.dvl, trial.gnss_fix, trial.gnss_vel, trial.heading
    _write_csv(d / "imu.csv",
               ["time_ns", "omega_ib_b_x_rad_s", "omega_ib_b_y_rad_s", "omega_ib_b_z_rad_s",
                "f_ib_b_x_m_s2", "f_ib_b_y_m_s2", "f_ib_b_z_m_s2", "temperature_c"],
               [imu.t_ns, *imu["omega_ib_b"].T, *imu["f_ib_b"].T, imu["temperature_c"]],
               ["{:.0f}"] + ["{:.8f}"] * 7)
    _write_csv(d / "dvl.csv", ["time_ns", "v_bottom_d_x_m_s", "v_bottom_d_y_m_s", "bottom_lock"],
               [dvl.t_ns, dvl["v_d"][:, 0], dvl["v_d"][:, 1], dvl["bottom_lock"].astype(int)],
               ["{:.0f}", "{:.4f}", "{:.4f}", "{:.0f}"])
    _write_csv(d / "gnss_fix.csv", ["time_ns", "latitude_deg", "longitude_deg", "height_m", "quality"],
               [fix.t_ns, np.degrees(fix["lat_rad"]), np.degrees(fix["lon_rad"]), fix["height_m"], fix["quality"]],
               ["{:.0f}", "{:.9f}", "{:.9f}", "{:.3f}", "{:.0f}"])
    _write_csv(d / "gnss_velocity.csv", ["time_ns", "speed_mps", "course_rad"],
               [vel.t_ns, vel["speed_mps"], vel["course_rad"]], ["{:.0f}", "{:.4f}", "{:.6f}"])
    _write_csv(d / "heading.csv", ["time_ns", "heading_rad", "rate_of_turn_rad_s"],
               [hdg.t_ns, hdg["heading_rad"], hdg["rot_rad_s"]], ["{:.0f}", "{:.6f}", "{:.6f}"])
    return d


@pytest.fixture(scope="module")
def foreign_mcap(foreign_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("foreign_mcap") / "theirs.mcap"
    assert cli.main(["import", "csv", str(foreign_dir), "-o", str(out)]) == 0
    return out


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("seatrial: ") and "Traceback" not in err[0]
    return err[0]


def test_speed_and_course_only_gives_v_n(foreign_mcap):
    """A GNSS velocity without v_n (VTG-only receivers, tables without v_n_* columns) loads v_n from speed and course."""
    from nav.dataset import load

    vel = load(foreign_mcap).gnss_vel
    v = vel["v_n"]
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 1]), vel["speed_mps"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.arctan2(v[:, 1], v[:, 0]) % (2 * np.pi), vel["course_rad"], rtol=0, atol=1e-9)
    assert np.all(v[:, 2] == 0.0)


def test_info_on_a_foreign_dataset(foreign_mcap, capsys):
    assert cli.main(["info", "--json", str(foreign_mcap)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info["channels"]) == {"/imu", "/dvl", "/gnss/fix", "/gnss/location", "/gnss/velocity", "/heading"}
    assert info["channels"]["/imu"]["rate_hz"] == pytest.approx(100.0)
    assert info["annotations"] == []


def test_replay_without_an_outage_mark_asks_for_one(foreign_mcap, capsys):
    assert cli.main(["replay", str(foreign_mcap)]) == 1
    assert "no outage start is marked" in _one_line(capsys)


def test_replay_against_rtk_gnss(foreign_mcap, capsys):
    """No truth: Method 1 is judged against RTK GNSS over a 100 s outage."""
    assert cli.main(["replay", str(foreign_mcap), "--method", "1", "--outage-start", "300", "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    m1 = out["methods"]["method1"]
    assert out["reference"] == "rtk-gnss"
    # what the dataset lacks is told, beside the result (stdout stays one JSON object)
    assert "warning: method1: no DVL water track before the outage" in cap.err
    assert "warning: the dataset gives no mounting (lever arm, misalignment) for gnss and dvl" in cap.err
    assert m1["outage_s"] == pytest.approx(100.0, abs=0.5)
    # no mounting metadata (DVL misalignment and lever arms unknown) and no water track: still tens of metres
    assert m1["final_horizontal_error_m"] < 30.0
    assert m1["speed_error_sd_mps"] < 0.2


def test_replay_without_dvl_says_what_is_missing(foreign_dir, tmp_path, capsys):
    d = tmp_path / "nodvl"
    d.mkdir()
    for name in ("imu.csv", "gnss_fix.csv", "gnss_velocity.csv", "heading.csv"):
        (d / name).write_bytes((foreign_dir / name).read_bytes())
    out = tmp_path / "nodvl.mcap"
    assert cli.main(["import", "csv", str(d), "-o", str(out)]) == 0
    capsys.readouterr()
    assert cli.main(["replay", str(out), "--method", "1", "--outage-start", "300"]) == 1
    assert "DVL" in _one_line(capsys)
