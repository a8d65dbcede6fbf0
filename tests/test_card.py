"""``seatrial card``: set from --set and TOML, checked values, stored as the
seatrial.card record (every other record unchanged), shown by info, --check."""

from __future__ import annotations

import json

import pytest

from schemas import card as C
from seatrial.cli import main
from tests._dataset_samples import write_sample
from tests._records import snapshot

TOML = '''
description = "Tokyo Bay trial, seven hard turns"
area = "Tokyo Bay"
date = 2020-10-28
sea_state = "2"
operator = "TUMSAT"
contact = "Jane Doe <jane@example.org>"
licence = "CC-BY-4.0"
[vessel]
type = "training ship"
[devices.imu]
make = "Xsens"
serial = "0123"
firmware = "1.2"
[devices.dvl]
make = "Teledyne RDI"
serial = "9"
firmware = "51.40"
[mounting]
method = "total station survey in dry dock, 5 mm"
description = "IMU on the bridge centre line, DVL in the sea chest"
'''


@pytest.fixture
def trial(tmp_path):
    path = tmp_path / "t.mcap"
    write_sample(path, seconds=3.0)
    return path


def test_card_from_toml_set_check_info(trial, tmp_path, capsys):
    before = snapshot(trial)
    assert main(["card", str(trial), "--check"]) == 1
    out = capsys.readouterr().out
    assert "missing: licence" in out and "missing: vessel.type" in out and "missing: devices.imu.serial" in out
    toml = tmp_path / "card.toml"
    toml.write_text(TOML, encoding="utf-8")
    assert main(["card", str(trial), "--from", str(toml)]) == 0
    card = C.read_card(trial)
    # started from what the dataset already says (vessel name and length, device models)
    assert card["vessel"] == {"name": "test ship", "length_m": 50.0, "type": "training ship"}
    assert card["devices"]["imu"] == {"model": "test-imu", "make": "Xsens", "serial": "0123", "firmware": "1.2"}
    assert card["date"] == "2020-10-28" and card["sea_state"] == "2" and card["licence"] == "CC-BY-4.0"
    capsys.readouterr()
    assert main(["card", str(trial), "--check"]) == 0
    assert "complete" in capsys.readouterr().out
    assert main(["card", str(trial), "--set", "vessel.length_m=49.5", "--set", "licence=CC-BY-4.0 OR LicenseRef-tumsat",
                 "--unset", "sea_state"]) == 0
    card = C.read_card(trial)
    assert card["vessel"]["length_m"] == 49.5 and "sea_state" not in card
    capsys.readouterr()
    assert main(["card", str(trial), "--check"]) == 1
    assert capsys.readouterr().out.splitlines() == ["missing: sea_state: the sea state (Douglas 0-9, or words)"]
    # every other record is as it was; the card is one metadata record
    after = snapshot(trial)
    assert after["order"] == before["order"] and after["attachments"] == before["attachments"]
    assert after["schemas"] == before["schemas"] and after["channels"] == before["channels"]
    meta = dict(after["metadata"])
    assert meta["seatrial.dataset"] == dict(before["metadata"])["seatrial.dataset"]
    assert json.loads(meta["seatrial.card"]["vessel"])["length_m"] == 49.5
    # info shows it, and info --json has it as "card"
    capsys.readouterr()
    assert main(["info", str(trial), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["card"]["devices"]["dvl"]["make"] == "Teledyne RDI" and report["card"]["licence"].startswith("CC-BY-4.0")
    assert main(["info", str(trial)]) == 0
    text = capsys.readouterr().out
    assert "Card:" in text and "mounting.method" in text and "total station survey" in text


@pytest.mark.parametrize("item, words", [
    ("licence=CC BY 4", "not an SPDX licence expression"),
    ("vessel.length_m=long", "not a number of metres"),
    ("vessel.length=50", "unknown card key 'vessel.length'"),
    ("date=yesterday", "ISO 8601 date"),
    ("sea_state=12", "Douglas scale"),
    ("devices.imu.colour=red", "unknown card key"),
    ("vessel.name", "give KEY=VALUE"),
])
def test_card_bad_values_one_line(trial, capsys, item, words):
    data = trial.read_bytes()
    assert main(["card", str(trial), "--set", item]) == 1
    err = capsys.readouterr().err
    assert err.startswith("seatrial: ") and words in err and err.count("\n") == 1
    assert trial.read_bytes() == data


def test_card_check_flags_unusual_licence(trial, capsys):
    main(["card", str(trial), "--set", "licence=WTFPL"])
    capsys.readouterr()
    assert main(["card", str(trial), "--check"]) == 1
    assert "check: licence: WTFPL is not one of the common SPDX ids" in capsys.readouterr().out
