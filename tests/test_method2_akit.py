"""Method 2 on real data: A-KIT AUV sections (../shared/data/akit), 200 s aligned on the reference, 200 s outage.

The import mapping (docs/examples/akit.toml) names the IMU's grade
("navigation FOG") and the DVL's sd the authors state (0.02 m/s); Method 2
takes its error model from them. Before, with the
paper's MEMS figures, sections 4 and 6 diverged (228 m and 99 m, the z-gyro
bias estimated at -2600 deg/h on a FOG). Sections 2, 4 and 6: two that
diverged and one that did not.
"""

from __future__ import annotations

import pathlib

import pytest

from nav.replay import replay
from seatrial import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "akit"
MAPPING = ROOT / "docs" / "examples" / "akit.toml"


@pytest.mark.parametrize("n", [2, 4, 6])
def test_method2_holds_on_an_akit_section(tmp_path, n, capsys):
    raw, fixed = tmp_path / "t.mcap", tmp_path / "f.mcap"
    assert cli.main(["import", "csv", str(DATA / f"trajectory{n}"), "--mapping", str(MAPPING), "-o", str(raw)]) == 0
    assert cli.main(["check", str(raw), "--apply", "-o", str(fixed)]) == 0
    _, traces, summary = replay(fixed, "2")
    m = summary["methods"]["method2"]
    assert m["imu_noise"]["grade"] == "navigation FOG" and m["imu_noise"]["source"] == "dataset metadata"
    assert m["imu_noise"]["gyro_bias_instability_deg_h"] == [0.01] * 3
    assert m["imu_noise"]["dvl_sd_mps"] == [0.02] * 3 and m["imu_noise"]["dvl_sd_source"] == "dataset metadata"
    # no divergence: the largest horizontal error over the 200 s outage within the worst final bar (8 m)
    assert m["final_horizontal_error_m"] < 8.0
    assert m["max_horizontal_error_m"] < 8.0
    assert m["max_heading_error_deg"] < 4.0
    assert abs(m["gyro_bias_z_at_outage_deg_h"]) < 5.0   # a FOG: not the -2600 deg/h of the MEMS model
    assert any(e.kind == "imu-noise" for e in traces["method2"].events)
