"""Long trials: wall time and peak memory of ``replay --method both`` over an hourly rotated set.

    python bench/bench_long.py [--hours 1 6] [--keep DIR]

For each length, simulates the tokyo-bay trial (seed 1) for that many hours
into a set rotated every hour (``seatrial simulate --rotate-duration 3600``:
trial-000.mcap, trial-001.mcap, ...), then in a fresh process each:

- ``load``: ``nav.dataset.load(folder)``, the arrays alone;
- ``replay``: ``seatrial replay FOLDER --method both --json``;

and prints the wall time and the process's peak resident memory (VmHWM
from /proc/self/status). At most 6 hours here: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_HOURS = 6.0

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
stage, folder = sys.argv[1], sys.argv[2]
if stage == "load":
    from nav.dataset import load
    trial = load(folder)
    out = {"samples": sum(len(s) for s in trial.streams.values())}
else:
    import contextlib, io
    from seatrial.cli import main
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["replay", folder, "--method", "both", "--json"])
    assert rc == 0, rc
    s = json.loads(buf.getvalue())
    out = {m: {"max_horizontal_error_m": v.get("max_horizontal_error_m"), "runtime_s": v.get("runtime_s")}
           for m, v in s["methods"].items()}
wall = time.perf_counter() - t0
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({"wall_s": wall, "vmhwm_mb": hwm / 1024, **out}))
"""


def child(stage: str, folder: str) -> dict:
    env = dict(os.environ, PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, "-c", CHILD, stage, folder], capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(f"{stage} failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, nargs="+", default=[1.0, 6.0])
    ap.add_argument("--keep", metavar="DIR", help="write the sets under DIR and keep them (default: a temporary folder)")
    args = ap.parse_args()
    if max(args.hours) > MAX_HOURS:
        raise SystemExit(f"at most {MAX_HOURS:g} hours on this shared machine")
    base = args.keep or tempfile.mkdtemp(prefix="bench_long-")
    rows = []
    try:
        for h in args.hours:
            folder = os.path.join(base, f"{h:g}h")
            if not os.path.isdir(folder) or not os.listdir(folder):
                os.makedirs(folder, exist_ok=True)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "seatrial", "simulate", "--duration", str(h * 3600), "--rotate-duration",
                                "3600", "-o", os.path.join(folder, "trial.mcap"), "--quiet"], check=True,
                               env=dict(os.environ, PYTHONPATH=ROOT))
                print(f"simulated {h:g} h in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
            size = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
            files = len(os.listdir(folder))
            load = child("load", folder)
            rep = child("replay", folder)
            rows.append((h, files, size, load, rep))
    finally:
        if not args.keep:
            import shutil

            shutil.rmtree(base, ignore_errors=True)
    print(f"{'trial':>6} {'files':>5} {'MB':>7} | {'load wall':>9} {'load peak':>10} | {'replay wall':>11} {'replay peak':>11}"
          f" {'M1 s':>6} {'M2 s':>6}")
    for h, files, size, load, rep in rows:
        print(f"{h:>5g}h {files:>5d} {size / 1e6:>7.1f} | {load['wall_s']:>8.1f}s {load['vmhwm_mb']:>8.0f}MB | "
              f"{rep['wall_s']:>10.1f}s {rep['vmhwm_mb']:>9.0f}MB {rep['method1']['runtime_s']:>6.2f} "
              f"{rep['method2']['runtime_s']:>6.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
