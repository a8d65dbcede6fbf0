"""viz draws a series by the role it declares (nav.trace), never by its name."""

from __future__ import annotations

import numpy as np
import pytest

from nav.dataset import Stream, Trial
from nav.trace import Trace
from viz.recording import plan_recording, write_rrd
from tests.test_viz_recording import read_rrd, static_value, temporal

T0 = 1_750_000_000_000_000_000


def _trace(names: dict[str, str]) -> Trace:
    n = 40
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000_000
    tr = Trace("method2")
    tr.add(names["x"], t, np.full(n, 2.0), "m/s")
    tr.add(names["x_sd"], t, np.full(n, 0.1), "m/s", role="sd", of=names["x"])
    tr.add(names["ref"], t, np.full(n, 2.05), "m/s", role="truth", of=names["x"])
    tr.add(names["b"], t, np.full(n, 1e-4), "rad/s", panel="bias")
    tr.add(names["rate"], t, np.full(n, 1e-2), "rad/s")
    tr.add(names["nis"], t, np.linspace(0, 12, n), "", role="statistic", bounds=(0.05, 7.38))
    tr.add(names["bad"], t[-2:], np.array([11.0, 12.0]), "", role="marker", of=names["nis"])
    return tr


PLAIN = {"x": "speed/v_mps", "x_sd": "speed/v_sd_mps", "ref": "speed/truth_mps", "b": "rate/bias_rad_s",
         "rate": "rate/yaw_rad_s", "nis": "dvl/nis", "bad": "dvl/rejected"}
ODD = {"x": "a/p_mps", "x_sd": "a/q_mps", "ref": "a/r_mps", "b": "c/s_rad_s", "rate": "c/t_rad_s",
       "nis": "e/u", "bad": "e/w"}


def _shape(trace: Trace):
    trial = Trial(streams={"gnss_fix": Stream(t_ns=trace[next(iter(trace.series))].t_ns, lat_rad=np.full(40, 0.62),
                                              lon_rad=np.full(40, 2.44))})
    plan = plan_recording(trial, {"method2": trace}, {})
    groups = plan.method_groups["method2"]
    return [[len(paths) for _, paths in plots] for _, plots in groups], plan


def test_renaming_every_series_changes_no_plot(tmp_path):
    a, _ = _shape(_trace(PLAIN))
    b, _ = _shape(_trace(ODD))
    assert a == b == [[2], [1, 1], [3]]   # estimate + truth; bias apart from the rate; NIS + bounds + marker
    write_rrd(Trial(streams={}), {"method2": _trace(ODD)}, {}, tmp_path / "odd.rrd", max_rate_hz=None)
    ents, _ = read_rrd(tmp_path / "odd.rrd")
    _, v = temporal(ents, "/method2/a/p_mps", "Scalars:scalars")           # the sd is a band about its estimate
    np.testing.assert_allclose(v[0], [2.0, 2.3, 1.7])
    assert "/method2/a/q_mps" not in ents
    _, v = temporal(ents, "/method2/a/r_mps", "Scalars:scalars")           # the truth is a line of its own
    np.testing.assert_allclose(v[:, 0], 2.05)
    t, v = temporal(ents, "/method2/e/w", "Scalars:scalars")               # markers are points
    assert static_value(ents, "/method2/e/w", "SeriesPoints:markers") is not None and len(t) == 2
    assert static_value(ents, "/method2/e/u", "SeriesPoints:markers") is not None   # a statistic: points
    _, v = temporal(ents, "/method2/e/u/bounds", "Scalars:scalars")        # with its bounds
    np.testing.assert_allclose(v[0], [0.05, 7.38])


def test_a_series_without_a_role_is_a_plain_estimate_whatever_its_name(tmp_path):
    n = 30
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000_000
    tr = Trace("method2")
    tr.add("speed/v_mps", t, np.full(n, 2.0), "m/s")
    tr.add("speed/v_sd_mps", t, np.full(n, 0.1), "m/s")   # named like an sd, says nothing: a line
    tr.add("dvl/rejected", t, np.full(n, 3.0), "")         # named like a marker: a line
    write_rrd(Trial(streams={}), {"method2": tr}, {}, tmp_path / "plain.rrd", max_rate_hz=None)
    ents, _ = read_rrd(tmp_path / "plain.rrd")
    _, v = temporal(ents, "/method2/speed/v_mps", "Scalars:scalars")
    assert v.shape[1] == 1
    assert static_value(ents, "/method2/speed/v_sd_mps", "SeriesLines:names") is not None
    assert static_value(ents, "/method2/dvl/rejected", "SeriesLines:names") is not None


def test_roles_are_checked_where_they_are_declared():
    t = np.arange(3, dtype=np.int64)
    tr = Trace("m")
    with pytest.raises(ValueError, match="role"):
        tr.add("a", t, np.zeros(3), role="band")
    with pytest.raises(ValueError, match="belongs to no other"):
        tr.add("a", t, np.zeros(3), role="statistic", of="b")
    with pytest.raises(ValueError, match="one series per column"):
        tr.add("a", t, np.zeros(3), role="sd", of=("b", "c"))
    with pytest.raises(ValueError, match="bounds"):
        tr.add("a", t, np.zeros(3), bounds=(0, 1))
    tr.add("x", t, np.zeros(3))
    s = tr.declare("x", "statistic", bounds=(0.1, 5))
    assert s.role == "statistic" and s.bounds == (0.1, 5.0) and tr["x"] is s
