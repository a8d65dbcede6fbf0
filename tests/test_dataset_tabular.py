"""CSV / Parquet export and import: the round trip is exact, foreign tables
come in with defaults, bad tables are refused with the file and row named."""

from __future__ import annotations

import json
import math
import pathlib
import sys

import pytest

from schemas import messages as m
from schemas.dataset import DatasetReader
from schemas.tabular import export_dataset, import_tables, layout
from seatrial.cli import main
from tests._dataset_samples import CONFIG_TOML, T0_NS, write_sample

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    p = tmp_path_factory.mktemp("tab") / "trial.mcap"
    counts = write_sample(p, seconds=4.0, seed=3)
    return p, counts


def _content(path):
    r = DatasetReader(path)
    msgs: dict[str, list] = {}
    for topic, obj, raw in r.decoded():
        msgs.setdefault(topic, []).append((raw.log_time, raw.publish_time, obj.SerializeToString()))
    schemas = {r.channels[c].topic: r.schemas[r.channels[c].schema_id].name for c in r.channels}
    atts = [(a.name, a.media_type, a.data) for a in r.attachments()]
    return {k: sorted(v) for k, v in msgs.items()}, schemas, r.metadata(), atts


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_import_round_trip_is_exact(tmp_path, sample, fmt, capsys):
    src, counts = sample
    out = tmp_path / "tables"
    assert main(["export", str(src), "--format", fmt, "-o", str(out)]) == 0
    files = sorted(p.name for p in out.iterdir())
    for stem in ("imu", "dvl", "gnss_fix", "gnss_velocity", "heading", "attitude_reference", "depth", "annotations",
                 "truth_pose", "truth_imu_error", "raw_gnss", "recorder_clock"):
        assert f"{stem}.{fmt}" in files
    assert f"gnss_location.{fmt}" not in files  # the mirror is rebuilt on import
    assert "dataset.json" in files and "config.toml" in files
    assert (out / "config.toml").read_bytes() == CONFIG_TOML
    info = json.loads((out / "dataset.json").read_text())
    assert info["metadata"]["seatrial.dataset"]["vessel"] == {"length_m": 50.0, "name": "test ship"}
    assert {c["topic"]: c["count"] for c in info["channels"]} == counts

    back = tmp_path / "back.mcap"
    assert main(["import", fmt, str(out), "-o", str(back)]) == 0
    a, b = _content(src), _content(back)
    assert a[0].keys() == b[0].keys()
    for topic in a[0]:
        assert a[0][topic] == b[0][topic], topic  # same times, same bytes: every value exact
    assert a[1] == b[1]  # same schemas
    assert a[2] == b[2]  # same metadata
    assert a[3] == b[3]  # same attachments
    capsys.readouterr()


def test_csv_columns_carry_unit_and_frame(tmp_path, sample):
    src, _ = sample
    export_dataset(src, tmp_path / "t", "csv")
    header = (tmp_path / "t" / "imu.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["time_ns", "log_time_ns"]
    for col in ("omega_ib_b_x_rad_s", "omega_ib_b_z_rad_s", "f_ib_b_y_m_s2", "temperature_c"):
        assert col in header
    vel = (tmp_path / "t" / "gnss_velocity.csv").read_text().splitlines()
    assert "v_n_north_m_s" in vel[0] and "v_n_down_m_s" in vel[0]
    dvl = (tmp_path / "t" / "dvl.csv").read_text().splitlines()[0]
    assert "v_bottom_d_x_m_s" in dvl and "bottom_lock" in dvl
    # int ns UTC: the first IMU row is exactly the first sample time
    first = (tmp_path / "t" / "imu.csv").read_text().splitlines()[1].split(",")
    assert int(first[0]) == T0_NS and int(first[1]) == T0_NS + 3_000_000


def test_every_column_is_documented():
    doc = (ROOT / "README.md").read_text()
    missing = []
    for topic, cls in m.TOPICS.items():
        for c in layout(cls).columns:
            if f"`{c.name}`" not in doc:
                missing.append(f"{topic}: {c.name}")
    for c in layout(m.RawBytes).columns:
        if f"`{c.name}`" not in doc:
            missing.append(f"/raw/<device>: {c.name}")
    assert missing == [], missing


# --------------------------------------------------------------------------- tables from elsewhere


def _write(dirpath: pathlib.Path, name: str, text: str) -> pathlib.Path:
    dirpath.mkdir(parents=True, exist_ok=True)
    p = dirpath / name
    p.write_text(text)
    return p


def test_import_foreign_tables_with_defaults(tmp_path):
    d = tmp_path / "foreign"
    _write(d, "imu.csv", "time_ns,omega_ib_b_x_rad_s,omega_ib_b_y_rad_s,omega_ib_b_z_rad_s,f_ib_b_x_m_s2,f_ib_b_y_m_s2,f_ib_b_z_m_s2\n"
           + "".join(f"{T0_NS + i * 10_000_000},0.001,-0.002,{i * 1e-4},0.01,0.02,-9.81\n" for i in range(200)))
    _write(d, "heading.csv", "time_ns,heading_rad,rate_of_turn_rad_s\n"
           + "".join(f"{T0_NS + i * 100_000_000},{0.5 + i * 1e-3},0.001\n" for i in range(20)))
    _write(d, "gnss_fix.csv", "time_ns,latitude_deg,longitude_deg,height_m,sd_north_m\n"
           f"{T0_NS},35.55,139.8,40.0,0.02\n{T0_NS + 200_000_000},35.5501,139.8001,40.1,\n")
    _write(d, "config.toml", CONFIG_TOML.decode())
    out = tmp_path / "f.mcap"
    counts = import_tables(d, out)
    assert counts == {"/imu": 200, "/heading": 20, "/gnss/fix": 2, "/gnss/location": 2}
    r = DatasetReader(out)
    imu = [o for t, o, raw in r.decoded(["/imu"])]
    assert imu[5].angular_velocity_b.z == 5e-4 and imu[5].specific_force_b.z == -9.81
    assert imu[5].time_ns == T0_NS + 50_000_000
    heading = [o for t, o, raw in r.decoded(["/heading"])]
    assert all(h.valid and h.has_rate_of_turn for h in heading)
    fixes = [o for t, o, raw in r.decoded(["/gnss/fix"])]
    assert fixes[0].sd_north_m == 0.02 and math.isnan(fixes[1].sd_north_m) and math.isnan(fixes[0].sd_east_m)
    assert r.attachment("config.toml") == CONFIG_TOML
    # log_time defaults to time_ns
    assert [raw.log_time for _, _, raw in r.decoded(["/imu"])][:2] == [T0_NS, T0_NS + 10_000_000]


GOOD_HEAD = "time_ns,omega_ib_b_x_rad_s,omega_ib_b_y_rad_s,omega_ib_b_z_rad_s,f_ib_b_x_m_s2,f_ib_b_y_m_s2,f_ib_b_z_m_s2\n"


def _row(t, x="0.1"):
    return f"{t},{x},0,0,0,0,-9.8\n"


@pytest.mark.parametrize("name, text, expected", [
    ("imu.csv", "time_ns,omega_ib_b_x_rad_s\n1,2\n", "imu.csv: row 1: missing column 'omega_ib_b_y_rad_s'"),
    ("imu.csv", GOOD_HEAD + _row(T0_NS) + _row(T0_NS + 1, "fast"), "imu.csv: row 3: column 'omega_ib_b_x_rad_s': not a number ('fast')"),
    ("imu.csv", GOOD_HEAD + _row(T0_NS) + _row(T0_NS + 10) + _row(T0_NS + 5), "imu.csv: row 4: time_ns goes backwards"),
    ("imu.csv", GOOD_HEAD + _row(T0_NS) + "12.5e3,0,0,0,0,0,0\n", "imu.csv: row 3: column 'time_ns': not an integer ('12.5e3')"),
    ("imu.csv", GOOD_HEAD + _row(T0_NS) + "7,1,2\n", "imu.csv: row 3: 3 cells, the header has 7"),
    ("imu.csv", GOOD_HEAD.replace("f_ib_b_z_m_s2", "f_ib_b_z_g") + _row(T0_NS), "imu.csv: row 1: unknown column 'f_ib_b_z_g'"),
    ("imu.csv", "", "imu.csv: empty file"),
    ("dvl.csv", "time_ns,v_bottom_d_x_m_s,v_bottom_d_y_m_s,bottom_lock\n1,0.1,0.2,maybe\n", "dvl.csv: row 2: column 'bottom_lock': not true/false ('maybe')"),
    ("raw_gnss.csv", "time_ns,data_hex,sequence\n1,zz,0\n", "raw_gnss.csv: row 2: column 'data_hex': not hexadecimal"),
    ("raw_gnss.csv", "time_ns,data_hex,sequence\n1,00,-4\n", "raw_gnss.csv: row 2: column 'sequence': -4 is out of range"),
    ("sonar.csv", "time_ns\n1\n", "sonar.csv: unknown stream"),
    # times in another unit than ns since the epoch (a logger's milliseconds, seconds, or time from its start)
    ("imu.csv", GOOD_HEAD + _row(T0_NS // 10**6), ("imu.csv: row 2: time_ns 1700000000000 is 1970-01-01T00:28:20Z; "
                                                   "it looks like milliseconds since the epoch: time_ns must be int "
                                                   "nanoseconds since the Unix epoch, UTC")),
    ("imu.csv", GOOD_HEAD + _row(T0_NS // 10**9), "it looks like seconds since the epoch"),
    ("imu.csv", GOOD_HEAD + _row(0) + _row(10_000_000), "imu.csv: row 2: time_ns 0 is 1970-01-01T00:00:00Z: time_ns must"),
])
def test_bad_csv_is_refused_with_file_and_row(tmp_path, capsys, name, text, expected):
    d = tmp_path / "bad"
    _write(d, name, text)
    out = tmp_path / "bad.mcap"
    rc = main(["import", "csv", str(d), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("seatrial: "), err
    assert expected in lines[0]
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("*.partial"))  # nothing half-written left behind


def test_import_refuses_missing_or_empty_folder(tmp_path, capsys):
    assert main(["import", "csv", str(tmp_path / "none"), "-o", str(tmp_path / "x.mcap")]) == 1
    assert "no such directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["import", "csv", str(tmp_path / "empty"), "-o", str(tmp_path / "x.mcap")]) == 1
    assert "no .csv tables to import" in capsys.readouterr().err


def test_export_refuses_non_empty_folder_and_bad_input(tmp_path, sample, capsys):
    src, _ = sample
    d = tmp_path / "full"
    _write(d, "notes.txt", "mine")
    assert main(["export", str(src), "-o", str(d)]) == 1
    assert "not empty" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap at all")
    assert main(["export", str(bad), "-o", str(tmp_path / "o")]) == 1
    assert capsys.readouterr().err.strip() == f"seatrial: {bad}: not an MCAP file"
    assert not (tmp_path / "o").exists()


def test_import_in_the_wrong_format_names_the_right_command(tmp_path, sample, capsys):
    """An exported CSV folder imported as parquet: the hint is the import command's own form."""
    src, _ = sample
    d = tmp_path / "csv"
    assert main(["export", str(src), "-o", str(d)]) == 0
    assert "1 attachment and dataset.json" in capsys.readouterr().err
    one = tmp_path / "one"
    one.mkdir()
    (one / "heading.csv").write_text((d / "heading.csv").read_text())
    assert main(["import", "csv", str(one), "-o", str(tmp_path / "one.mcap")]) == 0
    assert " on 1 channel to " in capsys.readouterr().err
    assert main(["import", "parquet", str(d), "-o", str(tmp_path / "x.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("seatrial: ") and "is not a .parquet table" in err
    assert "`seatrial import csv DIR`" in err and "--format" not in err


def test_parquet_without_pyarrow_gives_one_line(tmp_path, sample, capsys, monkeypatch):
    src, _ = sample
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    assert main(["export", str(src), "--format", "parquet", "-o", str(tmp_path / "p")]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "seatrial: Parquet needs pyarrow: pip install 'seatrial[parquet]'"
    assert main(["import", "parquet", str(tmp_path), "-o", str(tmp_path / "p.mcap")]) == 1
    assert "Parquet needs pyarrow" in capsys.readouterr().err


def test_parquet_tables_are_typed(tmp_path, sample):
    import pyarrow.parquet as pq

    src, _ = sample
    export_dataset(src, tmp_path / "pq", "parquet")
    t = pq.read_table(tmp_path / "pq" / "imu.parquet")
    assert str(t.schema.field("time_ns").type) == "int64"
    assert str(t.schema.field("omega_ib_b_x_rad_s").type) == "double"
    assert t.schema.metadata[b"seatrial.topic"] == b"/imu"
    d = pq.read_table(tmp_path / "pq" / "dvl.parquet")
    assert str(d.schema.field("bottom_lock").type) == "bool"


# --------------------------------------------------------------------------- on a simulated trial


def test_simulated_trial_round_trips_through_csv_and_parquet(sim_trial, tmp_path):
    src = sim_trial("tokyo-bay-clean", seed=1, duration_s=60.0)
    a = _content(src)
    assert {"/imu", "/dvl", "/gnss/fix", "/heading", "/attitude/reference", "/truth/pose"} <= set(a[0])
    for fmt in ("csv", "parquet"):
        export_dataset(src, tmp_path / fmt, fmt)
        back = tmp_path / f"back-{fmt}.mcap"
        import_tables(tmp_path / fmt, back, fmt)
        b = _content(back)
        assert a[0].keys() == b[0].keys()
        for topic in a[0]:
            assert a[0][topic] == b[0][topic], (fmt, topic)
        assert a[1:] == b[1:], fmt


def test_import_reads_nothing_outside_the_folder(tmp_path, capsys):
    """A stranger's dataset.json or symlink must not pull local files (keys, passwords) into a dataset."""
    secret = tmp_path / "secret.txt"
    secret.write_text("id_rsa")
    d = tmp_path / "strange"
    _write(d, "imu.csv", GOOD_HEAD + _row(T0_NS))
    out = tmp_path / "s.mcap"
    cases = [
        ({"channels": [{"topic": "/imu", "file": "../secret.txt"}]}, "is not a plain file name in the folder"),
        ({"channels": [{"topic": "/imu", "file": "imu.csv"}], "attachments": [{"name": "k", "file": str(secret)}]},
         "is not a plain file name in the folder"),
        ({"channels": [{"topic": "/imu", "file": "imu.csv"}], "metadata": {"seatrial.dataset": 5}}, "'metadata' is not an object"),
        ({"channels": "imu.csv"}, "'channels' is not a list"),
    ]
    for info, expected in cases:
        _write(d, "dataset.json", json.dumps(info))
        assert main(["import", "csv", str(d), "-o", str(out), "--force"]) == 1
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, err
        assert not out.exists()
    (d / "dataset.json").unlink()
    (d / "config.toml").symlink_to(secret)
    assert main(["import", "csv", str(d), "-o", str(out)]) == 1
    assert "is a symbolic link" in capsys.readouterr().err
    (d / "config.toml").unlink()
    # bytes that are not UTF-8: named by row and column
    (d / "imu.csv").write_bytes((GOOD_HEAD.strip() + ",frame_id\n").encode() + f"{T0_NS},0,0,0,0,0,0,ok\n".encode()
                                + f"{T0_NS + 1},0,0,0,0,0,0,".encode() + b"b\xff\n")
    assert main(["import", "csv", str(d), "-o", str(out)]) == 1
    assert "imu.csv: row 3: column 'frame_id': not valid UTF-8 text" in capsys.readouterr().err
