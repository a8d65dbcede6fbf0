"""Write tokyo-bay-clean-seed3-120s.reference.json: the clean trial's values, for tests/test_sim_paper.py.

    python tests/data/make_tokyo_bay_clean_reference.py

Floating-point columns are kept as statistics (sum, sum of squares, min, max)
and every 997th value, in full precision, so that a test can tell the same
trial from a changed one without asking for the last bit: numpy's SIMD
sin/cos/exp differ by a few ULP between CPUs (the first session's sha256
hashes, made on another machine, differed here in 11 of 92 columns although
that session's code gave, on this machine, bit for bit what today's
``tokyo-bay-clean`` gives). Integer and boolean columns are kept as a sha256.
The file was written from ``tokyo-bay-clean`` after checking, on the same
machine, that the code of the commit before 45a5051 (the first session's
``tokyo-bay``) simulates the same arrays bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

STEP = 997


def columns(result) -> dict[str, np.ndarray]:
    out = {}
    for g, cols in result.streams.items():
        for c, a in cols.items():
            out[f"{g}.{c}"] = np.asarray(a)
    for c, a in result.imu_truth.items():
        out[f"imu_truth.{c}"] = np.asarray(a)
    return out


def describe(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    if a.dtype.kind in "biu":
        return {"shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}
    f = a.astype(np.float64).reshape(len(a), -1) if a.ndim else a.astype(np.float64).reshape(1, 1)
    fin = np.where(np.isfinite(f), f, 0.0)
    return {"shape": list(a.shape), "nan": int(np.isnan(f).sum()),
            "sum": fin.sum(axis=0).tolist(), "sumsq": (fin * fin).sum(axis=0).tolist(),
            "min": np.nanmin(f, axis=0).tolist() if np.isfinite(f).any() else None,
            "max": np.nanmax(f, axis=0).tolist() if np.isfinite(f).any() else None,
            "every": f[::STEP].tolist()}


def main() -> None:
    import sim

    r = sim.simulate("tokyo-bay-clean", seed=3, duration_s=120.0)
    ref = {k: describe(v) for k, v in sorted(columns(r).items())}
    (HERE / "tokyo-bay-clean-seed3-120s.reference.json").write_text(json.dumps(ref, indent=0) + "\n")


if __name__ == "__main__":
    main()
