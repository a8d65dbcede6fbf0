"""Flat memory in the trial's length (issue 19): what the block replay computes piece by piece is, bit for bit,
what it computed whole, and Method 1's state over blocks holds a window of its IMU-rate and step-rate arrays."""

from __future__ import annotations

import numpy as np
import pytest

from nav import stream_replay as S
from nav.spill import Spill, _on_disk, map_rows, unwrap_rows


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint8)


@pytest.mark.parametrize("shape", [(50_001,), (50_001, 3)])
def test_unwrap_by_pieces_is_np_unwrap_bit_for_bit(shape):
    rng = np.random.default_rng(7)
    p = np.cumsum(rng.normal(0.0, 1.2, shape), axis=0)        # jumps over pi, both ways
    p = (p + np.pi) % (2 * np.pi) - np.pi
    p[3] = np.pi                                                # on the boundary numpy corrects by its sign
    p[4] = -np.pi
    whole = np.unwrap(p, axis=0)
    assert np.array_equal(_bits(unwrap_rows(p, rows=997)), _bits(whole))
    got, carry = [], None                                       # a column read in parts, the sum carried
    for a in range(0, len(p), 8_000):
        lo = max(a - 1, 0)
        up, carry = unwrap_rows(p[lo:a + 8_000], rows=1_500, carry=carry, with_carry=True)
        got.append(up[a - lo:])
    assert np.array_equal(_bits(np.concatenate(got)), _bits(whole))


def test_map_rows_goes_to_disk_with_the_same_bits():
    rng = np.random.default_rng(2)
    pd = rng.normal(0.0, 1.0, (20_000, 21))
    store = Spill(0)
    try:
        sd = map_rows(store, lambda x: np.sqrt(np.maximum(x, 0.0)), pd, rows=3_000)
        assert _on_disk(sd) and sd.shape == pd.shape
        ref = np.maximum(pd, 0.0)
        np.sqrt(ref, out=ref)
        assert np.array_equal(_bits(sd), _bits(ref))
        plain = map_rows(None, np.negative, pd, rows=10)          # no store: f(a), in memory
        assert not _on_disk(plain) and np.array_equal(plain, -pd)
    finally:
        store.close()


def test_nees_epochs_by_pieces_are_the_epochs_of_the_whole_column():
    from nav.method2.consistency import NEES_EPOCH_NS, nees_epochs

    rng = np.random.default_rng(4)
    t = np.cumsum(rng.integers(1, 30_000_000, 40_000)).astype(np.int64) + 10**18
    lo, hi = int(t[1234]) + 5, int(t[-777])
    sel = t[(t >= lo) & (t <= hi)]
    sec = (sel - sel[0]) // NEES_EPOCH_NS
    old = sel[np.r_[True, sec[1:] != sec[:-1]]]
    for rows in (1 << 20, 4_096, 333):
        assert np.array_equal(nees_epochs(t, lo, hi, rows=rows), old)


def test_the_reference_at_its_rows_interpolates_as_the_whole_reference(sim_result):
    """evaluate.reference(..., at=times) holds the truth only at the rows around those times, and gives there,
    bit for bit, the interpolated position, speed, attitude and (unwrapped) heading of the whole truth."""
    from nav import evaluate as E
    from nav.replay import resolve_outage_start

    trial = sim_result("tokyo-bay-clean", seed=1, duration_s=900.0).as_trial()
    t_out = resolve_outage_start(trial, None)
    rng = np.random.default_rng(9)
    q = np.sort(rng.integers(t_out - 10**9, int(trial.truth.t_ns[-1]) + 10**9, 200))     # beyond either end too
    q2 = trial.truth.t_ns[::50]                                                             # on rows exactly
    whole = E.reference(trial, t_out)
    part = E.reference(trial, t_out, at=[q, q2], heading_hint=None)
    assert part["heading_unwrapped"] and len(part["t_ns"]) < len(whole["t_ns"]) / 3
    for x in (q, q2):
        for k in ("lat", "lon", "height", "speed", "roll", "pitch"):
            assert np.array_equal(_bits(np.interp(x, part["t_ns"], part[k])),
                                  _bits(np.interp(x, whole["t_ns"], whole[k]))), k
        assert np.array_equal(_bits(E._interp_angle(x, part["t_ns"], part["heading"], True)),
                              _bits(E._interp_angle(x, whole["t_ns"], whole["heading"])))


def test_method1_over_blocks_holds_a_window_not_the_trial(sim_result, tmp_path, monkeypatch):
    """Before its finish, Method 1 stepped over blocks (its columns on disk past 0 bytes) holds a few seconds of
    its IMU times and of its speed filter's steps and inputs, not the trial's; its trace is the same."""
    import sim
    from nav.replay import replay

    result = sim_result("tokyo-bay-clean", seed=1, duration_s=900.0)
    files, _ = sim.writer.write_trial_set(result, lambda k: tmp_path / f"trial-{k:03d}.mcap", 300.0)
    monkeypatch.setattr(S, "BLOCK_BYTES", 512 * 1024)
    _, whole_traces, _ = replay(tmp_path, "method1", stream=True)
    monkeypatch.setattr(S, "SPILL_BYTES", 0)
    held = {}
    finish = S._Method1.finish

    def spy(self):
        st = self.state
        for name in ("imu_t_g", "step_idx", "step_t_g", "w_k", "f_k", "v_k", "a_k", "measured_k", "kf_xs"):
            g = getattr(st, name)
            held[name] = (g._held(), len(g))
        held["window"] = round(float(st.cfg["dzupt_window_s"]) * st.imu_rate)   # a DZUPT window open: its start read
        return finish(self)

    monkeypatch.setattr(S._Method1, "finish", spy)
    _, traces, _ = replay(tmp_path, "method1", stream=True)
    window = held.pop("window")
    n_imu, n_steps = held["imu_t_g"][1], held["step_idx"][1]
    assert n_imu > 60_000 and n_steps > 6_000
    for name, (h, n) in held.items():   # seconds (the latency, a DZUPT window of IMU times), not the trial
        assert n >= n_steps - 100 and h <= (window + 1_000 if n == n_imu else 100), (name, h, n)
    a, b = whole_traces["method1"], traces["method1"]
    assert set(a.series) == set(b.series)
    for key in a.series:
        assert np.array_equal(a[key].t_ns, b[key].t_ns), key
        assert np.array_equal(a[key].values, b[key].values, equal_nan=True), key


def test_interp_sorted_by_pieces_is_np_interp_bit_for_bit():
    from nav.spill import interp_sorted

    rng = np.random.default_rng(11)
    xp = np.cumsum(rng.uniform(0.001, 0.02, 30_000)) + 1e9      # float times, as the trace builds give them
    fp = rng.normal(0.0, 1.0, (len(xp), 2))[:, 1]                # a strided column, as cf[:, 1]
    x = np.sort(np.concatenate([rng.uniform(xp[0] - 5.0, xp[-1] + 5.0, 20_000), xp[::7], [xp[0], xp[-1]]]))
    whole = np.interp(x, xp, fp)
    for rows in (10**9, 4_096, 1):
        assert np.array_equal(_bits(interp_sorted(x, xp, fp, rows=rows)), _bits(whole))
    store = Spill(0)                                             # xp and fp on disk, as the block replay's
    try:
        got = interp_sorted(x, store.put(xp), store.put(np.ascontiguousarray(fp)), rows=999)
        assert np.array_equal(_bits(got), _bits(whole))
    finally:
        store.close()


def test_decimate_by_pieces_is_the_whole_decimation():
    from nav.method2.runner import _decimate

    rng = np.random.default_rng(12)
    t = np.cumsum(rng.uniform(0.004, 0.016, 50_000))            # s, jittered 100 Hz
    bins = np.floor(t * 10.0 + 1e-9).astype(np.int64)
    whole = np.nonzero(np.r_[True, bins[1:] != bins[:-1]])[0]
    for rows in (1 << 20, 1_000, 7, 1):
        assert np.array_equal(_decimate(t, 10.0, rows=rows), whole)


def test_rate_at_by_pieces_of_queries_is_the_whole_window_mean(monkeypatch):
    from nav import dvl_mount

    rng = np.random.default_rng(13)
    t = np.cumsum(rng.integers(8_000_000, 12_000_000, 30_000)).astype(np.int64)
    w = rng.normal(0.0, 0.01, (len(t), 3))
    q = np.sort(rng.integers(int(t[0]) - 10**8, int(t[-1]) + 10**8, 5_001))
    monkeypatch.setattr(dvl_mount, "RATE_PIECE_ROWS", 10**9)
    whole = dvl_mount.rate_at(t, w, q)
    for rows in (1_000, 5_000, 1):                               # the last piece a single query
        monkeypatch.setattr(dvl_mount, "RATE_PIECE_ROWS", rows)
        assert np.array_equal(_bits(dvl_mount.rate_at(t, w, q)), _bits(whole))


def test_plane_coordinates_by_pieces_are_lla_to_ned_bit_for_bit(monkeypatch):
    from nav import evaluate as E
    from nav.earth import lla_to_ned

    rng = np.random.default_rng(14)
    n = 20_003
    lat, lon = 0.61 + rng.normal(0.0, 1e-3, n), 2.43 + rng.normal(0.0, 1e-3, n)
    h = rng.normal(0.0, 2.0, n)
    monkeypatch.setattr(E, "NED_PIECE_ROWS", 1_000)
    for height in (h, 0.5):                                      # a column, or one value (the solution's)
        assert np.array_equal(_bits(E._ned(lat, lon, height, 0.61, 2.43, 0.5)),
                              _bits(lla_to_ned(lat, lon, height, 0.61, 2.43, 0.5)))


def test_evaluate_by_pieces_onto_disk_is_the_whole_evaluation(sim_result, monkeypatch):
    """evaluate() with its truth, plane coordinates and rates read in small pieces and its series put on disk
    gives the metrics and every series of the whole computation, bit for bit."""
    from nav import dvl_mount
    from nav import evaluate as E
    from nav.earth import ned_to_lla
    from nav.replay import resolve_outage_start
    from nav.trace import Trace

    trial = sim_result("tokyo-bay-clean", seed=1, duration_s=900.0).as_trial()
    t_out = resolve_outage_start(trial, None)
    rng = np.random.default_rng(15)

    def trace():
        tr = trial.truth.between(t_out, None)
        t, n = tr.t_ns[::3] + 7_000_000, len(tr.t_ns[::3])     # between the truth's rows
        lat0, lon0 = float(tr["lat_rad"][0]), float(tr["lon_rad"][0])
        ned = E.lla_to_ned(tr["lat_rad"][::3], tr["lon_rad"][::3], 0.0, lat0, lon0, 0.0)
        lat, lon, _ = ned_to_lla(ned + np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0), lat0, lon0, 0.0)
        out = Trace("pieces")
        out.add("solution/lat_rad", t, lat, "rad")
        out.add("solution/lon_rad", t, lon, "rad")
        out.add("baseline/lat_rad", t, lat + 1e-7, "rad")
        out.add("baseline/lon_rad", t, lon - 1e-7, "rad")
        for k, col in (("heading", "yaw_rad"), ("roll", "roll_rad"), ("pitch", "pitch_rad")):
            out.add(f"solution/{k}_rad", t, np.asarray(tr[col][::3]) + rng.normal(0.0, 0.01, n), "rad")
        v = np.asarray(tr["v_n"][::3])
        out.add("solution/speed_mps", t, np.hypot(v[:, 0], v[:, 1]) + rng.normal(0.0, 0.02, n), "m/s")
        out.summary["runtime_s"] = 0.1
        return out

    a = trace()
    rng = np.random.default_rng(15)
    b = trace()
    whole = E.evaluate(a, trial, t_out)
    monkeypatch.setattr(E, "TRUTH_PIECE_ROWS", 777)
    monkeypatch.setattr(E, "NED_PIECE_ROWS", 1_000)
    monkeypatch.setattr(dvl_mount, "RATE_PIECE_ROWS", 50)
    store = Spill(0)
    try:
        part = E.evaluate(b, trial, t_out, store=store)
        assert part == whole and whole["max_roll_error_deg"] is not None
        assert _on_disk(b["error/horizontal_m"].values) and set(a.series) == set(b.series)
        for k, s in a.series.items():
            assert np.array_equal(_bits(s.t_ns), _bits(b[k].t_ns)), k
            assert np.array_equal(_bits(s.values), _bits(b[k].values)), k
    finally:
        store.close()


def test_method1_baseline_by_pieces_is_ned_to_lla_bit_for_bit():
    """Method 1's trace build: its plain track's latitude and longitude computed over pieces onto disk."""
    from nav.earth import ned_to_lla
    from nav.method1.position import _down0

    rng = np.random.default_rng(16)
    ne = np.cumsum(rng.normal(0.0, 0.5, (30_001, 2)), axis=0)
    origin = (0.61, 2.43, 0.0)
    lat, lon, _ = ned_to_lla(_down0(ne), *origin)
    store = Spill(0)
    try:
        got = map_rows(store, lambda x: np.column_stack(ned_to_lla(_down0(x), *origin)[:2]), ne, rows=4_000)
        assert _on_disk(got)
        assert np.array_equal(_bits(got[:, 0]), _bits(lat)) and np.array_equal(_bits(got[:, 1]), _bits(lon))
    finally:
        store.close()


@pytest.mark.parametrize("limit, said", [(2**18, "past 256 kB a column"), (1000, "past 1000 bytes a column"),
                                         (0, "row by row")])
def test_a_failed_write_names_the_store_s_own_limit(tmp_path, limit, said):
    blocked = tmp_path / "a-file"  # the spill folder's parent is a file: making the folder fails
    blocked.write_text("")
    store = Spill(limit_bytes=limit, folder=blocked)
    col = store.column()
    with pytest.raises(OSError) as exc:
        col.add(np.zeros((limit // 8 + 10, 1)))  # past the buffer: to disk
        col.whole()
    assert said in str(exc.value) and "TMPDIR" in str(exc.value), str(exc.value)
    with pytest.raises(OSError, match=said):
        store.put(np.zeros(max(limit, 1) // 8 + 10))
