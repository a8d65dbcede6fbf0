"""A rotated set as one trial (schemas/dataset_set.py): load, replay, info, export, merge, simulate --rotate-duration.

The trial is the short tokyo-bay-clean trial (GNSS leg of 600 s, then 15 min
of outage), written once as one file and once as a set rotated every 420 s
(files of 7 minutes: the outage at 600 s starts inside the second file and
spans two rotations).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from seatrial.cli import main
from tests.conftest import SHORT_TRIAL_S

ROTATE_S = 420.0
#: wall times in a replay's summary, besides the ``*runtime*`` keys
TIMINGS = ("stage_times_s", "filter_loop_s", "compile_s")


@pytest.fixture(scope="module")
def one_and_set(sim_result, sim_trial, tmp_path_factory):
    import sim
    from recorder.output import rotated_name

    one = sim_trial("tokyo-bay-clean", seed=1, duration_s=SHORT_TRIAL_S)
    folder = tmp_path_factory.mktemp("rotated")
    result = sim_result("tokyo-bay-clean", seed=1, duration_s=SHORT_TRIAL_S)
    files, _ = sim.write_trial_set(result, lambda k: rotated_name(folder / "trial.mcap", k), ROTATE_S)
    return one, folder, [str(f) for f in files]


def _metrics(summary):
    """The methods' figures, without the wall times (which differ run to run)."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if "runtime" not in k and k not in TIMINGS}
        return x
    return clean(summary["methods"])


def test_set_is_named_as_the_recorder_names_it(one_and_set):
    _, folder, files = one_and_set
    assert [p.split("/")[-1] for p in files] == ["trial-000.mcap", "trial-001.mcap", "trial-002.mcap", "trial-003.mcap"]


def test_set_loads_to_the_one_file_arrays(one_and_set):
    from nav.dataset import load

    one, folder, files = one_and_set
    a = load(one)
    for spec in (folder, files[::-1], str(folder / "trial-*.mcap")):  # a folder; files given out of order; a glob
        b = load(spec)
        assert b.members == files  # in time order, whatever order they were given in
        for g, s in a.streams.items():
            assert set(s) == set(b.streams[g]), g
            for k in s:
                np.testing.assert_array_equal(s[k], b.streams[g][k], err_msg=f"{g}.{k}")
        assert [(x.start_ns, x.label) for x in a.annotations] == [(x.start_ns, x.label) for x in b.annotations]
        assert a.info == b.info and a.config_toml == b.config_toml


def test_replay_of_the_set_equals_the_one_file(one_and_set, capsys):
    one, folder, files = one_and_set
    assert main(["replay", str(one), "--method", "both", "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["replay", *files, "--method", "both", "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    outage = b["outage_start_ns"]
    # the outage starts inside the second file and runs over two rotations
    first_ns = json.loads(_info(folder, capsys))["set"]["members"]
    assert first_ns[1]["start_ns"] < outage < first_ns[1]["end_ns"] < first_ns[3]["start_ns"]
    assert a["outage_start_ns"] == outage and a["outage_s"] == b["outage_s"] > 800
    assert _metrics(a) == _metrics(b)
    assert b["methods"]["method1"]["final_horizontal_error_m"] == a["methods"]["method1"]["final_horizontal_error_m"]
    assert b["methods"]["method2"]["max_horizontal_error_m"] == a["methods"]["method2"]["max_horizontal_error_m"]


def _info(spec, capsys) -> str:
    assert main(["info", str(spec), "--json"]) == 0
    return capsys.readouterr().out


def test_info_of_the_set_counts_as_the_one_file(one_and_set, capsys):
    one, folder, files = one_and_set
    a, b = json.loads(_info(one, capsys)), json.loads(_info(folder, capsys))
    assert {t: c["count"] for t, c in a["channels"].items()} == {t: c["count"] for t, c in b["channels"].items()}
    assert a["start_ns"] == b["start_ns"] and a["end_ns"] == b["end_ns"]
    assert b["gaps"] == {} and b["set"]["gaps"] == []
    assert len(b["attachments"]) == len(a["attachments"]) == 1  # the config, once
    assert [m["path"] for m in b["set"]["members"]] == files


def test_export_of_the_set_equals_the_one_file(one_and_set, tmp_path):
    one, folder, _ = one_and_set
    assert main(["export", str(one), "-o", str(tmp_path / "a")]) == 0
    assert main(["export", str(folder), "-o", str(tmp_path / "b")]) == 0
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "b").iterdir())
    for n in names:
        if n != "dataset.json":  # its "source" names the input
            assert (tmp_path / "a" / n).read_bytes() == (tmp_path / "b" / n).read_bytes(), n


def test_merge_carries_every_record_once(one_and_set, tmp_path):
    from nav.dataset import load
    from schemas.dataset import DatasetReader

    one, folder, _ = one_and_set
    out = tmp_path / "merged.mcap"
    assert main(["merge", str(folder), "-o", str(out)]) == 0
    a, b = DatasetReader(one).summary(), DatasetReader(out).summary()
    assert {t: c.count for t, c in a.channels.items()} == {t: c.count for t, c in b.channels.items()}
    assert a.metadata == b.metadata and a.attachments == b.attachments and a.annotations == b.annotations
    ta, tb = load(one), load(out)
    for g, s in ta.streams.items():
        for k in s:
            np.testing.assert_array_equal(s[k], tb.streams[g][k], err_msg=f"{g}.{k}")
    assert main(["merge", str(folder), "-o", str(out)]) == 1  # exists


def test_a_gap_between_members_is_said(one_and_set, tmp_path, capsys):
    from nav.dataset import load
    from schemas.dataset import DatasetWarning

    _, folder, files = one_and_set
    for f in (files[0], files[2], files[3]):  # the second file is missing
        shutil.copy(f, tmp_path)
    with pytest.warns(DatasetWarning, match=r"trial-002\.mcap: a gap of 4[12]\d\.\d s after trial-000\.mcap"):
        t = load(tmp_path)
    assert len(t.members) == 3
    gaps = json.loads(_info(tmp_path, capsys))["set"]["gaps"]
    assert len(gaps) == 1 and gaps[0]["before"].endswith("trial-002.mcap") and 410 < gaps[0]["duration_s"] < 430
    assert main(["info", str(tmp_path)]) == 0
    assert "Gaps between files" in capsys.readouterr().out


def test_a_foreign_or_overlapping_member_is_one_error_naming_it(one_and_set, sim_trial, tmp_path, capsys):
    one, folder, files = one_and_set
    assert main(["replay", *files, str(one), "--method", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("seatrial: ") and "overlaps" in err[0]
    other = sim_trial("tokyo-bay-clean", seed=2, duration_s=60.0)  # another trial
    assert main(["info", *files, str(other)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"seatrial: {other}: not the same trial as {files[0]}: "
                                               "its seatrial.dataset metadata differ (") and "seed" in err[0]
    assert main(["replay", str(tmp_path / "none-*.mcap")]) == 1
    assert "no file matches" in capsys.readouterr().err


def test_simulate_rotate_duration_writes_the_set(tmp_path, capsys):
    from nav.dataset import load

    out = tmp_path / "trial.mcap"
    assert main(["simulate", "--scenario", "tokyo-bay-clean", "--duration", "150", "--rotate-duration", "60",
                 "-o", str(out), "--quiet"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["trial-000.mcap", "trial-001.mcap", "trial-002.mcap"]
    t = load(tmp_path)
    imu = t.imu.t_ns
    assert len(imu) == 15000 and np.all(np.diff(imu) > 0)
    assert main(["simulate", "--scenario", "tokyo-bay-clean", "--duration", "150", "--rotate-duration", "60",
                 "-o", str(out), "--quiet"]) == 1  # refuses the existing set
    assert "trial-000.mcap" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["events", "--json"], ["check", "--json"]])
def test_events_and_check_of_the_set_equal_the_one_file(one_and_set, command, capsys):
    one, folder, _ = one_and_set
    assert main([command[0], str(one), *command[1:]]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main([command[0], str(folder), *command[1:]]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a == b and a  # the same findings, and some


def test_commands_that_write_into_the_trial_refuse_a_set(one_and_set, tmp_path, capsys):
    _, folder, _ = one_and_set
    for argv in (["replay", str(folder), "--annotate"], ["events", str(folder), "--write"],
                 ["check", str(folder), "--apply", "-o", str(tmp_path / "x.mcap")]):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "merge" in err[0], err
    assert not (tmp_path / "x.mcap").exists()


def test_cut_of_a_set_equals_the_cut_of_the_one_file(one_and_set, tmp_path):
    from schemas.dataset import DatasetReader

    one, folder, files = one_and_set
    span = ["--from", "300", "--to", "900"]  # over the first rotation (420 s)
    assert main(["cut", str(one), *span, "-o", str(tmp_path / "a.mcap")]) == 0
    assert main(["cut", str(folder), *span, "-o", str(tmp_path / "b.mcap")]) == 0
    a, b = DatasetReader(tmp_path / "a.mcap").summary(), DatasetReader(tmp_path / "b.mcap").summary()
    assert {t: c.count for t, c in a.channels.items()} == {t: c.count for t, c in b.channels.items()}
    assert {t: c.count for t, c in a.channels.items()}["/imu"] == 60001
    assert a.annotations == b.annotations and a.attachments == b.attachments
    assert json.loads(b.metadata["seatrial.cut"]["source"]) == [f.split("/")[-1] for f in files]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap"]  # the merge let go


def test_view_and_report_take_a_set(one_and_set, tmp_path, capsys):
    _, folder, files = one_and_set
    rrd = tmp_path / "set.rrd"
    assert main(["view", *files, "--method", "1", "--no-spawn", "--rrd", str(rrd)]) == 0
    assert rrd.stat().st_size > 100_000
    assert main(["report", str(folder), "-o", str(tmp_path / "rep"), "--method", "1"]) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert f"**Dataset** `{folder}`" in text  # the set, by the name it was given


def _copy_set(files, folder):
    folder.mkdir()
    for f in files:
        shutil.copy(f, folder)
    return folder


def test_annotate_list_and_export_of_the_set_equal_the_one_file(one_and_set, tmp_path, capsys):
    one, folder, files = one_and_set
    listed = []
    for spec in ([str(one)], [str(folder)], files[::-1]):
        assert main(["annotate", *spec, "list", "--json"]) == 0
        listed.append(json.loads(capsys.readouterr().out))
    assert listed[0] and listed[0] == listed[1] == listed[2]  # some, each once (not once a member)
    assert main(["annotate", str(one), "export", str(tmp_path / "a.csv")]) == 0
    assert main(["annotate", str(folder / "trial-*.mcap"), "export", str(tmp_path / "b.csv")]) == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    capsys.readouterr()
    before = [open(f, "rb").read() for f in files]
    for argv in (["add", "--start", "100", "--label", "turn"], ["remove", listed[0][0]["id"]],
                 ["import", str(tmp_path / "a.csv")]):
        assert main(["annotate", str(folder), *argv]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"annotate {argv[0]} writes into one file" in err[0] and "merge" in err[0], err
    assert [open(f, "rb").read() for f in files] == before  # no member touched


def test_card_and_card_check_of_the_set_read_its_card(one_and_set, tmp_path, capsys):
    one, _, files = one_and_set
    folder = _copy_set(files, tmp_path / "set")
    single = tmp_path / "one.mcap"
    shutil.copy(one, single)
    keys = ["--set", "vessel.name=Shinyo Maru", "--set", "licence=CC-BY-4.0"]
    assert main(["card", str(folder), *keys]) == 1  # a set is not written into
    assert "merge" in capsys.readouterr().err
    assert main(["card", str(folder), "--json"]) == 0 and json.loads(capsys.readouterr().out) == {}
    assert main(["card", str(single), *keys]) == 0
    assert main(["card", str(folder / "trial-001.mcap"), *keys]) == 0  # the card set on one member only
    capsys.readouterr()
    assert main(["card", str(single), "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["card", str(folder), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == a and a["vessel"]["name"] == "Shinyo Maru"
    assert main(["card", str(single), "--check"]) == main(["card", str(folder), "--check"]) == 1  # items missing
    out = capsys.readouterr().out.splitlines()
    assert out[: len(out) // 2] == out[len(out) // 2:] and any(line.startswith("missing: ") for line in out)
    from schemas.dataset import DatasetReader

    assert "seatrial.card" not in DatasetReader(folder / "trial-000.mcap").metadata()  # the other members as they were


def test_allan_of_a_static_set_equals_the_one_record(sim_result, sim_trial, tmp_path, capsys):
    import sim
    from recorder.output import rotated_name

    one = sim_trial("static", seed=1, duration_s=900.0)
    files, _ = sim.write_trial_set(sim_result("static", seed=1, duration_s=900.0),
                                   lambda k: rotated_name(tmp_path / "static.mcap", k), 300.0)
    assert len(files) == 3
    assert main(["allan", str(one), "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["allan", str(tmp_path), "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert b.pop("dataset") == str(tmp_path) and a.pop("dataset") == str(one)
    assert a.pop("config_toml").split("\n", 1)[1] == b.pop("config_toml").split("\n", 1)[1]  # but its name line
    assert a == b and b["gaps"] == 0 and b["duration_s"] > 899


def test_batch_takes_a_set_s_folder_as_one_trial(one_and_set, tmp_path, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    from batch.tasks import is_timing

    one, _, files = one_and_set
    folder = _copy_set(files, tmp_path / "set")
    (folder / "notes.txt").write_text("not a member")  # not hashed, not read
    rows = []
    for k, spec in enumerate((one, folder)):
        out = tmp_path / f"out{k}"
        assert main(["batch", str(spec), "--method", "method2", "--workers", "1", "-o", str(out), "--quiet"]) == 0
        rows += pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 2 and rows[1]["input"] == str(folder) and not rows[1]["error"]
    a, b = ({k: v for k, v in r.items() if k.startswith("method2.") and not is_timing(k)} for r in rows)
    assert a and a == b
    capsys.readouterr()
