"""export streams: tables written every FLUSH_ROWS rows are the tables written at once (the old, in-memory export)."""

from __future__ import annotations

import pathlib

import pytest

from schemas import messages as m
from schemas import tabular
from schemas.dataset import DatasetWriter
from tests._dataset_samples import T0_NS, write_sample


def _files(folder: pathlib.Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _same(x, y) -> bool:
    """Equal cell for cell, NaN equal to NaN (the tables keep NaN as NaN)."""
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    if isinstance(x, float) and isinstance(y, float) and x != x and y != y:
        return True
    return type(x) is type(y) and x == y


def _same_table(a, b) -> bool:
    return (a.schema.equals(b.schema, check_metadata=True)
            and all(_same(a.column(n).to_pylist(), b.column(n).to_pylist()) for n in a.schema.names))


def _export(src, out, fmt, flush_rows, monkeypatch):
    monkeypatch.setattr(tabular, "FLUSH_ROWS", flush_rows)
    return tabular.export_dataset(src, out, fmt)


def _late_publish_trial(path) -> None:
    """An IMU whose publish time equals its time for 250 rows, then differs (a receiver that starts stamping)."""
    with DatasetWriter(path) as w:
        for i in range(400):
            t = T0_NS + i * 10_000_000
            msg = m.Imu(time_ns=t, frame_id="imu", temperature_c=25.0 + 0.001 * i, sequence=i)
            msg.angular_velocity_b.z = 1e-3 * i
            w.write("/imu", msg, log_time_ns=t + 3_000_000, publish_time_ns=t if i < 250 else t + 1_000)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_streamed_export_equals_the_whole_table_export(tmp_path, monkeypatch, fmt):
    src = tmp_path / "trial.mcap"
    write_sample(src, seconds=6.0)
    whole = _export(src, tmp_path / "whole", fmt, 10**9, monkeypatch)      # every row in memory, one write
    streamed = _export(src, tmp_path / "streamed", fmt, 37, monkeypatch)   # 37 rows at a time
    assert streamed == whole
    assert any(c["count"] > 37 * 10 for c in whole["channels"])
    if fmt == "csv":
        assert _files(tmp_path / "streamed") == _files(tmp_path / "whole")
    else:
        import pyarrow.parquet as pq

        for c in whole["channels"]:
            if c["file"]:
                a, b = (pq.read_table(tmp_path / d / c["file"]) for d in ("whole", "streamed"))
                assert _same_table(a, b), c["file"]


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_a_publish_time_column_that_appears_late_is_added_to_the_rows_written(tmp_path, monkeypatch, fmt):
    src = tmp_path / "late.mcap"
    _late_publish_trial(src)
    _export(src, tmp_path / "whole", fmt, 10**9, monkeypatch)
    _export(src, tmp_path / "streamed", fmt, 64, monkeypatch)   # 3 flushes without the column, then with it
    name = f"imu.{fmt}"
    if fmt == "csv":
        whole = (tmp_path / "whole" / name).read_text()
        assert (tmp_path / "streamed" / name).read_text() == whole
        assert whole.splitlines()[0].startswith("time_ns,log_time_ns,publish_time_ns,")
    else:
        import pyarrow.parquet as pq

        a, b = pq.read_table(tmp_path / "whole" / name), pq.read_table(tmp_path / "streamed" / name)
        assert _same_table(a, b)
        assert a.column("publish_time_ns").to_pylist()[249:251] == [T0_NS + 249 * 10_000_000,
                                                                   T0_NS + 250 * 10_000_000 + 1_000]
    assert not list((tmp_path / "streamed").glob("*.partial"))


def test_a_bad_input_leaves_no_tables(tmp_path, monkeypatch):
    src = tmp_path / "trial.mcap"
    write_sample(src, seconds=6.0)
    data = bytearray(src.read_bytes())
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(bytes(data[: len(data) * 2 // 3]))   # cut short: refused once the reader reaches the cut
    out = tmp_path / "out"
    monkeypatch.setattr(tabular, "FLUSH_ROWS", 16)
    with pytest.raises(tabular.DatasetError):
        tabular.export_dataset(bad, out, "csv")
    assert not out.exists()
