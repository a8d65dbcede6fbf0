"""viz.recording on long trials: a series over the point budget is sent as its min/max envelope, short ones whole."""

from __future__ import annotations

import numpy as np

from nav.dataset import Stream, Trial
from nav.trace import Trace
from tests.test_viz_recording import read_rrd, static_value, temporal
from viz import recording
from viz.recording import write_rrd

T0 = 1_750_000_000_000_000_000


def test_long_series_keeps_a_spike_short_series_full(tmp_path):
    rng = np.random.default_rng(19)
    n_long = 6 * 3600 * 10                         # 6 h at 10 Hz: 216,000 samples, over the budget
    t_long = T0 + np.arange(n_long, dtype=np.int64) * 100_000_000
    y = 0.01 * rng.standard_normal(n_long)
    spike = 152_345
    y[spike] = 5.0                                 # one sample: a thinning every 10th would most likely miss it
    n_short = 3600 * 10                            # 1 h at 10 Hz: under the budget
    t_short = T0 + np.arange(n_short, dtype=np.int64) * 100_000_000
    y_short = rng.standard_normal(n_short)
    tr = Trace("method1")
    tr.add("demo/long_m", t_long, y, "m")
    tr.add("demo/short_m", t_short, y_short, "m")
    nis = rng.chisquare(2, n_long)
    nis[spike] = 400.0
    tr.add("demo/nis", t_long, nis, "", role="statistic")            # points: enveloped as points
    trial = Trial(streams={"gnss_fix": Stream(t_ns=t_long[::10000], lat_rad=np.full(22, 0.62), lon_rad=np.full(22, 2.44))})
    path = tmp_path / "long.rrd"
    size = write_rrd(trial, {"method1": tr}, {"methods": {"method1": {"max_horizontal_error_m": 1.0}}}, path)
    assert size == path.stat().st_size
    ents, _ = read_rrd(path)

    t, v = temporal(ents, "/method1/demo/long_m", "Scalars:scalars")
    assert len(t) <= recording.ENVELOPE_BINS and v.shape[1] == 3     # mean, min, max
    names = static_value(ents, "/method1/demo/long_m", "SeriesLines:names")
    assert names[1].endswith(" min") and names[2].endswith(" max")
    i = int(np.argmax(v[:, 2]))
    assert v[i, 2] == 5.0                                           # the spike is the maximum of its bin
    assert abs(int(t[i]) - int(t_long[spike])) <= (t_long[-1] - t_long[0]) / recording.ENVELOPE_BINS  # in the bin of its time
    assert np.all(v[:, 1] <= v[:, 0]) and np.all(v[:, 0] <= v[:, 2])
    assert np.max(v[np.arange(len(v)) != i, 2]) < 0.1                # nowhere else

    t_p, v_p = temporal(ents, "/method1/demo/nis", "Scalars:scalars")
    assert len(t_p) <= recording.ENVELOPE_BINS and v_p.shape[1] == 3 and v_p[:, 2].max() == 400.0
    assert len(static_value(ents, "/method1/demo/nis", "SeriesPoints:names")) == 3

    t_s, v_s = temporal(ents, "/method1/demo/short_m", "Scalars:scalars")
    np.testing.assert_array_equal(t_s, t_short)                     # every sample, as it was
    np.testing.assert_array_equal(v_s[:, 0], y_short)
    assert len(static_value(ents, "/method1/demo/short_m", "SeriesLines:names")) == 1   # no envelope lines
