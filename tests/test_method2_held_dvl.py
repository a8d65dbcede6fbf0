"""A DVL record that repeats the one before it is a held reading, not a new ping: Method 2 does not take it.

tokyo-bay's DVL is the paper's bridge display, read by eye every 1-2 s and
written down at 1 Hz (sim/scenarios/tokyo-bay.toml, [dvl.display]): about a
third of its records repeat the one before. Taken as independent pings, the
same error counted twice or three times (the innovations' lag-1
autocorrelation 0.34 and 0.52 on seed 1) and the filter believed the
velocity and heading better than they were. Each held record gets the
status "held" and no update, in the whole replay and over time blocks alike
(the record before a block's first may be in the block before).
"""

from __future__ import annotations

import numpy as np

from nav import dataset as D
from nav import stream_replay as S
from nav.replay import replay


def _repeats(v: np.ndarray) -> int:
    return int(np.sum(np.all(v[1:] == v[:-1], axis=1)))


def test_held_dvl_readings_are_not_taken_whole_or_over_blocks(sim_result, tmp_path, monkeypatch):
    import sim

    result = sim_result("tokyo-bay", seed=2, duration_s=900.0)
    files, _ = sim.writer.write_trial_set(result, lambda k: tmp_path / f"trial-{k:03d}.mcap", 300.0)
    assert len(files) == 3
    v = np.asarray(D.load(tmp_path).streams["dvl"]["v_d"], float)
    n_held = _repeats(v[np.isfinite(v).all(axis=1)])
    assert n_held > len(v) / 5                                   # the display holds a third of the records
    _, whole_traces, whole = replay(tmp_path, "2")
    m = whole["methods"]["method2"]
    assert m["dvl_held"] == n_held
    assert m["dvl_used"] + m["dvl_rejected"] + m["dvl_held"] + m["dvl_no_lock"] <= len(v)
    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)             # many blocks a file
    _, traces, streamed = replay(tmp_path, "2", stream=True)
    assert streamed["methods"]["method2"]["dvl_held"] == n_held
    a, b = whole_traces["method2"], traces["method2"]
    np.testing.assert_allclose(b["solution/lat_rad"].values, a["solution/lat_rad"].values, rtol=0, atol=1e-12)
    # taking every record (as the paper did: its preset) is still there, and differs
    _, _, every = replay(tmp_path, "2", config={"method2": {"dvl_skip_held": False}})
    e = every["methods"]["method2"]
    assert e["dvl_held"] == 0 and e["dvl_used"] > m["dvl_used"]
