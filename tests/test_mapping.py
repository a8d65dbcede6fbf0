"""seatrial import csv|parquet DIR --mapping MAP.toml: a stranger's tables, units, axes and clock.

A short simulated trial is written as another logger would write it (times in
ms from an epoch, gyro in deg/s, FLU body axes, DVL in knots, latitude and
longitude in degrees, the reference velocity in ENU, angles in degrees) and
imported through a mapping that says so: the dataset must hold the simulated
values in the contract's units and frames. The same tables as Parquet give
the same dataset. Wrong mappings and tables give one line naming the file,
the column and the row.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.dataset import load
from schemas.mapping import signed_permutation
from seatrial import cli

DURATION_S = 120.0
EPOCH_NS = 1603846800_000_000_000  # 2020-10-28T01:00:00Z, the scenario's start

MAPPING = """
[time]
unit = "ms"
kind = "relative"
epoch_utc = "2020-10-28T01:00:00Z"

[streams.imu]
file = "log_imu*.csv"
time = { column = "t_ms" }
gyro = { columns = ["gx", "gy", "gz"], unit = "deg/s" }
accel = { columns = ["ax", "ay", "az"], unit = "m/s^2" }
axes = "FLU"

[streams.dvl]
file = "log_dvl.csv"
time = { column = "t_ms" }
velocity = { columns = ["vx_kn", "vy_kn", "vz_kn"], unit = "kn" }
axes = [1, -2, -3]

[streams.reference]
file = "log_ref.csv"
time = { column = "t_ms" }
latitude = { column = "lat", unit = "deg" }
longitude = { column = "lon", unit = "deg" }
height = { column = "h" }
velocity = { columns = ["ve", "vn", "vu"], unit = "m/s" }
axes = "ENU"
roll = { column = "roll", unit = "deg" }
pitch = { column = "pitch", unit = "deg" }
yaw = { column = "yaw", unit = "deg" }

[mounting]
dvl = { lever_arm_m = [18.0, 0.0, 5.0], misalignment_deg = [0.0, 0.0, 2.6] }

[trial]
outage_start_s = 60.0
reference_as_gnss_before_s = 60.0
"""

KN = 1852.0 / 3600.0


def _csv(path, header, cols):
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(header), comments="", fmt="%.12g")


@pytest.fixture(scope="module")
def original(sim_trial):
    return load(sim_trial("tokyo-bay-clean", seed=3, duration_s=DURATION_S))


@pytest.fixture(scope="module")
def foreign(original, tmp_path_factory):
    d = tmp_path_factory.mktemp("logger")
    tr = original
    ms = lambda s: (s.t_ns - EPOCH_NS) / 1e6  # noqa: E731
    w, f = tr.imu["omega_ib_b"], tr.imu["f_ib_b"]
    half = len(tr.imu) // 2  # two files for one stream: the glob takes both, in time order
    for part, sl in (("a", slice(0, half)), ("b", slice(half, None))):
        _csv(d / f"log_imu_{part}.csv", ["t_ms", "gx", "gy", "gz", "ax", "ay", "az"],
             [ms(tr.imu)[sl], *np.degrees(w[sl] * [1, -1, -1]).T, *(f[sl] * [1, -1, -1]).T])
    v = tr.dvl["v_d"]
    _csv(d / "log_dvl.csv", ["t_ms", "vx_kn", "vy_kn", "vz_kn"], [ms(tr.dvl), *(v * [1, -1, -1] / KN).T])
    t = tr.truth
    _csv(d / "log_ref.csv", ["t_ms", "lat", "lon", "h", "ve", "vn", "vu", "roll", "pitch", "yaw"],
         [ms(t), np.degrees(t["lat_rad"]), np.degrees(t["lon_rad"]), t["height_m"], t["v_n"][:, 1], t["v_n"][:, 0],
          -t["v_n"][:, 2], np.degrees(t["roll_rad"]), np.degrees(t["pitch_rad"]), np.degrees(t["yaw_rad"])])
    (d / "map.toml").write_text(MAPPING)
    return d


def _import(d, fmt, out):
    assert cli.main(["import", fmt, str(d), "--mapping", str(d / "map.toml"), "-o", str(out)]) == 0
    return load(out)


def test_units_axes_and_clock(original, foreign, tmp_path):
    got = _import(foreign, "csv", tmp_path / "mapped.mcap")
    o = original
    assert len(got.imu) == len(o.imu) and len(got.dvl) == len(o.dvl)
    assert np.max(np.abs(got.imu.t_ns - o.imu.t_ns)) <= 1000      # ms with 12 digits: to the microsecond
    np.testing.assert_allclose(got.imu["omega_ib_b"], o.imu["omega_ib_b"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.imu["f_ib_b"], o.imu["f_ib_b"], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(got.dvl["v_d"], o.dvl["v_d"], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(got.truth["v_n"], o.truth["v_n"], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(got.truth["lat_rad"], o.truth["lat_rad"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(got.truth["yaw_rad"], o.truth["yaw_rad"], rtol=0, atol=1e-9)
    # the quaternion agrees with the simulator's own (either sign)
    dots = np.abs(np.sum(got.truth["q_nb_wxyz"] * o.truth["q_nb_wxyz"], axis=1))
    assert np.min(dots) > 1 - 1e-9
    # the reference as GNSS before the outage start, the outage marked, the mounting kept
    t_out = EPOCH_NS + 60_000_000_000
    assert got.outage_start_ns == t_out
    assert len(got.gnss_fix) and got.gnss_fix.t_ns[-1] < t_out and got.gnss_vel.t_ns[-1] < t_out
    assert got.mounting["dvl"]["misalignment_deg"] == [0.0, 0.0, 2.6]
    np.testing.assert_allclose(got.gnss_vel["v_n"], o.truth.between(None, t_out)["v_n"], atol=1e-10)


def test_parquet_the_same_way(foreign, tmp_path):
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    d = tmp_path / "pq"
    d.mkdir()
    for f in foreign.glob("*.csv"):
        pq.write_table(pacsv.read_csv(f), d / (f.stem + ".parquet"))
    (d / "map.toml").write_text(MAPPING.replace(".csv", ".parquet"))
    a = _import(foreign, "csv", tmp_path / "a.mcap")
    b = _import(d, "parquet", tmp_path / "b.mcap")
    for name in ("imu", "dvl", "truth", "gnss_fix", "gnss_vel"):
        for col, va in a.streams[name].items():
            np.testing.assert_array_equal(va, b.streams[name][col], err_msg=f"{name}.{col}")


def test_conventions():
    np.testing.assert_array_equal(signed_permutation("FRD", True, "x", "m"), np.eye(3))
    np.testing.assert_array_equal(signed_permutation("FLU", True, "x", "m"), np.diag([1, -1, -1]))
    np.testing.assert_array_equal(signed_permutation("ENU", False, "x", "m") @ [1.0, 2.0, 3.0], [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(signed_permutation([2, -1, 3], True, "x", "m") @ [1.0, 2.0, 3.0], [2.0, -1.0, 3.0])
    from schemas.mapping import MappingError

    for bad in ("FRR", "NED", [1, 1, 3], [1, 2]):
        with pytest.raises(MappingError):
            signed_permutation(bad, True, "streams.imu", "m.toml")


@pytest.mark.parametrize("edit, where, what", [
    (("\"gz\"]", "\"gq\"]"), "log_imu_a.csv", "column 'gq': not in the table"),
    (("unit = \"deg/s\"", "unit = \"degs\""), "map.toml", "streams.imu.gyro.unit: cannot read unit 'degs'"),
    (("unit = \"kn\"", "unit = \"knots\""), "map.toml", "streams.dvl.velocity.unit: cannot read unit 'knots'"),
    (("axes = \"FLU\"", "axes = \"FLX\""), "map.toml", "streams.imu.axes"),
    (("[streams.dvl]", "[streams.dvll]"), "map.toml", "[streams.dvll]: unknown stream"),
    (("epoch_utc = \"2020-10-28T01:00:00Z\"", "epoch = 1"), "map.toml", "time.epoch"),
    (("file = \"log_dvl.csv\"", "file = \"nothing*.csv\""), "nothing*.csv", "no file matches"),
])
def test_mapping_errors_are_one_line(foreign, tmp_path, capsys, edit, where, what):
    d = tmp_path / "bad"
    d.mkdir()
    for f in foreign.glob("*.csv"):
        (d / f.name).write_bytes(f.read_bytes())
    assert edit[0] in MAPPING
    (d / "map.toml").write_text(MAPPING.replace(edit[0], edit[1]))
    out = tmp_path / "x.mcap"
    assert cli.main(["import", "csv", str(d), "--mapping", str(d / "map.toml"), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and len(err.strip().splitlines()) == 1, err
    assert where in err and what in err, err
    assert not out.exists()


def test_bad_cell_names_file_column_and_row(foreign, tmp_path, capsys):
    d = tmp_path / "cell"
    d.mkdir()
    for f in foreign.glob("*.csv"):
        (d / f.name).write_bytes(f.read_bytes())
    lines = (d / "log_dvl.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "n/a"
    lines[5] = ",".join(cells)
    (d / "log_dvl.csv").write_text("\n".join(lines) + "\n")
    (d / "map.toml").write_text(MAPPING)
    assert cli.main(["import", "csv", str(d), "--mapping", str(d / "map.toml"), "-o", str(tmp_path / "y.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"seatrial: {d / 'log_dvl.csv'}: row 6, column 'vy_kn': 'n/a' is not a number"


def test_degrees_and_milliseconds_given_wrong_are_found(foreign, tmp_path, capsys):
    """The mapping says rad/s for a gyro in deg/s and s for DVL times in ms: check finds both, --apply undoes them."""
    import json

    good = _import(foreign, "csv", tmp_path / "good.mcap")
    wrong = MAPPING.replace('unit = "deg/s"', 'unit = "rad/s"').replace(
        'file = "log_dvl.csv"\ntime = { column = "t_ms" }', 'file = "log_dvl.csv"\ntime = { column = "t_ms", unit = "s" }')
    (foreign / "wrong.toml").write_text(wrong)
    bad = tmp_path / "wrong.mcap"
    assert cli.main(["import", "csv", str(foreign), "--mapping", str(foreign / "wrong.toml"), "-o", str(bad)]) == 0
    capsys.readouterr()
    fixed = tmp_path / "fixed.mcap"
    assert cli.main(["check", str(bad), "--json", "--apply", "-o", str(fixed)]) == 0
    findings = json.loads(capsys.readouterr().out)["findings"]
    kinds = {(f["stream"], f["kind"]): f["value"] for f in findings}
    assert kinds[("dvl", "time_unit")] == pytest.approx(1e-3)
    for a in "xyz":
        assert kinds[(f"imu.gyro.{a}", "unit")] == pytest.approx(math.pi / 180)
    from nav.calibration import apply

    c = apply(load(fixed))
    np.testing.assert_allclose(c.imu["omega_ib_b"], good.imu["omega_ib_b"], rtol=1e-12)
    assert np.max(np.abs(c.dvl.t_ns - good.dvl.t_ns)) * 1e-9 < 0.1
