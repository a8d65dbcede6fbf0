"""Extract DOLfYN's reading of the shared PD0 files into tests/data/pd0_reference/ (run once).

DOLfYN (the reference PD0 reader, BSD 3-Clause) 1.3.0 needs numpy < 2 and
scipy < 1.14, so it lives in its own venv, never in the project's::

    python -m venv /work/venv-dolfyn
    /work/venv-dolfyn/bin/pip install "numpy<2" "scipy<1.14" dolfyn==1.3.0
    /work/venv-dolfyn/bin/python tests/data/make_pd0_reference.py

For each file of ``../shared/data/pd0`` it writes ``<file>.npz`` with the
values as DOLfYN returns them (its dtypes, its invalid markers: DOLfYN keeps
-32.768 m/s in ``vel_bt``), the times as int64 ns since the epoch. The
tests (tests/test_protocol_pd0.py) compare recorder.protocols.pd0 to them.
"""

from __future__ import annotations

import json
import pathlib
import sys
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "pd0"
if not DATA.is_dir():  # a worktree beside /work/main
    DATA = pathlib.Path("/work/shared/data/pd0")
OUT = pathlib.Path(__file__).resolve().parent / "pd0_reference"
FILES = ["RDI_withBT.000", "winriver01.PD0", "vmdas01_wh.ENX", "RDI_7f79.000"]

ENSEMBLE = ["number", "heading", "pitch", "roll", "temp", "depth", "salinity", "c_sound"]
BOTTOM = ["vel_bt", "dist_bt", "corr_bt", "amp_bt", "prcnt_gd_bt"]
GPS = ["latitude_gps", "longitude_gps", "fix_gps", "n_sat_gps", "hdop_gps", "elevation_gps", "rtk_age_gps",
       "clock_offset_UTC_gps", "avg_speed_gps", "avg_dir_gps", "speed_made_good_gps", "dir_made_good_gps",
       "heading_gps", "pitch_gps", "roll_gps"]


def ns(t) -> np.ndarray:
    return np.asarray(t, dtype="datetime64[ns]").astype(np.int64)


def main() -> int:
    import dolfyn

    OUT.mkdir(exist_ok=True)
    meta = {"dolfyn": dolfyn.__version__}
    for name in FILES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = dolfyn.read(str(DATA / name), userdata=False)
        arrays = {"time_ns": ns(ds["time"].values)}
        for k in ENSEMBLE + BOTTOM + GPS:
            if k in ds:
                arrays[k] = ds[k].values
        if "time_gps" in ds.coords:
            arrays["time_gps_ns"] = ns(ds["time_gps"].values)
            arrays["hdwtime_gps_ns"] = ns(ds["hdwtime_gps"].values)
        arrays["beam2inst_orientmat"] = ds["beam2inst_orientmat"].values
        np.savez_compressed(OUT / f"{name}.npz", **arrays)
        meta[name] = {k: ds.attrs[k] for k in ("coord_sys", "beam_angle", "beam_pattern", "orientation", "n_cells",
                                               "inst_model", "prog_ver") if k in ds.attrs}
        meta[name]["sourceprog"] = ds.attrs.get("sourceprog", "")
        meta[name]["ensembles"] = int(ds.sizes["time"])
        print(name, ds.sizes["time"], "ensembles", sorted(arrays))
    (OUT / "meta.json").write_text(json.dumps(meta, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
