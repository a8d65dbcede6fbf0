"""One way to use every command: --overwrite, the subcommand's usage, errors naming their file, .gitignore."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from seatrial import cli

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("seatrial: ") and "Traceback" not in err[0]
    return err[0]


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    path = tmp_path_factory.mktemp("trial") / "t.mcap"
    assert cli.main(["simulate", "--duration", "120", "--quiet", "-o", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def tables(trial, tmp_path_factory):
    out = tmp_path_factory.mktemp("tables") / "t"
    assert cli.main(["export", str(trial), "-o", str(out)]) == 0
    return out


#: every command that writes files, with the output that is already there
WRITERS = [
    (["simulate", "--duration", "5", "-o", "{file}"], "file"),
    (["export", "{trial}", "-o", "{folder}"], "folder"),
    (["import", "csv", "{tables}", "-o", "{file}"], "file"),
    (["demo", "-o", "{demo}", "--duration", "60"], "demo"),
    (["allan", "{trial}", "-o", "{allan}"], "allan"),
    (["replay", "{trial}", "--rrd", "{file}"], "file"),
    (["report", "{trial}", "-o", "{folder}"], "folder"),
    (["report", "{trial}", "-o", "{empty}", "--rrd", "{file}"], "file"),
    (["view", "{trial}", "--rrd", "{file}", "--no-spawn"], "file"),
    (["recover", "{trial}", "-o", "{file}"], "file"),
    (["reparse", "{trial}", "-o", "{file}"], "file"),
]


def _names(tmp_path, trial, tables):
    names = {"trial": str(trial), "tables": str(tables), "file": str(tmp_path / "mine.out"),
             "folder": str(tmp_path / "full"), "empty": str(tmp_path / "empty"), "demo": str(tmp_path / "demo"),
             "allan": str(tmp_path / "allan")}
    (tmp_path / "mine.out").write_bytes(b"mine")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_bytes(b"mine")
    (tmp_path / "empty").mkdir()
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "trial.mcap").write_bytes(b"mine")
    (tmp_path / "allan").mkdir()
    (tmp_path / "allan" / "imu.toml").write_bytes(b"mine")
    return names


@pytest.mark.parametrize("argv, kind", WRITERS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in WRITERS])
def test_every_writing_command_refuses_to_overwrite_without_the_one_flag(tmp_path, capsys, trial, tables, argv, kind):
    names = _names(tmp_path, trial, tables)
    target = {"file": tmp_path / "mine.out", "folder": tmp_path / "full" / "notes.txt",
              "demo": tmp_path / "demo" / "trial.mcap", "allan": tmp_path / "allan" / "imu.toml"}[kind]
    capsys.readouterr()
    assert cli.main([a.format(**names) for a in argv]) == 1
    line = _one_line(capsys)
    assert "--overwrite" in line and str(target.parent if kind != "file" else target) in line, line
    assert target.read_bytes() == b"mine"
    # the flag is accepted by every one of them
    parser = cli.build_parser()
    args = parser.parse_args([a.format(**names) for a in argv] + ["--overwrite"])
    assert args.overwrite is True


def test_overwrite_replaces_and_the_old_names_still_work(tmp_path, capsys, trial, tables):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"mine")
    assert cli.main(["simulate", "--duration", "5", "--quiet", "-o", str(out), "--overwrite"]) == 0
    assert out.stat().st_size > 1000
    assert cli.main(["import", "csv", str(tables), "-o", str(out), "--force"]) == 0  # the old name, an alias
    assert cli.main(["import", "csv", str(tables), "-o", str(out), "--overwrite"]) == 0
    folder = tmp_path / "tables"
    folder.mkdir()
    (folder / "notes.txt").write_text("x")
    assert cli.main(["export", str(trial), "-o", str(folder), "--force"]) == 0
    assert cli.main(["export", str(trial), "-o", str(folder), "--overwrite"]) == 0
    assert (folder / "imu.csv").is_file()
    rrd = tmp_path / "r.rrd"
    rrd.write_bytes(b"mine")
    assert cli.main(["replay", str(trial), "--outage-start", "60", "--rrd", str(rrd), "--overwrite"]) == 0
    assert rrd.read_bytes()[:4] != b"mine"


def _commands():
    return [m.NAME for m in cli._command_modules()]


@pytest.mark.parametrize("name", _commands())
def test_a_mistyped_option_shows_the_subcommands_usage(capsys, name):
    with pytest.raises(SystemExit) as exc:
        cli.main([name, "--no-such-option"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: seatrial {name}"), err
    assert f"seatrial {name}: error:" in err


def test_a_mistyped_option_after_the_arguments_too(capsys, trial):
    with pytest.raises(SystemExit):
        cli.main(["info", str(trial), "--jsn"])
    err = capsys.readouterr().err
    assert err.startswith("usage: seatrial info") and "unrecognized arguments: --jsn" in err


def test_errors_about_a_trial_name_its_file(capsys, trial, sim_trial):
    moving = sim_trial("tokyo-bay", seed=1, duration_s=700.0)  # long enough for Allan, but under way
    assert cli.main(["allan", str(moving)]) == 1
    line = _one_line(capsys)
    assert line.startswith(f"seatrial: {moving}: the IMU is not at rest in this record"), line
    assert cli.main(["replay", str(trial), "--outage-start", "2h"]) == 1
    line = _one_line(capsys)
    assert line.startswith(f"seatrial: {trial}: outage start ") and "is outside the trial" in line, line


def test_allan_takes_exactly_its_minimum_and_says_so_below_it(capsys, sim_trial):
    from seatrial.commands.allan import MIN_DURATION_S

    exact = sim_trial("static", seed=3, duration_s=MIN_DURATION_S)
    assert cli.main(["allan", str(exact), "--json"]) == 0
    capsys.readouterr()
    short = sim_trial("static", seed=3, duration_s=MIN_DURATION_S - 1.0)
    assert cli.main(["allan", str(short)]) == 1
    line = _one_line(capsys)
    assert f"{short}: 599 s of IMU data; Allan variance needs at least 600 s" in line, line


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_the_demo_leaves_a_clone_clean(tmp_path, monkeypatch, capsys):
    """A folder under git with the repository's .gitignore: the demo (its default output) adds nothing git sees."""
    repo = tmp_path / "clone"
    repo.mkdir()
    shutil.copy(ROOT / ".gitignore", repo / ".gitignore")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", ".gitignore"], check=True)
    subprocess.run([*git, "commit", "-qm", "init"], check=True)
    monkeypatch.chdir(repo)
    assert cli.main(["demo", "--duration", "240", "--seed", "2"]) == 0
    assert (repo / "seatrial-demo" / "trial.rrd").is_file() and (repo / "seatrial-demo" / "report").is_dir()
    status = subprocess.run([*git, "status", "--porcelain", "--untracked-files=all"], capture_output=True, text=True,
                            check=True).stdout
    assert status == "", status


def test_allan_without_its_extra_says_how_to_install_it_in_one_line(monkeypatch, capsys, trial):
    import sys

    monkeypatch.setitem(sys.modules, "allantools", None)  # as after `pip install seatrial` without [allan]
    assert cli.main(["allan", str(trial)]) == 1
    assert _one_line(capsys) == ("seatrial: the Allan deviation needs allantools, which is not installed: "
                                 "pip install 'seatrial[allan]'")
    from nav import allan

    with pytest.raises(allan.AllanError, match=r"pip install 'seatrial\[allan\]'"):
        allan.allan_deviation(__import__("numpy").zeros(1000), 100.0)


def test_the_runtime_dependencies_hold_no_test_or_documentation_toolchain():
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    names = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower() for d in deps}
    assert not names & {"pytest", "sphinx", "numpydoc", "allantools", "filterpy", "grpcio-tools"}, names
