"""``seatrial annotate``: add, list, remove, import, export; the dataset is
rewritten atomically and every other record is carried over unchanged."""

from __future__ import annotations

import json
import os

import pytest

from schemas import annotations as A
from schemas.dataset import DatasetReader
from seatrial.cli import main
from tests._dataset_samples import T0_NS, write_sample
from tests._records import snapshot

ANN = ("/annotations", "/annotations/log")


@pytest.fixture
def trial(tmp_path):
    path = tmp_path / "t.mcap"
    write_sample(path, seconds=5.0)
    return path


def _others(snap):
    return {k: v for k, v in snap.items() if k not in ("messages", "order")}, \
        {t: m for t, m in snap["messages"].items() if t not in ANN}, \
        [m for t, m in snap["order"] if t not in ANN]


def test_add_keeps_every_other_record(trial, capsys):
    before = snapshot(trial)
    assert main(["annotate", str(trial), "add", "--start", "1.5", "--end", "2500ms", "--label", "turn",
                 "--note", "hard to port", "--author", "mate", "--tag", "manoeuvre"]) == 0
    after = snapshot(trial)
    meta_b, msgs_b, order_b = _others(before)
    meta_a, msgs_a, order_a = _others(after)
    # header, every schema and channel (same ids), attachment and metadata record; every other message, in order
    assert meta_a["header"] == meta_b["header"]
    assert meta_a["attachments"] == meta_b["attachments"] and meta_a["metadata"] == meta_b["metadata"]
    assert all(after["schemas"][i] == s for i, s in before["schemas"].items())
    assert all(after["channels"][i] == c for i, c in before["channels"].items())
    assert msgs_a == msgs_b and order_a == order_b
    anns = A.read_annotations(trial)
    assert len(anns) == 3
    new = [a for a in anns if a.label == "turn" and a.author == "mate"]
    assert len(new) == 1 and new[0].start_ns == T0_NS + 1_500_000_000 and new[0].end_ns == T0_NS + 2_500_000_000
    assert new[0].text == "hard to port" and list(new[0].tags) == ["manoeuvre"] and new[0].id and new[0].created_ns > 0
    # the old annotations keep their content (and now carry their derived id)
    old = {(a.start_ns, a.label, a.text, a.author, tuple(a.tags)) for a in anns if a is not new[0]}
    assert (T0_NS + 2_000_000_000, "gnss-outage-start", "GNSS outage starts", "test", ("outage", "gnss")) in old
    # the Foxglove mirror: a start entry per annotation and an end entry per span
    assert len(after["messages"]["/annotations/log"]) == 5
    # still a valid MCAP for the mcap library's own reader, summary included
    from mcap.reader import make_reader
    with open(trial, "rb") as f:
        r = make_reader(f)
        n = sum(1 for _ in r.iter_messages())
        assert r.get_summary().statistics.message_count == n
    assert n == sum(len(v) for v in after["messages"].values())


def test_list_remove_and_ids(trial, capsys):
    main(["annotate", str(trial), "add", "--start", "2023-11-14T22:13:21Z", "--label", "buoy"])
    capsys.readouterr()
    assert main(["annotate", str(trial), "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["label"] for r in sorted(rows, key=lambda r: r["start_ns"])] == ["buoy", "gnss-outage-start", "turn"]
    buoy = next(r for r in rows if r["label"] == "buoy")
    assert buoy["start_ns"] == T0_NS + 1_000_000_000 == buoy["end_ns"]
    outage = next(r for r in rows if r["label"] == "gnss-outage-start")
    before = snapshot(trial)
    assert main(["annotate", str(trial), "remove", outage["id"]]) == 0
    assert sorted(a.label for a in A.read_annotations(trial)) == ["buoy", "turn"]
    assert _others(snapshot(trial))[1:] == _others(before)[1:]
    capsys.readouterr()
    assert main(["annotate", str(trial), "remove", "nope"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and "no annotation with id nope" in err and err.count("\n") == 1


def test_export_import_round_trip(trial, tmp_path, capsys):
    csv_path = tmp_path / "marks.csv"
    main(["annotate", str(trial), "add", "--start", "3", "--end", "4.25", "--label", "dzupt", "--note", 'a, "quoted" note'])
    assert main(["annotate", str(trial), "export", str(csv_path)]) == 0
    exported = sorted((a.start_ns, a.end_ns, a.label, a.text, a.author, tuple(a.tags)) for a in A.read_annotations(trial))
    other = tmp_path / "other.mcap"
    write_sample(other, seconds=5.0)
    main(["annotate", str(other), "remove", *[A.effective_id(a) for a in A.read_annotations(other)]])
    assert A.read_annotations(other) == []
    assert main(["annotate", str(other), "import", str(csv_path)]) == 0
    got = sorted((a.start_ns, a.end_ns, a.label, a.text, a.author, tuple(a.tags)) for a in A.read_annotations(other))
    assert got == exported
    # importing the same file again adds nothing (ids are kept)
    assert main(["annotate", str(other), "import", str(csv_path)]) == 0
    assert len(A.read_annotations(other)) == len(exported)
    # a hand-written CSV with relative times
    hand = tmp_path / "hand.csv"
    hand.write_text("start,end,label,note\n10s,,late,\n1min,,bad,\n", encoding="utf-8")
    capsys.readouterr()
    assert main(["annotate", str(other), "import", str(hand)]) == 1  # 1 min is past the 5 s trial
    err = capsys.readouterr().err
    assert "hand.csv" in err and "outside the trial" in err
    hand.write_text("start,end,label,note\n1.25,2,late,by hand\n", encoding="utf-8")
    assert main(["annotate", str(other), "import", str(hand)]) == 0
    assert any(a.label == "late" and a.start_ns == T0_NS + 1_250_000_000 and a.end_ns == T0_NS + 2_000_000_000
               for a in A.read_annotations(other))
    hand.write_text("start,label\nsoon,late\n", encoding="utf-8")
    capsys.readouterr()
    assert main(["annotate", str(other), "import", str(hand)]) == 1
    assert "line 2" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["add", "--start", "1x", "--label", "a"], "--start '1x': give seconds"),
    (["add", "--start", "2", "--end", "1", "--label", "a"], "before the start"),
    (["add", "--start", "60", "--label", "a"], "outside the trial"),
])
def test_bad_times_one_line_file_untouched(trial, capsys, argv, words):
    data = trial.read_bytes()
    assert main(["annotate", str(trial), *argv]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and words in err and err.count("\n") == 1
    assert trial.read_bytes() == data


def test_failed_rewrite_leaves_the_original(trial, monkeypatch):
    data = trial.read_bytes()
    import mcap.writer

    def boom(self, *a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mcap.writer.Writer, "add_attachment", boom)
    assert main(["annotate", str(trial), "add", "--start", "1", "--label", "x"]) == 1
    assert trial.read_bytes() == data
    assert sorted(os.listdir(trial.parent)) == ["t.mcap"]  # no temporary file left


def test_foxglove_log_mirror(trial):
    main(["annotate", str(trial), "add", "--start", "1", "--end", "3", "--label", "turn", "--note", "to port", "--author", "mate"])
    logs = [(m.log_time, obj) for topic, obj, m in DatasetReader(trial).decoded(["/annotations/log"])]
    turn = [(t, o) for t, o in logs if o.name == "mate"]
    assert [t for t, _ in turn] == [T0_NS + 1_000_000_000, T0_NS + 3_000_000_000]
    assert turn[0][1].message == "turn: to port (for 2.0 s)" and turn[0][1].name == "mate"
    assert turn[0][1].timestamp.ToNanoseconds() == T0_NS + 1_000_000_000
    assert turn[1][1].message == "turn ends"
