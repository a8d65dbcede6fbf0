"""``seatrial recover`` on damage in the middle of a file (issue 14): it skips what is
damaged, goes on at the next good record, counts exactly what was lost, and its
output never looks cleaner than its input."""

from __future__ import annotations

import struct
import warnings

import pytest
from mcap.opcode import Opcode

from recorder.recover import recover
from schemas.dataset import RECOVER_METADATA, DatasetReader, DatasetWarning
from seatrial.cli import main
from tests import _mcap_mutations as mm
from tests._dataset_samples import write_sample


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    p = tmp_path_factory.mktemp("recover") / "good.mcap"
    counts = write_sample(p, seconds=6.0, seed=5, chunk_seconds=0.5)
    return p, sum(counts.values())


def _read(path):
    r = DatasetReader(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DatasetWarning)
        s = r.summary()
    return s, r.warnings


def _chunk_messages(body: bytes) -> int:
    return sum(1 for op, _ in mm.chunk_inner(body)[1] if op == Opcode.MESSAGE)


def _chunk_offsets(data: bytes):
    pos, out = 8, []
    for op, body in mm.split(data):
        if op == Opcode.CHUNK:
            out.append((pos, body))
        pos += 9 + len(body)
    return out


def test_a_flipped_byte_in_one_chunk_loses_only_that_chunk(sample, tmp_path, capsys):
    path, total = sample
    data = bytearray(path.read_bytes())
    chunks = _chunk_offsets(bytes(data))
    assert len(chunks) >= 8
    at, body = chunks[3]
    data[at + 9 + len(body) - 20] ^= 0x40  # inside its compressed bytes
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(data))
    r = recover(bad, tmp_path / "fixed.mcap")
    lost = _chunk_messages(body)
    assert r.messages == total - lost and r.lost == lost
    assert len(r.skipped) == 1 and r.skipped[0][0] == at and r.skipped[0][1] == at + 9 + len(body)
    s, said = _read(r.output)
    assert sum(c.count for c in s.channels.values()) == total - lost
    assert f"recovered from a damaged file: {lost} of its messages lost" in said
    # the metadata came through a data section whose CRC cannot check any more: marked
    assert "metadata 'seatrial.dataset'" in s.metadata[RECOVER_METADATA]["unverified"]
    rc = main(["recover", str(bad), "-o", str(tmp_path / "cli.mcap")])
    out = capsys.readouterr().out
    assert rc == 0 and "(the input was damaged)" in out and f"messages lost: {lost}" in out
    assert f"skipped bytes {at}-{at + 9 + len(body)}" in out


def test_a_damaged_chunk_length_is_passed_by_scanning_to_the_next_good_record(sample, tmp_path):
    path, total = sample
    data = bytearray(path.read_bytes())
    at, body = _chunk_offsets(bytes(data))[2]
    data[at + 1 + 6] = 0x7F  # the length now claims petabytes
    bad = tmp_path / "len.mcap"
    bad.write_bytes(bytes(data))
    r = recover(bad, tmp_path / "fixed.mcap")
    assert r.lost == _chunk_messages(body) and r.messages == total - r.lost
    assert len(r.skipped) == 1 and r.skipped[0][0] == at


def test_a_bad_crc_on_the_config_attachment_loses_only_the_attachment(sample, tmp_path):
    path, total = sample
    recs = mm.split(path.read_bytes())
    for rec in recs:
        if rec[0] == Opcode.ATTACHMENT:
            rec[1] = rec[1][:-4] + struct.pack("<I", (struct.unpack("<I", rec[1][-4:])[0] + 1) & 0xFFFFFFFF)
    bad = tmp_path / "att.mcap"
    bad.write_bytes(mm.assemble(recs))
    r = recover(bad, tmp_path / "fixed.mcap")
    assert r.messages == total and r.lost == 0
    assert len(r.skipped) == 1 and "attachment 'config.toml'" in r.skipped[0][2]
    s, _ = _read(r.output)
    assert s.attachments == [] and sum(c.count for c in s.channels.values()) == total


def test_messages_whose_channel_is_lost_everywhere_are_counted(sample, tmp_path, capsys):
    path, total = sample
    recs = mm.split(path.read_bytes())
    dvl = next(mm.channel_fields(b)[0] for op, b in recs if op == Opcode.CHANNEL and mm.channel_fields(b)[2] == "/dvl")
    drop = lambda inner: [[op, b] for op, b in inner if not (op == Opcode.CHANNEL and mm.channel_fields(b)[0] == dvl)]
    recs = [r for r in mm.map_chunks(recs, drop) if not (r[0] == Opcode.CHANNEL and mm.channel_fields(r[1])[0] == dvl)]
    bad = tmp_path / "orphans.mcap"
    bad.write_bytes(mm.assemble(recs))
    r = recover(bad, tmp_path / "fixed.mcap")
    assert r.orphans == {dvl: 6} and r.messages == total - 6 and r.lost == 6
    rc = main(["recover", str(bad), "-o", str(tmp_path / "cli.mcap")])
    out = capsys.readouterr().out
    assert rc == 0 and f"6 messages left out: no record of their channel ({dvl}) survived" in out
    assert "(the input was complete)" not in out


def test_a_damaged_metadata_record_is_marked_not_laundered(sample, tmp_path):
    path, total = sample
    data = path.read_bytes()
    assert data.count(b"2.6") == 1
    bad = tmp_path / "meta.mcap"
    bad.write_bytes(data.replace(b"2.6", b"9.6"))  # no CRC recomputed: the data-section CRC no longer checks
    r = recover(bad, tmp_path / "fixed.mcap")
    assert r.messages == total and r.skipped == []
    assert r.unverified == ["metadata 'seatrial.dataset'"]
    s, said = _read(r.output)
    assert s.metadata[RECOVER_METADATA]["unverified"] == "metadata 'seatrial.dataset'"
    assert any("metadata 'seatrial.dataset' could not be verified" in w for w in said), said
    # and recovering the recovered file does not wash the mark off
    again = recover(r.output, tmp_path / "again.mcap")
    assert again.unverified == ["metadata 'seatrial.dataset'"]


def test_an_undamaged_file_recovers_without_a_mark(sample, tmp_path):
    path, total = sample
    r = recover(path, tmp_path / "copy.mcap")
    assert (r.messages, r.lost, r.skipped, r.unverified, r.orphans) == (total, 0, [], [], {})
    s, said = _read(r.output)
    assert RECOVER_METADATA not in s.metadata and said == []
