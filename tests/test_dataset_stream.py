"""nav.dataset.TrialBlocks: a trial read as consecutive time blocks joins, bit for bit, into what load() gives."""

from __future__ import annotations

import numpy as np
import pytest

from nav import dataset as D
from schemas import messages as m
from schemas.dataset import DatasetWriter
from seatrial.cli import main
from tests._dataset_samples import T0_NS


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stream")
    assert main(["simulate", "--scenario", "tokyo-bay-clean", "--duration", "200", "--rotate-duration", "60",
                 "-o", str(folder / "trial.mcap"), "--quiet"]) == 0
    return folder


def _joined(blocks: list[D.Trial]) -> dict[str, dict[str, np.ndarray]]:
    return {g: {k: np.concatenate([b.streams[g][k] for b in blocks]) for k in blocks[0].streams[g]}
            for g in blocks[0].streams}


def _check_equal(whole: D.Trial, reader: D.TrialBlocks, blocks: list[D.Trial]) -> None:
    joined = _joined(blocks)
    assert set(joined) == set(whole.streams)
    for g, s in whole.streams.items():
        assert set(joined[g]) == set(s), g
        for k, v in s.items():
            got = joined[g][k]
            assert got.dtype == v.dtype and got.shape == v.shape, f"{g}.{k}"
            assert got.tobytes() == v.tobytes(), f"{g}.{k}"            # bit for bit
    assert reader.info == whole.info and reader.config_toml == whole.config_toml and reader.card == whole.card
    assert [(a.start_ns, a.end_ns, a.label, a.text) for a in reader.annotations] == \
        [(a.start_ns, a.end_ns, a.label, a.text) for a in whole.annotations]
    # the blocks follow each other: every row of a block before every row of the next
    spans = [(min(int(s.t_ns[0]) for s in b.streams.values() if len(s)),
              max(int(s.t_ns[-1]) for s in b.streams.values() if len(s))) for b in blocks]
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:]))


def test_streamed_set_equals_the_whole_load(small_set, monkeypatch):
    whole = D.load(small_set)
    assert len(whole.members) == 4
    monkeypatch.setattr(D._Batch, "BATCH_BYTES", 256 * 1024)      # many batches a file
    monkeypatch.setattr(D, "STREAM_MARGIN_NS", 2_000_000_000)
    reader = D.TrialBlocks(small_set)
    blocks = list(reader)
    assert len(blocks) > 10
    assert reader.members == whole.members
    _check_equal(whole, reader, blocks)
    assert reader.annotations                                     # (a turn) read as load() reads them


def test_streamed_file_equals_the_whole_load(small_set):
    one = str(small_set / "trial-001.mcap")
    reader = D.TrialBlocks(one)
    blocks = list(reader)                                         # default batch: the file in one or two blocks
    _check_equal(D.load(one), reader, blocks)


def test_a_row_older_than_the_blocks_handed_out_is_one_clear_error(tmp_path, monkeypatch):
    path = tmp_path / "late.mcap"
    with DatasetWriter(path) as w:
        for i in range(3000):
            t = T0_NS + i * 10_000_000
            w.write("/imu", m.Imu(time_ns=t, frame_id="imu", sequence=i), log_time_ns=t)
        t_late = T0_NS + 1_000_000_000
        w.write("/dvl", m.Dvl(time_ns=t_late, frame_id="dvl", bottom_lock=True), log_time_ns=T0_NS + 30_000_000_000)
    monkeypatch.setattr(D._Batch, "BATCH_BYTES", 4096)
    monkeypatch.setattr(D, "STREAM_MARGIN_NS", 1_000_000_000)
    with pytest.raises(D.StreamOrderError, match="/dvl: a row .* older than rows already handed out"):
        list(D.TrialBlocks(path))
    assert len(D.load(path).dvl) == 1                             # the whole load reads it
