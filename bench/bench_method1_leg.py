"""Benchmark: Method 1 on a long GNSS leg, calibrated on its last hour (``gnss_leg_s``) against the whole leg.

    python bench/bench_method1_leg.py --set /work/scratch/flat/long24 --hours 2 5 8

For each H the first H+1 hourly files of ``--set`` (an hourly rotated
simulated set, ``seatrial simulate --duration 86400 --rotate-duration 3600``)
are replayed by Method 1 with the outage at H hours (a 1 h outage after an
H-hour GNSS leg), once with ``gnss_leg_s`` 3600 (the default) and once with 0
(the whole leg). Printed: the CPU time of the replay, the max and final
horizontal error, the initial bias and heading.
"""

from __future__ import annotations

import argparse
import glob
import time


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", required=True, help="folder of an hourly rotated trial (trial-*.mcap)")
    p.add_argument("--hours", type=int, nargs="+", default=[2, 5, 8])
    args = p.parse_args()

    from nav import dataset, method1, replay

    method1.warm_up()                   # the machine code loaded (or compiled) before the first figure
    files = sorted(glob.glob(f"{args.set}/trial-*.mcap"))
    for H in args.hours:
        if len(files) < H + 1:
            print(f"{args.set}: {len(files)} files, {H + 1} needed for a {H} h leg and a 1 h outage")
            return 1
        trial = dataset.load(files[:H + 1])
        for leg_s in (3600.0, 0.0):
            c = time.process_time()
            _, traces, _ = replay.replay(trial, "1", outage_start=f"{H}h", config={"method1": {"gnss_leg_s": leg_s}})
            cpu = time.process_time() - c
            tr = traces["method1"]
            e = tr["error/horizontal_m"].values
            print(f"GNSS leg {H} h, gnss_leg_s {leg_s:g}: {cpu:.1f} s CPU, max {e.max():.1f} m, final {e[-1]:.1f} m, "
                  f"initial bias {tr.summary['initial_bias_deg_s']:.5f} deg/s, heading {tr.summary['initial_heading_deg']:.3f} deg",
                  flush=True)
        trial = None
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
