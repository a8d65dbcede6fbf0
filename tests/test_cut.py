"""``seatrial cut``: a span of a dataset, optionally without some topics; kept
records unchanged, overlapping annotations, metadata and attachments along."""

from __future__ import annotations

import json

import pytest

from schemas import annotations as A
from seatrial.cli import main
from tests._dataset_samples import T0_NS, write_sample
from tests._records import snapshot

ANN = ("/annotations", "/annotations/log")


@pytest.fixture
def trial(tmp_path):
    path = tmp_path / "t.mcap"
    write_sample(path, seconds=5.0)
    return path


def _by_topic(snap):
    return {t: [m[1:] for m in ms] for t, ms in snap["messages"].items() if t not in ANN}  # without the channel id


def test_cut_span_and_drop(trial, tmp_path):
    part = tmp_path / "part.mcap"
    lo, hi = T0_NS + 1_800_000_000, T0_NS + 3_200_000_000
    assert main(["cut", str(trial), "--from", "1.8", "--to", "2023-11-14T22:13:23.2Z",
                 "--drop-topics", "/raw/*", "--drop-topics", "/truth/*,/recorder/clock", "-o", str(part)]) == 0
    src, out = snapshot(trial), snapshot(part)
    want = {t: [m for m in ms if lo <= (m[2] or m[1]) <= hi]
            for t, ms in _by_topic(src).items()
            if not (t.startswith("/raw/") or t.startswith("/truth/") or t == "/recorder/clock")}
    want = {t: ms for t, ms in want.items() if ms}
    assert _by_topic(out) == want  # the same messages, byte for byte, nothing else
    assert sum(map(len, want.values())) > 100 and "/imu" in want and "/dvl" in want
    topics = {c[0] for c in out["channels"].values()}
    assert not any(t.startswith(("/raw/", "/truth/")) for t in topics) and "/recorder/clock" not in topics
    assert out["attachments"] == src["attachments"]
    meta = dict(out["metadata"])
    assert meta["seatrial.dataset"] == dict(src["metadata"])["seatrial.dataset"]
    cut = meta["seatrial.cut"]
    assert cut["source"] == "t.mcap" and json.loads(cut["from_ns"]) == lo and json.loads(cut["to_ns"]) == hi
    assert "/raw/gnss" in json.loads(cut["dropped_topics"])
    # the annotations that overlap the span: the outage start (2 s) and the turn (3-4 s)
    assert sorted(a.label for a in A.read_annotations(part)) == ["gnss-outage-start", "turn"]


def test_cut_leaves_out_annotations_outside(trial, tmp_path):
    part = tmp_path / "part.mcap"
    assert main(["cut", str(trial), "--from", "0", "--to", "1.5", "-o", str(part)]) == 0
    assert A.read_annotations(part) == []
    assert main(["cut", str(trial), "--from", "0", "--to", "1.5", "-o", str(part)]) == 1  # exists
    assert main(["cut", str(trial), "--from", "0", "--to", "1.5", "-o", str(part), "--force"]) == 0


@pytest.mark.parametrize("argv, words", [
    (["--from", "3", "--to", "2"], "must be after --from"),
    (["--from", "soon"], "--from 'soon': give seconds"),
    (["--from", "30", "--to", "40"], "outside the trial"),
])
def test_cut_bad_times(trial, tmp_path, capsys, argv, words):
    part = tmp_path / "part.mcap"
    assert main(["cut", str(trial), *argv, "-o", str(part)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and words in err and err.count("\n") == 1
    assert not part.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["t.mcap"]


def test_cut_output_is_not_input(trial, capsys):
    data = trial.read_bytes()
    assert main(["cut", str(trial), "--to", "2", "-o", str(trial), "--force"]) == 1
    assert "must not be the input" in capsys.readouterr().err
    assert trial.read_bytes() == data
