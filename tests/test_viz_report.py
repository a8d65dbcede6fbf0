"""viz.report: the figures and report.md a person reads without a viewer."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from nav.dataset import Stream, Trial
from viz._synthetic import synthetic_run
from viz.errors import NothingToDrawError, VizError
from viz.report import MAX_POINTS, SETTLE_S, bias_figure, consistency_items, paper_kind, write_report
from viz.tables import PAPER, results_markdown

FIGURES = ["trajectory.png", "horizontal_error.png", "north_east_error.png", "heading_error.png",
           "attitude_error.png", "speed_error.png", "bias_estimates.png", "dvl_calibration.png", "consistency.png"]

#: the gyro bias the synthetic Method 2 converges to, and the start-up spike it begins with (rad/s)
BIAS = np.deg2rad(0.01)
SPIKE = np.deg2rad(5.0)


def _enrich(trial, traces, summary):
    """What nav adds beyond the synthetic shapes: a start-up spike on the gyro bias, its truth, NEES with a dimension,
    the summary figures that come in deg/s and deg/h, and a position/heading covariance."""
    tr2 = traces["method2"]
    g = tr2["bias/gyro"]
    v = np.array(g.values, dtype=float)
    v[:2] = SPIKE  # the filter's first second
    tr2.add("bias/gyro", g.t_ns, v, "rad/s", labels=("x", "y", "z"), panel="bias")
    sd = tr2["bias/gyro_sd"]
    sdv = np.array(sd.values, dtype=float)
    sdv[:2] = SPIKE
    tr2.add("bias/gyro_sd", sd.t_ns, sdv, "rad/s", labels=("x", "y", "z"), role="sd", of="bias/gyro")
    t = g.t_ns
    tr2.add("covariance/sd", t, np.column_stack([np.full(t.size, 5.0), np.full(t.size, 6.0),
                                                 np.full(t.size, np.deg2rad(0.5))]), "",
            labels=("dp_n", "dp_e", "phi_d"), role="sd")
    rng = np.random.default_rng(3)
    nees = rng.chisquare(15, t.size) * 2.0  # twice what a consistent filter gives: overconfident
    tr2.add("consistency/nees", t, nees, "", role="statistic")
    tr2.summary["nees_dof"] = 15
    summary["methods"]["method2"].update({"nees_mean": float(nees.mean()), "nees_dof": 15,
                                          "gyro_bias_z_at_outage_deg_h": 36.0, "dvl_rejected": 3})
    summary["methods"]["method1"].update({"initial_bias_deg_s": 0.01, "dzupt_updates": 4})
    truth = Stream(t_ns=t, gyro_bias_b=np.full((t.size, 3), BIAS) + np.deg2rad(0.002) * np.sin(np.outer(
        (t - t[0]) / 400e9, [1, 2, 3])), accel_bias_b=np.full((t.size, 3), 0.002))
    out = t >= summary["outage_start_ns"]
    for axis in ("roll", "pitch"):
        tr2.add(f"attitude/{axis}_error_rad", t[out], np.full(out.sum(), np.deg2rad(0.3)), "rad")
    tr2.add("dvl_mount/misalignment_yaw_rad", t, np.full(t.size, np.deg2rad(2.4)), "rad")
    tr2.add("dvl_mount/misalignment_yaw_sd_rad", t, np.full(t.size, np.deg2rad(0.1)), "rad", role="sd",
            of="dvl_mount/misalignment_yaw_rad")
    dvl_truth = Stream(t_ns=t, misalignment_yaw_rad=np.full(t.size, np.deg2rad(2.6)), scale_error=np.full(t.size, 0.002))
    streams = dict(trial.streams, truth_imu_error=truth, truth_dvl_error=dvl_truth)
    trial = Trial(streams=streams, info=dict(trial.info, scenario="tokyo-bay"), path=trial.path,
                  annotations=trial.annotations)
    for tr in traces.values():
        s = tr["solution/speed_mps"]
        tr.add("error/speed_mps", s.t_ns, np.full(s.t_ns.size, 0.05), "m/s", role="error")
        tr.add("error/dvl_speed_mps", s.t_ns[::100], np.full(s.t_ns[::100].size, 0.11), "m/s", role="error")
    return trial, traces, summary


@pytest.fixture(scope="module")
def run():
    return _enrich(*synthetic_run(duration_s=300.0, outage_at_s=60.0, seed=5))


@pytest.fixture(scope="module")
def report(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    files = write_report(*run, out, missing=["method3"])
    return files, (out / "report.md").read_text()


def _no_truth(trial):
    streams = {k: v for k, v in trial.streams.items() if not k.startswith("truth")}
    return Trial(streams=streams, info=dict(trial.info, scenario="harbour"), path=trial.path,
                 annotations=trial.annotations)


def test_report_files(run, report):
    files, md = report
    summary = run[2]
    assert [f.name for f in files] == FIGURES + ["report.md"]
    for f in files[:-1]:
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, f  # a real figure, not an empty canvas
    for fig in FIGURES:
        assert f"]({fig})" in md
    for paper in ("943", "579", "170", "0.09", "0.11"):
        assert paper in md
    for name in ("method1", "method2"):
        assert f"{summary['methods'][name]['max_horizontal_error_m']:.1f}" in md
    assert "not run" in md and "Method 3" in md
    assert "% of distance run" in md


def test_report_uses_human_names_and_one_unit_per_quantity(run, report):
    _, md = report
    rows = [line for line in md.splitlines() if line.startswith("| ") and not line.startswith("|---")]
    for key in {k for m in run[2]["methods"].values() for k in m}:
        assert f"| {key} |" not in md, key
    for line in rows:
        label = line.split("|")[1]
        assert "_" not in label, line  # a raw key name
    bias_rows = [line for line in rows if "bias" in line.split("|")[1] and "deg" in line.split("|")[1]]
    assert len(bias_rows) >= 2 and all("(deg/h)" in line for line in bias_rows), bias_rows
    assert "deg/s" not in " ".join(bias_rows)
    # Method 1's 0.01 deg/s is 36 deg/h, as Method 2's figure already is
    assert "| yaw-rate gyro bias at the outage start (deg/h) | 36.0 |" in md
    assert "| gyro z bias at the outage start (deg/h) | 36.0 |" in md
    assert "gyro biases in deg/h throughout" in md


def test_nees_paragraph_states_dimension_and_bounds(run, report):
    from scipy.stats import chi2

    _, md = report
    items = [it for it in consistency_items(run[1]) if it["name"] == "consistency/nees"]
    assert len(items) == 1 and items[0]["dof"] == 15
    n = items[0]["count"]
    lo, hi = chi2.ppf(0.025, 15 * n) / n, chi2.ppf(0.975, 15 * n) / n
    row = next(line for line in md.splitlines() if "NEES, all error states" in line and line.startswith("| Method 2"))
    assert f"| 15 | {n} |" in row and f"{lo:.3g} to {hi:.3g}" in row, row
    assert "above: overconfident" in row  # twice the dimension
    assert "dimension" in md and "chi2(97.5 %, N x dim) / N" in md and "pessimistic" in md


def test_bias_truth_overlay_and_limits_not_set_by_the_spike(run):
    import matplotlib.pyplot as plt

    trial, traces, summary = run
    t0 = summary["outage_start_ns"]
    fig, info = bias_figure(trial, traces, t0)
    try:
        assert info["truth"]
        key = ("gyro bias", "z", "method2")
        ax = info["axes"][key]
        labels = [line.get_label() for line in ax.get_lines()]
        assert "truth (the simulator's bias)" in labels
        lo, hi = ax.get_ylim()
        scale = 180 / math.pi * 3600  # deg/h
        assert hi < SPIKE * scale / 10, (lo, hi)  # the first second's spike does not set the axis
        # the estimate and its band after the first minute are inside the axis and fill a good part of it
        g = traces["method2"]["bias/gyro"]
        sd = traces["method2"]["bias/gyro_sd"]
        late = g.t_ns >= g.t_ns[0] + int(SETTLE_S * 1e9)
        band_lo = (g.values[late, 2] - 3 * sd.values[late, 2]) * scale
        band_hi = (g.values[late, 2] + 3 * sd.values[late, 2]) * scale
        assert lo <= band_lo.min() and band_hi.max() <= hi
        assert (band_hi.max() - band_lo.min()) > 0.5 * (hi - lo)
    finally:
        plt.close(fig)
    fig, info = bias_figure(_no_truth(trial), traces, t0)
    try:
        assert not info["truth"]
        for ax in info["axes"].values():
            assert "truth (the simulator's bias)" not in [line.get_label() for line in ax.get_lines()]
        assert "no bias truth in this trial" in fig.get_suptitle()
    finally:
        plt.close(fig)


def test_report_without_truth_says_so(run, tmp_path):
    trial, traces, summary = run
    files = write_report(_no_truth(trial), traces, dict(summary, reference="RTK GNSS"), tmp_path / "nt", figures=False)
    assert [f.name for f in files] == ["report.md"]  # the figures without truth: test_bias_truth_overlay_...
    md = files[0].read_text()
    assert "Truth: this trial has none" in md and "no truth is drawn" in md
    assert "not the paper's kind" in md and "not drawn on the figures" in md
    assert not paper_kind(_no_truth(trial)) and paper_kind(trial)


def test_decimation_keeps_a_spike_in_a_long_series():
    """A day at 10 Hz: the figure gets at most MAX_POINTS points, and the one-sample spike is still in its band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from viz.report import _line

    n = 864_000
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    y = np.random.default_rng(1).normal(0.0, 1.0, n)
    y[612_345] = 50.0
    fig, ax = plt.subplots()
    try:
        assert _line(ax, t_ns, y, t_ns[0], "#1f77b4", "error")
        (line,) = ax.get_lines()
        assert line.get_xdata().size <= MAX_POINTS
        band = ax.collections[0].get_paths()[0].vertices[:, 1]
        assert band.max() == pytest.approx(50.0)
        assert abs(line.get_ydata()).max() < 50.0  # the mean alone would have hidden it
    finally:
        plt.close(fig)


def test_results_table_columns_and_rows(run):
    md = results_markdown(run[2])
    header = next(line for line in md.splitlines() if line.startswith("| | "))
    assert header == "| | Method 1 | Method 2 |"
    row = next(line for line in md.splitlines() if line.startswith("| paper, 1 h in Tokyo Bay (m)"))
    assert row == f"| paper, 1 h in Tokyo Bay (m) | {PAPER['method1_max_horizontal_error_m']:.0f} | " \
                  f"{PAPER['method2_max_horizontal_error_m']:.0f} |"
    assert "No method was run." in results_markdown({"methods": {}})


def test_other_figures_carry_their_units():
    """Each method's own figures read with units and human names, not the key's bare suffix ("deg h", "deg s")."""
    from viz.tables import metric_label

    summary = {"outage_s": 60.0, "reference": "truth", "methods": {"method2": {
        "gyro_bias_z_at_outage_deg_h": 186.7, "initial_bias_deg_s": 0.05, "propagation_hz": 2.0,
        "temperature_max_change_c": 0.6, "speed_error_max_mps": 0.17, "dvl_rejected": 31, "outage_s": 60.0,
        "some_new_figure_m": 1.5}}}
    md = results_markdown(summary)
    for line in ("| gyro z bias at the outage start (deg/h) | 186.7 |",
                 "| yaw-rate gyro bias at the outage start (deg/h) | 180.0 |",
                 "| filter propagation rate (Hz) | 2 |", "| largest IMU temperature change (°C) (paper: about 1 °C) | 0.6 |",
                 "| max speed error (m/s) | 0.17 |", "| DVL updates rejected | 31 |", "| some new figure (m) | 1.5 |"):
        assert line in md, line
    assert metric_label("slip") == "slip" and metric_label("nees_dof") == "nees dof"


def test_report_refuses_bad_places_and_empty_runs(run, tmp_path):
    trial, traces, summary = run
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(VizError):
        write_report(trial, traces, summary, blocker)
    with pytest.raises(NothingToDrawError):
        write_report(Trial(streams={}), {}, {}, tmp_path / "empty")


def test_bias_table_rows_are_sectioned(report):
    _, md = report
    assert re.search(r"\| State at the outage \| \|", md)
    assert "## Each method's own figures" in md


def test_window_means_take_the_bounds_of_their_epoch_count():
    from scipy.stats import chi2

    from viz.report import window_means

    rng = np.random.default_rng(11)
    t_ns = np.arange(3000, dtype=np.int64) * 1_000_000_000  # 1 Hz, 100 windows of 30 s
    nis = rng.chisquare(2, t_ns.size)
    w = window_means(t_ns, nis, 2, 30.0)
    assert w["mean"].size == 100 and set(w["count"]) == {30}
    assert w["lo"][0] == pytest.approx(chi2.ppf(0.025, 60) / 30) and w["hi"][0] == pytest.approx(chi2.ppf(0.975, 60) / 30)
    assert w["outside"] <= 12  # about 5 of 100 for a consistent filter
    assert window_means(t_ns, 3.0 * nis, 2, 30.0)["outside"] >= 95  # overconfident: nearly every window above


def test_speed_figure_takes_the_speed_filter_error_where_the_position_took_the_dvl():
    """Method 1 with ``velocity_model`` "dvl": the solution's speed is the DVL's, so the figure adds the speed
    filter's own error, against the reference speed the solution's speed and error imply."""
    from nav.trace import Trace
    from viz.report import speed_filter_error

    t = np.arange(0, 600) * 100_000_000
    ref = 4.5 + 0.3 * np.sin(t * 1e-11)
    tr = Trace("method1")
    tr.add("solution/speed_mps", t, ref + 0.1, "m/s")
    tr.add("error/speed_mps", t[50:], np.full(t.size - 50, 0.1), "m/s", role="error")
    tr.add("speed_kf/speed_mps", t[::10], ref[::10] - 0.02, "m/s")
    assert speed_filter_error(tr) is None                     # no velocity model said: the solution's is the filter's
    tr.summary["velocity_model"] = "kf"
    assert speed_filter_error(tr) is None
    tr.summary["velocity_model"] = "dvl"
    kt, err = speed_filter_error(tr)
    np.testing.assert_array_equal(kt, t[::10][5:])           # within the error's epochs (the outage)
    np.testing.assert_allclose(err, -0.02, atol=1e-6)


def test_turn_numbers_that_would_overlap_are_left_out(tmp_path):
    """Nine turns in the first hour of a day: one number in their place (each shown readable), every shading kept;
    the same turns over their own hour: every number."""
    from viz import report as R

    t0 = 0
    spans = [(int((300 + 400 * k) * 1e9), int((360 + 400 * k) * 1e9)) for k in range(9)]
    for hours, shown in ((24, None), (1, 9)):
        fig, (ax,) = R._figure()
        ax.plot([0, hours * 3600 / R._TIME_UNIT[0] * 1e9], [0, 1])
        R._mark_turns(ax, spans, t0)
        written = []
        R._save(fig, tmp_path, f"turns{hours}.png", written)
        numbers = [t for t in ax.texts if t.get_gid() == R.TURN_NUMBER]
        assert len(ax.patches) == 9  # every turn shaded
        if shown is None:
            assert 1 <= len(numbers) < 9 and numbers[0].get_text() == "1"
        else:
            assert len(numbers) == shown
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        renderer = FigureCanvasAgg(fig).get_renderer()
        boxes = sorted((t.get_window_extent(renderer) for t in numbers), key=lambda b: b.x0)
        assert all(b.x0 >= a.x1 for a, b in zip(boxes, boxes[1:]))  # none overlapping


def test_distance_run_by_pieces_and_at_its_rows_is_the_whole_sum(run, monkeypatch):
    """distance_run summed a few rows at a time gives the whole running sum, bit for bit; kept only at the rows
    around some times it interpolates there as the whole does, and its last row is the whole distance."""
    from viz import report as R

    trial, traces, summary = run
    t0 = summary["outage_start_ns"]
    t, d = R.distance_run(trial, t0)
    assert d[-1] > 100.0 and np.all(np.diff(d) >= 0)
    q = np.sort(np.random.default_rng(4).integers(int(t[0]), int(t[-1]), 500))
    for rows in (7, 1_000):
        monkeypatch.setattr(R, "DISTANCE_PIECE_ROWS", rows)
        tp, dp = R.distance_run(trial, t0)
        assert np.array_equal(tp, t) and np.array_equal(dp.view(np.uint8), d.view(np.uint8))
        ta, da = R.distance_run(trial, t0, at=[q])
        assert len(ta) < len(t) and da[-1] == d[-1]
        assert np.array_equal(np.interp(q.astype(float), ta.astype(float), da), np.interp(q.astype(float), t.astype(float), d))
