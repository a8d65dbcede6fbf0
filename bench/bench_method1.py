"""Benchmark and accuracy figures of Method 1 on the default simulated trial (or a file).

    python bench/bench_method1.py                      # tokyo-bay seed 1: runtime and metrics
    python bench/bench_method1.py --seeds 1-5          # the issue's bar: seeds 1-5, slip on and off
    python bench/bench_method1.py trial.mcap           # a recorded trial
    python bench/bench_method1.py --config '{"drift": "dvl"}'

Runtime is ``nav.method1.run`` alone on a trial already in memory (the
loading is not counted), after one warm-up call so that numba's compile (or
its cache load) is not in the figure; the first call's time is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("path", nargs="?", help="an MCAP trial (default: simulate tokyo-bay)")
    p.add_argument("--seeds", default="1", help="simulated seeds, e.g. 1-5 (default 1)")
    p.add_argument("--config", default="{}", help="Method 1 config as JSON")
    p.add_argument("--repeat", type=int, default=5, help="timed runs per trial (the best is reported)")
    p.add_argument("--no-compare", action="store_true", help="skip the slip-off and measured-drift comparison runs")
    args = p.parse_args(argv)
    cfg = json.loads(args.config)

    from nav import method1, replay
    from nav.dataset import load

    if args.path:
        t0 = time.perf_counter()
        trials = [(args.path, load(args.path))]
        print(f"loaded {args.path} in {time.perf_counter() - t0:.2f} s")
    else:
        from sim import simulate
        trials = []
        for seed in _seeds(args.seeds):
            t0 = time.perf_counter()
            trials.append((f"tokyo-bay seed {seed}", simulate("tokyo-bay", seed).as_trial()))
            print(f"simulated tokyo-bay seed {seed} in {time.perf_counter() - t0:.2f} s", flush=True)

    variants = {"method1": cfg}
    if not args.no_compare:
        variants["no slip"] = {**cfg, "slip": False, "drift": "model"}   # the same model, without its slip
        variants["measured drift"] = {**cfg, "drift": "dvl"}
    rows = []
    for label, trial in trials:
        out = replay.resolve_outage_start(trial, None)
        seen = replay.blind(trial, out)
        t0 = time.perf_counter()
        method1.run(seen, out, cfg)
        first = time.perf_counter() - t0
        best = min(_timed(method1.run, seen, out, cfg) for _ in range(max(1, args.repeat)))
        imu_h = (trial.imu.t_ns[-1] - trial.imu.t_ns[0]) * 1e-9 / 3600
        print(f"{label}: Method 1 over {imu_h:.2f} h of {len(trial.imu)} IMU samples: {best:.3f} s "
              f"(best of {args.repeat}; first call {first:.3f} s with numba cache load/compile)", flush=True)
        row = {"trial": label, "runtime_s": best}
        for name, vcfg in variants.items():
            _, _, summary = replay.replay(trial, "1", config={"method1": vcfg})
            m = summary["methods"]["method1"]
            row[name] = m
        rows.append(row)

    keys = [("final_horizontal_error_m", "final err m", "{:8.1f}"), ("max_horizontal_error_m", "max err m", "{:8.1f}"),
            ("p95_horizontal_error_m", "p95 err m", "{:8.1f}"), ("max_heading_error_deg", "max hdg deg", "{:8.2f}"),
            ("speed_error_sd_mps", "spd sd m/s", "{:8.3f}"), ("dvl_speed_error_sd_mps", "DVL sd m/s", "{:8.3f}")]
    for name, vcfg in variants.items():
        print(f"\n{name} ({json.dumps(vcfg)}):")
        print(f"{'trial':22s}" + "".join(f"{h:>13s}" for _, h, _ in keys))
        for row in rows:
            m = row[name]
            print(f"{row['trial']:22s}" + "".join(f"{(f.format(m[k]) if m.get(k) is not None else '-'):>13s}" for k, _, f in keys))
        if len(rows) > 1:
            print(f"{'mean':22s}" + "".join(
                f"{f.format(statistics.fmean(r[name][k] for r in rows)):>13s}" for k, _, f in keys))
    if "no slip" in variants:
        print("\nslip correction, final horizontal error (with / without):")
        for row in rows:
            a, b = row["method1"]["final_horizontal_error_m"], row["no slip"]["final_horizontal_error_m"]
            print(f"  {row['trial']:22s} {a:8.1f} / {b:8.1f} m   {'reduced' if a < b else 'NOT reduced'}")
    times = sorted(r["runtime_s"] for r in rows)
    print(f"\nruntime after loading (best of {args.repeat} per trial): {times[0]:.3f} to {times[-1]:.3f} s, "
          f"median {statistics.median(times):.3f} s (bar: < 0.3 s for 1 h)")
    return 0


def _timed(fn, *a) -> float:
    t0 = time.perf_counter()
    fn(*a)
    return time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
