"""The data contract: generated modules up to date, field numbers forever,
every field documented, old datasets still readable."""

from __future__ import annotations

import copy
import json
import pathlib
import re

import pytest

from schemas import messages, regenerate

ROOT = pathlib.Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden-v1.mcap"


def test_committed_pb2_modules_are_up_to_date(tmp_path):
    generated = regenerate.generate(tmp_path)
    names = sorted(p.name for p in generated)
    committed = sorted(p.name for p in (ROOT / "schemas").glob("*_pb2.py"))
    assert names == committed, "a .proto has no committed *_pb2.py, or the reverse: run python -m schemas.regenerate"
    for p in generated:
        ours = (ROOT / "schemas" / p.name).read_bytes()
        assert p.read_bytes() == ours, f"schemas/{p.name} is out of date: run python -m schemas.regenerate"


def test_field_numbers_match_the_snapshot():
    snapshot = json.loads(regenerate.SNAPSHOT.read_text())
    problems = regenerate.check_snapshot(regenerate.field_table(), snapshot)
    assert problems == [], "\n".join(problems)


def test_snapshot_check_catches_renumbering_retyping_and_removal():
    current = regenerate.field_table()
    snapshot = copy.deepcopy(current)
    assert regenerate.check_snapshot(current, snapshot) == []

    def fields(table, name):
        return table["messages"][name]["fields"]

    renumbered = copy.deepcopy(current)
    imu = fields(renumbered, "seatrial.v1.Imu")
    a, b = imu[2], imu[3]  # swap the numbers of angular_velocity_b and specific_force_b
    a[1], b[1] = b[1], a[1]
    problems = regenerate.check_snapshot(renumbered, snapshot)
    assert any("renamed or renumbered" in p for p in problems)

    retyped = copy.deepcopy(current)
    next(f for f in fields(retyped, "seatrial.v1.Dvl") if f[0] == "depth_m")[2] = "float"
    assert any("changed type double -> float" in p for p in regenerate.check_snapshot(retyped, snapshot))

    removed = copy.deepcopy(current)
    removed["messages"]["seatrial.v1.GnssFix"]["fields"] = [f for f in fields(removed, "seatrial.v1.GnssFix") if f[0] != "hdop"]
    assert any("hdop = 8 was removed" in p for p in regenerate.check_snapshot(removed, snapshot))
    removed["messages"]["seatrial.v1.GnssFix"]["reserved"] = [[8, 8]]
    assert regenerate.check_snapshot(removed, snapshot) == []  # reserving it is the right way

    added = copy.deepcopy(current)
    fields(added, "seatrial.v1.Heading").append(["sd_rad", 99, "double"])
    assert any("is new" in p for p in regenerate.check_snapshot(added, snapshot))

    enum = copy.deepcopy(current)
    enum["enums"]["seatrial.v1.FixQuality"][4][0] = "FIX_QUALITY_RTK"
    assert any("enum seatrial.v1.FixQuality" in p for p in regenerate.check_snapshot(enum, snapshot))


def test_every_channel_of_the_design_has_its_message():
    # DESIGN.md's channel table, topic -> message
    design = {
        "/imu": "Imu", "/dvl": "Dvl", "/gnss/fix": "GnssFix", "/gnss/location": "foxglove.LocationFix",
        "/gnss/velocity": "GnssVelocity", "/heading": "Heading", "/attitude/reference": "Attitude",
        "/recorder/diagnostics": "Diagnostics", "/recorder/clock": "ClockModel", "/annotations": "Annotation",
        "/truth/pose": "TruthPose",
    }
    for topic, name in design.items():
        full = name if "." in name else f"seatrial.v1.{name}"
        assert messages.TOPICS[topic].DESCRIPTOR.full_name == full
    assert messages.message_type_for_topic("/raw/gnss").DESCRIPTOR.full_name == "seatrial.v1.RawBytes"
    assert messages.message_type_for_topic("/nav/method1/solution").DESCRIPTOR.full_name == "seatrial.v1.NavSolution"
    for cls in messages.MESSAGE_TYPES.values():
        if cls.DESCRIPTOR.full_name.startswith("seatrial."):
            assert cls.DESCRIPTOR.file.package == "seatrial.v1"


_FIELD = re.compile(r"^\s*(repeated\s+)?[\w.]+\s+\w+\s*=\s*\d+\s*;")


@pytest.mark.parametrize("proto", sorted(p.name for p in (ROOT / "schemas").glob("*.proto")))
def test_every_field_is_documented(proto):
    """Each field sits in a block of fields led by a comment (its unit and frame)."""
    lines = (ROOT / "schemas" / proto).read_text().splitlines()
    undocumented = []
    for i, line in enumerate(lines):
        if not _FIELD.match(line) or "enum" in line:
            continue
        j = i - 1
        while j >= 0 and _FIELD.match(lines[j]):
            j -= 1
        lead = lines[j].strip() if j >= 0 else ""
        ok = lead.startswith("//")
        if proto == "common.proto" and lead.startswith("message"):
            ok = lines[j - 1].strip().startswith("//")  # Vector3 / Quaternion: documented once
        if not ok:
            undocumented.append(f"{proto}:{i + 1}: {line.strip()}")
    assert undocumented == [], "fields without a comment:\n" + "\n".join(undocumented)


def test_units_are_in_the_names_or_comments():
    """Numeric fields name their unit (suffix) or are counts/flags documented as such."""
    suffixes = ("_ns", "_m", "_rad", "_rad_s", "_deg", "_mps", "_c", "_s", "_ppb", "_hz", "_bytes", "_ppt")
    unitless = {"sequence", "status", "satellites", "hdop", "gps_week", "scale_error", "bytes", "messages",
                "parse_errors", "checksum_errors", "unknown_sentences", "reconnects", "dropped", "samples",
                "quality", "x", "y", "z", "w", "id",
                "ensemble", "beam_correlation", "beam_amplitude", "beam_percent_good"}  # counts, documented
    table = regenerate.field_table()
    bad = []
    for name, msg in table["messages"].items():
        if not name.startswith("seatrial."):
            continue
        for fname, _number, ftype in msg["fields"]:
            if ftype.split()[-1] in ("double", "float", "int64", "int32", "uint32", "uint64") and fname not in unitless:
                if not fname.endswith(suffixes):
                    bad.append(f"{name}.{fname}")
    assert bad == []


def test_golden_v1_dataset_still_reads():
    """A dataset written by schema version 1 reads back with today's code, value for value."""
    from schemas.dataset import DatasetReader

    r = DatasetReader(GOLDEN)
    s = r.summary()
    assert {t: c.count for t, c in s.channels.items()} == {
        "/imu": 100, "/gnss/fix": 5, "/gnss/location": 5, "/gnss/velocity": 5, "/heading": 10,
        "/attitude/reference": 10, "/truth/pose": 10, "/truth/imu_error": 10, "/raw/gnss": 1,
        "/recorder/clock": 1, "/dvl": 1, "/depth": 1, "/annotations": 2,
    }
    assert s.dataset_info["schema_version"] == "1"
    seen = set()
    for topic, o, m in r.decoded(["/imu", "/gnss/fix", "/dvl"]):
        if topic == "/imu" and o.sequence == 42:
            assert o.angular_velocity_b.x == 0.001330919793665682
            assert o.specific_force_b.z == -9.805126015813995
            assert (o.time_ns, m.log_time) == (1700000000420000000, 1700000000423000000)
            seen.add(topic)
        if topic == "/gnss/fix" and o.time_ns == 1700000000400000000:
            assert (o.latitude_deg, o.longitude_deg) == (35.550002, 139.79999998732333)
            assert o.quality == messages.FixQuality.FIX_QUALITY_RTK_FIXED
            seen.add(topic)
        if topic == "/dvl":
            assert o.bottom_velocity_d.x == 4.579556127827299 and o.bottom_lock
            seen.add(topic)
    assert seen == {"/imu", "/gnss/fix", "/dvl"}
