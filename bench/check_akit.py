"""The A-KIT sections through import --mapping, check, check --apply and replay: one table.

    python bench/check_akit.py [--sections 1-8] [--no-replay]

Prints per section the findings (axis flips, time offsets, clock rate, DVL
misalignment) and, after --apply, Method 1 and Method 2 final horizontal
error after the 200 s outage that follows 200 s aligned on the reference
(docs/examples/akit.toml). Data: ../shared/data/akit (its README).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "akit"


def _seatrial(*args: str) -> str:
    r = subprocess.run([sys.executable, "-m", "seatrial", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode:
        raise SystemExit(f"seatrial {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sections", default="1-8")
    ap.add_argument("--no-replay", action="store_true")
    a = ap.parse_args()
    lo, _, hi = a.sections.partition("-")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in range(int(lo), int(hi or lo) + 1):
            raw, fixed = f"{tmp}/t{n}.mcap", f"{tmp}/t{n}-fixed.mcap"
            _seatrial("import", "csv", str(DATA / f"trajectory{n}"), "--mapping", str(ROOT / "docs/examples/akit.toml"), "-o", raw)
            found = json.loads(_seatrial("check", raw, "--json", "--apply", "-o", fixed))["findings"]
            by = {(f["stream"], f["kind"]): f["value"] for f in found}
            flips = ",".join(f["stream"].removeprefix("imu.") for f in found if f["kind"] == "sign") or "-"
            row = {"section": n, "flipped": flips, "gt_offset_s": by.get(("truth", "time_offset")),
                   "gt_clock_ppm": by.get(("truth", "clock_rate")), "dvl_offset_s": by.get(("dvl", "time_offset")),
                   "gnss_offset_s": by.get(("gnss_vel", "time_offset")), "dvl_yaw_deg": by.get(("dvl", "misalignment_yaw")),
                   "dvl_scale": by.get(("dvl", "scale")),
                   "other": [f"{f['stream']} {f['kind']}" for f in found if f["kind"] not in ("sign", "time_offset", "clock_rate", "misalignment_yaw", "scale")]}
            if not a.no_replay:
                for path, tag in ((raw, "raw"), (fixed, "fixed")):
                    s = json.loads(_seatrial("replay", path, "--method", "both", "--json"))
                    for m in ("method1", "method2"):
                        row[f"{tag}_{m}_final_m"] = round(s["methods"][m]["final_horizontal_error_m"], 1)
            rows.append(row)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
