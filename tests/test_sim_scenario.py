"""Scenario files, overrides, and the `seatrial simulate` command."""

from __future__ import annotations

import errno
import subprocess
import sys

import numpy as np
import pytest

import sim
from nav.dataset import load
from seatrial.cli import main
from sim.scenario import SCENARIO_DIR, ScenarioError, load_scenario


def test_builtins_and_a_copy_load_the_same(tmp_path):
    tb = load_scenario("tokyo-bay-clean")
    assert tb.name == "tokyo-bay-clean" and tb.get("dvl.noise_mps") == [0.11, 0.11, 0.05]
    assert not tb.get("dvl.display.enabled") and tb.get("imu.mounting_misalignment_deg") == [0.0, 0.0, 0.0]
    paper = load_scenario("tokyo-bay")
    assert paper.name == "tokyo-bay" and paper.get("dvl.display.enabled") and not paper.get("dvl.water_track")
    assert paper.get("route") == tb.get("route")  # the same trial, harder sensors
    st = load_scenario("static")
    assert st.get("route.speed_kn") == 0.0 and not st.get("dvl.enabled") and st.get("imu.enabled")
    assert not st.get("dvl.display.enabled")  # error sources a file does not name stay off
    for name, ref in (("tokyo-bay-clean", tb), ("tokyo-bay", paper)):
        copy = tmp_path / f"mine-{name}.toml"
        copy.write_text((SCENARIO_DIR / f"{name}.toml").read_text())
        assert load_scenario(str(copy)).data == ref.data


def test_a_small_file_takes_the_rest_from_tokyo_bay(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text('[scenario]\nname = "mine"\nduration_s = 30.0\n[dvl]\nnoise_mps = [0.2, 0.2, 0.1]\n')
    sc = load_scenario(f)
    assert sc.name == "mine" and sc.get("scenario.duration_s") == 30.0 and sc.get("dvl.noise_mps") == [0.2, 0.2, 0.1]
    assert sc.get("gnss.rate_hz") == 5.0
    r = sim.simulate(f, 2)
    assert r.duration_s == 30.0 and len(r.streams["imu"]["t_ns"]) == 3000
    assert r.outage_start_ns is None  # 600 s lies beyond a 30 s trial


@pytest.mark.parametrize("text, message", [
    ("[imu.gyro]\nstatic_bias = [0, 0, 0]\n", "unknown key 'imu.gyro.static_bias' (did you mean 'imu.gyro.static_bias_deg_s'?)"),
    ("[dvl]\nnoise_mps = [0.1, 0.1]\n", "dvl.noise_mps: expected 3 values, got 2"),
    ("[dvl]\nscale_error = \"big\"\n", "dvl.scale_error: expected a number"),
    ("[route]\nsegments = [{ turn_deg = 90, straight_s = 3 }]\n", "needs exactly one of straight_s or turn_deg"),
    ("[sea]\ndepth_profile = [[10, 5], [5, 5]]\n", "times must increase"),
    ("[scenario]\nduration_s = -5.0\n", "scenario.duration_s: must be positive"),
    ("[scenario]\nstart_utc = \"yesterday\"\n", "scenario.start_utc: not a UTC time"),
    ("[sea.waves]\nroll_amplitude_deg = [1.0]\nroll_period_s = []\n", "needs one period per amplitude"),
    ("this is = = not toml", "not valid TOML"),
    ("[route]\nspeed_kn = -3.0\n", "route.speed_kn: must not be negative"),
    ("[route]\nstart_lon_deg = 400.0\n", "route.start_lon_deg: must be between -180 and 180"),
    ("[dvl]\nnoise_mps = [-0.11, 0.11, 0.05]\n", "dvl.noise_mps: a noise level must not be negative"),
    ("[gyrocompass]\nwander_sd_deg = -0.1\n", "gyrocompass.wander_sd_deg: a noise level must not be negative"),
])
def test_bad_files_are_refused_with_one_line(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    assert message in str(exc.value) and str(f) in str(exc.value) and "\n" not in str(exc.value)


def test_missing_name_and_directory(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("atlantis")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError, match="not a text"):
        load_scenario(tmp_path / "bin.toml")


def test_overrides_and_their_toml(tmp_path):
    sc = load_scenario("tokyo-bay").with_overrides({"dvl.noise_mps": [0.05, 0.05, 0.02], "route.speed_kn": 6})
    assert sc.get("dvl.noise_mps") == [0.05, 0.05, 0.02] and sc.get("route.speed_kn") == 6.0
    f = tmp_path / "again.toml"
    f.write_text(sc.text)
    assert load_scenario(f).data == sc.data  # the attached TOML reproduces the scenario
    with pytest.raises(ValueError, match="unknown key 'dvl.nois'"):
        load_scenario("tokyo-bay").with_overrides({"dvl.nois": 1.0})
    with pytest.raises(ValueError, match="must be positive"):
        sim.simulate("tokyo-bay", 1, 10.0, overrides={"imu.rate_hz": 0.0})
    with pytest.raises(ValueError, match="seed"):
        sim.simulate("tokyo-bay", -1, 10.0)
    for bad in (0.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="duration"):
            sim.simulate("tokyo-bay", 1, bad)
    with pytest.raises(ValueError, match="more than 20,000,000 IMU samples"):
        sim.simulate("static", 1, 86400.0 * 3)
    r = sim.simulate("tokyo-bay", 1, 10.0, overrides={"imu.rate_hz": 200.0})
    assert len(r.streams["imu"]["t_ns"]) == 2000 and r.info["overrides"] == {"imu.rate_hz": 200.0}


def test_simulate_command(tmp_path, capsys):
    out = tmp_path / "t.mcap"
    assert main(["simulate", "--duration", "20", "--seed", "3", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "scenario tokyo-bay, seed 3" in text and "/imu" in text and "100.00 Hz" in text
    trial = load(out)
    assert trial.info["seed"] == 3 and len(trial.imu) == 2000 and not (tmp_path / "t.mcap.part").exists()
    r = sim.simulate("tokyo-bay", 3, 20.0)
    np.testing.assert_array_equal(trial.imu["omega_ib_b"], r.streams["imu"]["omega_ib_b"])


def test_print_scenario_is_the_file_to_copy(tmp_path, capsys):
    assert main(["simulate", "--print-scenario"]) == 0
    text = capsys.readouterr().out
    assert text == (SCENARIO_DIR / "tokyo-bay.toml").read_text()
    assert main(["simulate", "--print-scenario", "--scenario", "static", "--set", "scenario.duration_s=60"]) == 0
    f = tmp_path / "mine.toml"
    f.write_text(capsys.readouterr().out)
    assert load_scenario(f).get("scenario.duration_s") == 60.0 and load_scenario(f).name == "static"
    assert main(["simulate"]) == 1
    assert "give the dataset to write with -o" in capsys.readouterr().err


def test_simulate_command_set(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    assert main(["simulate", "--duration", "5", "--set", "dvl.noise_mps=[0.0, 0.0, 0.0]", "--set", "route.speed_kn=6",
                 "--quiet", "-o", str(out)]) == 0
    info = load(out, streams=()).info
    assert info["overrides"] == {"dvl.noise_mps": [0.0, 0.0, 0.0], "route.speed_kn": 6}
    assert main(["simulate", "--set", "dvl.nosie_mps=1", "-o", str(out)]) == 1
    assert "unknown key 'dvl.nosie_mps' (did you mean 'dvl.noise_mps'?)" in capsys.readouterr().err
    assert main(["simulate", "--set", "novalue", "-o", str(out)]) == 1
    assert "expected KEY=VALUE" in capsys.readouterr().err


def test_simulate_command_errors_are_one_line(tmp_path, capsys):
    p = subprocess.run([sys.executable, "-m", "seatrial", "simulate", "--scenario", "atlantis", "-o", str(tmp_path / "x.mcap")],
                       capture_output=True, text=True)
    assert p.returncode == 1
    assert p.stderr.strip() == "seatrial: atlantis: no such scenario (built-in: tokyo-bay, tokyo-bay-clean, tokyo-bay-rrw, static, tokyo-bay-spoof-step, tokyo-bay-spoof-drift, tokyo-bay-time-jump, tokyo-bay-jamming) and no such file"
    capsys.readouterr()
    assert main(["simulate", "--duration", "-3", "-o", str(tmp_path / "x.mcap")]) == 1
    assert capsys.readouterr().err == "seatrial: --duration must be positive, got -3.0\n"
    assert main(["simulate", "--duration", "1", "-o", str(tmp_path / "nowhere" / "x.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and "does not exist" in err and err.count("\n") == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[dvl]\nnoise_mps = 1\n")
    assert main(["simulate", "--scenario", str(bad), "-o", str(tmp_path / "x.mcap")]) == 1
    assert capsys.readouterr().err == f"seatrial: {bad}: dvl.noise_mps: expected a list, got 1\n"
    assert not (tmp_path / "x.mcap").exists()


def test_a_full_disk_is_one_line_and_leaves_no_part_file(tmp_path, capsys, monkeypatch):
    def full_disk(result, path, progress=None):
        with open(path, "wb") as f:
            f.write(b"\x89MCAP0\r\n")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sim, "write_trial", full_disk)
    out = tmp_path / "t.mcap"
    assert main(["simulate", "--duration", "1", "-o", str(out)]) == 1
    assert capsys.readouterr().err == f"seatrial: {out}: No space left on device\n"
    assert list(tmp_path.iterdir()) == []
