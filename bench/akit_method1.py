"""Method 1 on the A-KIT sections: final/max error, beside the plain gyro + DVL track and the DVL with true attitude.

    python bench/akit_method1.py [--sections 1-8] [--work DIR] [--m1 key=value ...] [--json OUT]

Each section is imported with docs/examples/akit.toml and corrected with
``seatrial check --apply`` (cached in ``--work``, default a temporary folder),
then replayed in this process with Method 1 (200 s aligned on the reference,
then 200 s outage). One line per section: Method 1's final and max horizontal
error, the plain gyro + DVL baseline's final error (the trace's ``baseline/*``,
no ship model), the drift model the GNSS leg chose and why; then the means.
Data: ../shared/data/akit (its README).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from akit_method2 import fixed_section  # noqa: E402

KEYS = ("final_horizontal_error_m", "max_horizontal_error_m", "baseline_final_horizontal_error_m",
        "max_heading_error_deg")


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _rms(fit: dict | None) -> str:
    if not fit:
        return ""
    return "(leg RMS " + ", ".join(f"{k.removesuffix('_rms_m')} {v:.2f} m" for k, v in fit.items() if v is not None) + ")"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default="1-8")
    ap.add_argument("--work", default=None, help="folder for the imported sections (kept between runs)")
    ap.add_argument("--m1", action="append", default=[], help="a Method 1 config key=value (JSON value)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from nav.replay import replay

    cfg = {k: _value(v) for k, _, v in (s.partition("=") for s in a.m1)}
    lo, _, hi = a.sections.partition("-")
    tmp = None if a.work else tempfile.TemporaryDirectory()
    work = pathlib.Path(a.work or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in range(int(lo), int(hi or lo) + 1):
        _, traces, s = replay(fixed_section(n, work), "1", config={"method1": cfg})
        m, summ = s["methods"]["method1"], traces["method1"].summary
        row = {"section": n, **{k: m.get(k) for k in KEYS},
               "drift_model_used": summ.get("drift_model_used"), "velocity_model": summ.get("velocity_model"),
               "velocity_leg_rms_m": summ.get("velocity_leg_rms_m"),
               "warnings": sorted({e.kind for e in traces["method1"].events if e.level == "warning"})}
        rows.append(row)
        print(f"section {n}: final {row['final_horizontal_error_m']:6.2f} m  max {row['max_horizontal_error_m']:6.2f} m  "
              f"baseline final {row['baseline_final_horizontal_error_m'] or float('nan'):6.2f} m  heading err "
              f"{row['max_heading_error_deg']:5.2f} deg  velocity {row['velocity_model']} {_rms(row['velocity_leg_rms_m'])}  "
              f"drift {row['drift_model_used']}  "
              f"warnings {','.join(row['warnings']) or '-'}", flush=True)
    fin = [r["final_horizontal_error_m"] for r in rows]
    base = [r["baseline_final_horizontal_error_m"] for r in rows if r["baseline_final_horizontal_error_m"] is not None]
    print(f"final error mean {sum(fin) / len(fin):.2f} m, worst {max(fin):.2f} m"
          + (f"; baseline mean {sum(base) / len(base):.2f} m" if base else ""))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
