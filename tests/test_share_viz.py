"""The report and the Rerun recording show the dataset card and the annotations."""

from __future__ import annotations

import dataclasses

from nav.dataset import Annotation, load
from seatrial.cli import main
from tests._dataset_samples import write_sample
from viz._synthetic import synthetic_run
from viz.recording import plan_recording
from viz.report import write_report

CARD = {"vessel": {"name": "Shioji Maru", "length_m": 49.9, "type": "training ship"}, "licence": "CC-BY-4.0",
        "devices": {"imu": {"make": "Xsens", "model": "MTi-300"}}}


def test_report_and_recording_show_card_and_annotations(tmp_path):
    trial, traces, summary = synthetic_run()
    outage = summary["outage_start_ns"]
    trial = dataclasses.replace(trial, card=CARD, annotations=trial.annotations + [
        Annotation(outage + 120 * 10**9, outage + 165 * 10**9, "turn", "turn 90 deg | to starboard")])
    write_report(trial, traces, summary, tmp_path / "r")
    md = (tmp_path / "r" / "report.md").read_text(encoding="utf-8")
    assert "## The trial (dataset card)" in md and "| vessel.name | Shioji Maru |" in md and "| licence | CC-BY-4.0 |" in md
    assert "| devices.imu.make | Xsens |" in md
    assert "## Annotations" in md and "| +2.0 | 45.0 | turn | turn 90 deg / to starboard |" in md
    plan = plan_recording(trial, traces, summary)
    assert "/card" in plan.paths
    assert "/card" not in plan_recording(dataclasses.replace(trial, card={}), traces, summary).paths


def test_load_reads_the_card(tmp_path):
    path = tmp_path / "t.mcap"
    write_sample(path, seconds=2.0)
    assert load(path).card == {}
    assert main(["card", str(path), "--set", "vessel.type=training ship", "--set", "licence=CC0-1.0"]) == 0
    card = load(path).card
    assert card["vessel"]["type"] == "training ship" and card["licence"] == "CC0-1.0"
