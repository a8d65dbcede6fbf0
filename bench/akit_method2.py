"""Method 2 on the A-KIT sections: final/max error, NEES over the outage, heading error, DVL rejections.

    python bench/akit_method2.py [--sections 1-8] [--work DIR] [--config FILE.toml] [--json OUT]

Each section is imported with docs/examples/akit.toml and corrected with
``seatrial check --apply`` (cached in ``--work``, default a temporary folder),
then replayed in this process with Method 2 (200 s aligned on the reference,
then 200 s outage). One line per section, then the mean and worst final error.
NEES is against the truth with the truth's own uncertainty that check measured
(time-tag wander, position against its own velocity; nav.method2.consistency.truth_covariance),
and, beside it, with the filter's covariance alone.
Data: ../shared/data/akit (its README).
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
KEYS = ("final_horizontal_error_m", "max_horizontal_error_m", "nees_nav_mean_outage", "nees_nav_mean_outage_filter_only",
        "nees_nav_dof", "max_heading_error_deg", "heading_sd_at_outage_deg", "dvl_rejected", "dvl_held", "dvl_updates_after_outage",
        "truth_sd")


def fixed_section(n: int, work: pathlib.Path) -> pathlib.Path:
    """The section imported and corrected (``seatrial check --apply``), made once into ``work``."""
    raw, fixed = work / f"t{n}.mcap", work / f"f{n}.mcap"
    if not fixed.exists():
        for args in (["import", "csv", str(DATA / f"trajectory{n}"), "--mapping", str(ROOT / "docs/examples/akit.toml"),
                      "-o", str(raw)], ["check", str(raw), "--apply", "-o", str(fixed)]):
            r = subprocess.run([sys.executable, "-m", "seatrial", *args], capture_output=True, text=True, cwd=ROOT)
            if r.returncode:
                raise SystemExit(f"seatrial {' '.join(args)}: {r.stderr.strip()}")
    return fixed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default="1-8")
    ap.add_argument("--work", default=None, help="folder for the imported sections (kept between runs)")
    ap.add_argument("--config", default=None, help="a Method 2 TOML (as --method2-config)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from nav.method2 import Method2Config
    from nav.replay import replay

    cfg = Method2Config.from_toml(a.config).to_dict() if a.config else {}
    lo, _, hi = a.sections.partition("-")
    tmp = None if a.work else tempfile.TemporaryDirectory()
    work = pathlib.Path(a.work or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in range(int(lo), int(hi or lo) + 1):
        _, traces, s = replay(fixed_section(n, work), "2", config={"method2": cfg})
        m = s["methods"]["method2"]
        row = {"section": n, **{k: m.get(k) for k in KEYS},
               "warnings": sorted({e.kind for e in traces["method2"].events if e.level == "warning"})}
        row.update({k: m[k] for k in ("noise_source", "nis_alarms") if k in m})
        rows.append(row)
        alone = row["nees_nav_mean_outage_filter_only"]
        print(f"section {n}: final {row['final_horizontal_error_m']:7.2f} m  max {row['max_horizontal_error_m']:7.2f} m  "
              f"NEES nav {row['nees_nav_mean_outage']:9.1f} (dof {row['nees_nav_dof']}"
              f"{'' if alone is None else f'; filter sd alone {alone:.1f}'})  heading err "
              f"{row['max_heading_error_deg']:6.2f} deg (sd {row['heading_sd_at_outage_deg']:.2f})  DVL rejected "
              f"{row['dvl_rejected']:3d}  held {row['dvl_held']}  warnings {','.join(row['warnings']) or '-'}", flush=True)
    fin = [r["final_horizontal_error_m"] for r in rows]
    print(f"final error mean {sum(fin) / len(fin):.2f} m, worst {max(fin):.2f} m")
    if rows[0].get("truth_sd"):
        print(f"NEES allows for the truth's own uncertainty that check measured (calibration.reference), e.g. "
              f"section {rows[0]['section']}: {rows[0]['truth_sd']}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
