"""viz.recording: the .rrd read back with rerun's RrdReader and checked against the traces."""

from __future__ import annotations

import shutil
import subprocess
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest

from nav.dataset import Stream, Trial
from nav.trace import Trace
from viz import layout as L
from viz._synthetic import synthetic_run
from viz.errors import NothingToDrawError, VizError
from viz.recording import stride_for, write_rrd


def read_rrd(path):
    """entity path -> {"static": [RecordBatch], "temporal": [RecordBatch]}, plus the blueprint paths."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    out: dict[str, dict[str, list]] = defaultdict(lambda: {"static": [], "temporal": []})
    for chunk in reader.store().stream():
        out[chunk.entity_path]["static" if chunk.is_static else "temporal"].append(chunk.to_record_batch())
    blueprint = [c.entity_path for c in reader.stream(store=reader.blueprints()[0])] if reader.blueprints() else []
    return out, blueprint


def temporal(entities, path, component):
    """(t_ns int64, values (N, K)) of one component of an entity, sorted by sensor time."""
    batches = entities[path]["temporal"]
    assert batches, f"{path} has no temporal data"
    t = np.concatenate([b.column(L.TIMELINE).cast(pa.int64()).to_numpy() for b in batches])
    lists = pa.concat_arrays([b.column(component).combine_chunks() if hasattr(b.column(component), "combine_chunks")
                              else b.column(component) for b in batches])
    flat = lists.flatten()
    if pa.types.is_fixed_size_list(flat.type) or pa.types.is_list(flat.type):
        flat = flat.flatten()
    v = flat.to_numpy(zero_copy_only=False)
    v = v.reshape(len(t), -1)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def static_value(entities, path, component):
    for b in entities[path]["static"]:
        if component in b.schema.names:
            return b.column(component).to_pylist()[0]
    raise KeyError(f"{path}:{component}")


@pytest.fixture(scope="module")
def run():
    return synthetic_run(duration_s=600.0, outage_at_s=120.0, seed=3)


@pytest.fixture(scope="module")
def rrd(run, tmp_path_factory):
    trial, traces, summary = run
    path = tmp_path_factory.mktemp("rrd") / "trial.rrd"
    write_rrd(trial, traces, summary, path, outage_start_ns=summary["outage_start_ns"])
    return path


@pytest.fixture(scope="module")
def entities(rrd):
    return read_rrd(rrd)


def test_rerun_rrd_verify_passes(rrd):
    exe = shutil.which("rerun")
    if exe is None:
        pytest.fail("the rerun CLI (rerun-sdk) is not on PATH")
    done = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "verified without error" in (done.stdout + done.stderr)


def test_entity_layout(entities, run):
    ents, blueprint = entities
    expected = {
        "/map/reference/track", "/map/reference/position", "/map/gnss_leg", "/map/outage_start",
        "/map/method1/track", "/map/method1/position", "/map/method2/track", "/map/method2/position",
        "/world", "/world/vessel", "/world/vessel/hull", "/world/vessel/axes", "/world/vessel/dvl",
        "/world/vessel/imu", "/world/vessel/gnss",
        "/errors/horizontal/method1", "/errors/horizontal/method2", "/errors/north/method1", "/errors/east/method2",
        "/errors/heading/method1", "/attitude/heading/gyrocompass", "/attitude/heading/method1",
        "/attitude/roll/fog", "/attitude/roll/method2", "/attitude/pitch/fog", "/attitude/pitch/method2",
        "/speed/gnss", "/speed/dvl_raw", "/speed/method1", "/speed/method2",
        "/method1/direction_kf/bias", "/method1/dzupt/bias", "/method1/slip/angle",
        "/method1/speed_kf/state/vx", "/method1/speed_kf/innovation",
        "/method2/bias/gyro/x", "/method2/covariance/diag", "/method2/dvl/innovation", "/method2/dvl/nis",
        "/method2/dvl/rejected", "/method2/consistency/nees",
        "/events/trial", "/events/method1", "/events/method2", "/summary",
    }
    missing = expected - set(ents)
    assert not missing, sorted(missing)
    # sd siblings are bounds, not series of their own
    assert "/method1/direction_kf/bias_sd" not in ents and "/method2/bias/gyro_sd" not in ents
    # the blueprint travels in the file
    assert "/viewport" in blueprint and sum(p.startswith("/view/") for p in blueprint) >= 10


def test_series_rows_times_and_values_match_the_trace(entities, run):
    ents, _ = entities
    _, traces, _ = run
    s = traces["method1"]["error/horizontal_m"]
    k = stride_for(s.t_ns, 10.0)
    assert k == 10  # 100 Hz trace, 10 Hz plots
    t, v = temporal(ents, "/errors/horizontal/method1", "Scalars:scalars")
    assert len(t) == len(s.t_ns[::k])
    np.testing.assert_array_equal(t, s.t_ns[::k])
    np.testing.assert_allclose(v[:, 0], s.values[::k], rtol=0, atol=1e-12)
    # angles stored in rad are shown in degrees
    h = traces["method2"]["error/heading_rad"]
    _, vh = temporal(ents, "/errors/heading/method2", "Scalars:scalars")
    np.testing.assert_allclose(vh[:, 0], np.rad2deg(h.values[::k]), rtol=1e-12)
    # 1 Hz series are sent whole
    nis = traces["method2"]["dvl/nis"]
    t, v = temporal(ents, "/method2/dvl/nis", "Scalars:scalars")
    np.testing.assert_array_equal(t, nis.t_ns)
    np.testing.assert_allclose(v[:, 0], nis.values)
    names = static_value(ents, "/errors/horizontal/method1", "SeriesLines:names")
    assert names == ["Method 1"]


def test_state_with_sd_gets_three_sd_bounds(entities, run):
    ents, _ = entities
    tr = run[1]["method2"]
    t, v = temporal(ents, "/method2/bias/gyro/y", "Scalars:scalars")
    x = np.rad2deg(tr["bias/gyro"].values[:, 1])
    sd = np.rad2deg(tr["bias/gyro_sd"].values[:, 1])
    assert v.shape == (len(x), 3)
    np.testing.assert_allclose(v[:, 0], x)
    np.testing.assert_allclose(v[:, 1], x + 3 * sd)
    np.testing.assert_allclose(v[:, 2], x - 3 * sd)
    names = static_value(ents, "/method2/bias/gyro/y", "SeriesLines:names")
    assert names[1:] == ["y +3 sd", "y -3 sd"] and "deg/s" in names[0]


def test_rejected_epochs_are_markers_on_the_nis(entities, run):
    ents, _ = entities
    tr = run[1]["method2"]
    rejected = tr["dvl/rejected"].values
    t, v = temporal(ents, "/method2/dvl/rejected", "Scalars:scalars")
    np.testing.assert_array_equal(t, tr["dvl/rejected"].t_ns[rejected])
    np.testing.assert_allclose(v[:, 0], tr["dvl/nis"].values[rejected])
    assert static_value(ents, "/method2/dvl/rejected", "SeriesPoints:markers") is not None


def test_attitude_quaternion_is_reordered_to_xyzw(entities, run):
    ents, _ = entities
    trial = run[0]
    t, q = temporal(ents, "/world/vessel", "Transform3D:quaternion")
    truth = trial.truth
    k = stride_for(truth.t_ns, 10.0)
    np.testing.assert_array_equal(t, truth.t_ns[::k])
    w, x, y, z = truth["q_nb_wxyz"][::k].T
    np.testing.assert_allclose(q, np.column_stack([x, y, z, w]), atol=1e-6)  # stored as float32


def test_mounting_frames_are_static_transforms(entities, run):
    ents, _ = entities
    trial = run[0]
    lever = trial.mounting["dvl"]["lever_arm_m"]
    assert not ents["/world/vessel/dvl"]["temporal"]
    np.testing.assert_allclose(np.ravel(static_value(ents, "/world/vessel/dvl", "Transform3D:translation")), lever)
    m = np.asarray(static_value(ents, "/world/vessel/dvl", "Transform3D:mat3x3")).reshape(3, 3)
    yaw = np.deg2rad(2.6)  # column-major in Rerun: the first column is the device x axis in b
    np.testing.assert_allclose(m[0], [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-6)


def test_event_log(entities, run):
    ents, _ = entities
    traces = run[1]
    t, _ = temporal(ents, "/events/method2", "TextLog:level")
    assert len(t) == len(traces["method2"].events)
    levels = [x for b in ents["/events/method2"]["temporal"] for x in b.column("TextLog:level").to_pylist()]
    assert "WARN" in [lv[0] for lv in levels]
    texts = [x[0] for b in ents["/events/trial"]["temporal"] for x in b.column("TextLog:text").to_pylist()]
    assert any(s.startswith("outage-start") for s in texts)
    assert any(s.startswith("bottom-lock-lost") for s in texts)  # from the DVL's lock flag


def test_map_tracks_in_degrees(entities, run):
    ents, _ = entities
    trial, traces, _ = run
    line = static_value(ents, "/map/method1/track", "GeoLineStrings:line_strings")
    lat = traces["method1"]["solution/lat_rad"].values
    assert line[0][0][0] == pytest.approx(np.rad2deg(lat[0]), abs=1e-12)  # first line, first point, lat
    lat0, lon0 = static_value(ents, "/map/outage_start", "GeoPoints:positions")[0]
    assert 35.0 < lat0 < 36.0 and 139.0 < lon0 < 141.0


def test_method1_style_sd_table_and_units_from_names(tmp_path):
    """nav's Method 1 names its units (``bias_rad_s``) and keeps sds in one ``<group>/sd`` table (role sd, of each column)."""
    t = 1_750_000_000_000_000_000 + np.arange(50, dtype=np.int64) * 200_000_000
    tr = Trace("method1")
    tr.add("direction_kf/direction_rad", t, np.full(50, 0.5), "rad")
    tr.add("direction_kf/yaw_rate_rad_s", t, np.full(50, 0.01), "rad/s")
    tr.add("direction_kf/sd", t, np.tile([0.01, 0.001], (50, 1)), "", ("direction_rad", "yaw_rate_rad_s"),
           role="sd", of=("direction_kf/direction_rad", "direction_kf/yaw_rate_rad_s"))
    tr.add("speed_kf/state", t, np.tile([4.0, 0.1, 0.0, 0.0], (50, 1)), "", ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))
    tr.add("speed_kf/sd", t, np.tile([0.05, 0.05, 0.01, 0.01], (50, 1)), "", ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2"),
           role="sd", of="speed_kf/state")
    t_dz = t[0] + np.arange(5, dtype=np.int64) * 60_000_000_000  # a DZUPT window a minute
    tr.add("dzupt/bias_rad_s", t_dz, np.full(5, 1e-4), "rad/s")
    tr.add("dzupt/window_start_ns", t_dz, (t_dz - 60_000_000_000).astype(float), "ns")
    trial = Trial(streams={"gnss_fix": Stream(t_ns=t, lat_rad=np.full(50, 0.62), lon_rad=np.full(50, 2.44))})
    path = tmp_path / "m1.rrd"
    write_rrd(trial, {"method1": tr}, {"methods": {"method1": {"max_horizontal_error_m": 1.0}}}, path,
              max_rate_hz=None)
    ents, _ = read_rrd(path)
    _, v = temporal(ents, "/method1/direction_kf/direction_rad", "Scalars:scalars")
    np.testing.assert_allclose(v[0], np.rad2deg([0.5, 0.5 + 0.03, 0.5 - 0.03]))
    assert static_value(ents, "/method1/direction_kf/yaw_rate_rad_s", "SeriesLines:names")[0] == "yaw rate (deg/s)"
    _, v = temporal(ents, "/method1/speed_kf/state/vx_mps", "Scalars:scalars")
    np.testing.assert_allclose(v[0], [4.0, 4.15, 3.85])
    assert "/method1/direction_kf/sd" not in ents and "/method1/speed_kf/sd" not in ents
    assert "/method1/dzupt/window_start_ns" not in ents  # times are not values
    t_b, v_b = temporal(ents, "/method1/dzupt/bias_rad_s/epochs", "Scalars:scalars")  # sparse: a marker each
    assert len(t_b) == 5 and v_b[0, 0] == pytest.approx(np.rad2deg(1e-4))


def test_bad_input_is_one_clear_error(tmp_path, run):
    trial, traces, summary = run
    with pytest.raises(VizError, match="does not exist"):
        write_rrd(trial, traces, summary, tmp_path / "no" / "such" / "x.rrd")
    with pytest.raises(NothingToDrawError):
        write_rrd(Trial(streams={}), {}, {}, tmp_path / "empty.rrd")
    with pytest.raises(ValueError):
        write_rrd(trial, traces, summary, tmp_path / "x.rrd", max_rate_hz=0)
    assert not (tmp_path / "empty.rrd").exists() and not (tmp_path / "x.rrd").exists()


def test_a_folder_or_a_failed_write_leaves_no_partial_file(tmp_path, run, monkeypatch):
    """--rrd naming a folder left a 10 MB 'x.partial' and said 'x.partial: Is a directory'."""
    from viz import recording

    trial, traces, summary = run
    folder = tmp_path / "out"
    folder.mkdir()
    with pytest.raises(VizError, match=r"is a folder; give the recording's file name"):
        write_rrd(trial, traces, summary, folder)

    def no_space(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recording.os, "replace", no_space)
    with pytest.raises(VizError, match="x.rrd: No space left on device"):
        write_rrd(trial, traces, summary, tmp_path / "x.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_quaternion_helper():
    q = np.array([[0.9, 0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(L.q_wxyz_to_xyzw(q), [[0.1, 0.2, 0.3, 0.9], [0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(L.q_wxyz_to_xyzw([1.0, 0, 0, 0]), [0, 0, 0, 1.0])
    with pytest.raises(ValueError):
        L.q_wxyz_to_xyzw([1.0, 0.0, 0.0])
    # yaw of 90 deg: q_nb = (cos 45, 0, 0, sin 45)
    np.testing.assert_allclose(L.euler_to_q_nb_wxyz(0.0, 0.0, np.pi / 2)[0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])


def test_method2_style_conventions(tmp_path):
    """An sd of a K-column state (role sd), a wide covariance sd table split by state, rejections as NIS markers."""
    n = 40
    t = 1_750_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000_000
    tr = Trace("method2")
    tr.add("bias/gyro_rad_s", t, np.full((n, 3), 1e-4), "rad/s", ("x", "y", "z"))
    tr.add("bias/gyro_sd_rad_s", t, np.full((n, 3), 1e-5), "rad/s", ("x", "y", "z"), role="sd", of="bias/gyro_rad_s")
    labels = ("phi_n", "phi_e", "phi_d", "dv_n", "dv_e", "dv_d", "dp_n", "dp_e", "dp_d")
    tr.add("covariance/sd", t, np.tile(np.arange(1.0, 10.0), (n, 1)), "", labels, role="sd")
    tr.add("dvl/nis", t, np.linspace(0, 30, n), "", role="statistic")
    tr.add("dvl/rejected", t[-3:], np.linspace(0, 30, n)[-3:], "", role="marker", of="dvl/nis")
    tr.add("error/horizontal_m", t, np.linspace(0, 10, n), "m", role="error")
    tr.add("error/dvl_speed_mps", t, np.full(n, 0.1), "m/s", role="error")
    trial = Trial(streams={"gnss_fix": Stream(t_ns=t, lat_rad=np.full(n, 0.62), lon_rad=np.full(n, 2.44))})
    path = tmp_path / "m2.rrd"
    write_rrd(trial, {"method2": tr}, {}, path)
    ents, _ = read_rrd(path)
    _, v = temporal(ents, "/method2/bias/gyro_rad_s/z", "Scalars:scalars")
    np.testing.assert_allclose(v[0], np.rad2deg([1e-4, 1e-4 + 3e-5, 1e-4 - 3e-5]))
    assert "/method2/bias/gyro_sd_rad_s" not in ents
    for state, cols in (("phi", [1, 2, 3]), ("dv", [4, 5, 6]), ("dp", [7, 8, 9])):
        _, v = temporal(ents, f"/method2/covariance/sd/{state}", "Scalars:scalars")
        np.testing.assert_allclose(v[0], cols)
    t_r, v_r = temporal(ents, "/method2/dvl/rejected", "Scalars:scalars")
    np.testing.assert_array_equal(t_r, t[-3:])
    assert static_value(ents, "/method2/dvl/rejected", "SeriesPoints:markers") is not None
    _, v = temporal(ents, "/errors/speed/dvl_alone", "Scalars:scalars")
    assert v[0, 0] == pytest.approx(0.1)
    assert "/errors/horizontal/method2" in ents and "/summary" not in ents  # no metrics, no results table


def test_dzupt_updates_sit_on_the_bias_they_update():
    """Method 1: the yaw-rate bias the heading integration uses, with a marker at each DZUPT window."""
    from viz.recording import plan_recording

    t = 1_750_000_000_000_000_000 + np.arange(600, dtype=np.int64) * 100_000_000
    t_dz = t[0] + np.arange(1, 6, dtype=np.int64) * 10_000_000_000
    tr = Trace("method1")
    tr.add("heading/bias_rad_s", t, np.full(600, 1e-3), "rad/s", panel="bias")
    tr.add("heading/yaw_rate_rad_s", t, np.zeros(600), "rad/s")
    tr.add("dzupt/bias_rad_s", t_dz, np.full(5, 1e-3), "rad/s", of="heading/bias_rad_s", panel="bias")
    trial = Trial(streams={"gnss_fix": Stream(t_ns=t, lat_rad=np.full(600, 0.62), lon_rad=np.full(600, 2.44))})
    plan = plan_recording(trial, {"method1": tr}, {})
    plots = dict(plan.method_groups["method1"])["heading"]
    titles = {title: paths for title, paths in plots}
    assert titles["heading bias (deg/s) with each DZUPT update"] == ["/method1/heading/bias_rad_s",
                                                                      "/method1/dzupt/bias_rad_s/epochs"]
    assert titles["heading (deg/s)"] == ["/method1/heading/yaw_rate_rad_s"]  # the rate on its own axis


def test_table_columns_by_pieces_are_the_whole_table_scaled(monkeypatch):
    """A recording's K-column series read a group of columns and a piece of rows at a time: the values of the
    whole table times its units' scales, bit for bit (what the plan sent before)."""
    import numpy as np

    from viz import recording as R

    rng = np.random.default_rng(21)
    table = rng.normal(size=(5_003, 7))
    scale = np.array([1.0, 57.29577951308232, 1e3, 1.0, 0.5, 3.6, 180.0 / np.pi])
    whole = table * scale
    for rows in (7, 1_000, 1 << 16):
        monkeypatch.setattr(R, "TABLE_PIECE_ROWS", rows)
        for cols in ([0], [1, 2, 3], [6, 4]):
            got = R._table_columns(table, cols, scale)
            assert np.array_equal(got.view(np.uint8), np.ascontiguousarray(whole[:, cols]).view(np.uint8))
