"""`seatrial batch` on N one-hour simulated trials (simulate + both methods) with 1 and 2 Dask workers.

    python bench/bench_batch.py [--n 4] [--workers 1,2] [--scenario tokyo-bay] [--duration S] [--noop 200] [--json]

For each worker count W a Dask LocalCluster of W single-thread processes is
started through the batch engine (batch.engine.Engine, as `seatrial batch
--cluster local:W`). First every worker replays one short trial (numba
compiles once per worker process; its time is reported as warm-up, not in
the batch). Then the N tasks run through batch.run_batch (no output folder).
Reported per W: wall time of the N tasks, the tasks' own time split into
simulate and each method (summed over tasks), the scaling against W=1, the
peak RSS of each worker process (getrusage, after the batch), the size of a
result as pickled (what goes back to the scheduler), and the scheduler
overhead per task: the wall time per task of --noop empty tasks, and the
batch's wall time less its tasks' time divided by W, per task. The machine
is shared, so the wall times are upper bounds; the CPU time of the tasks is
what the wall time would be on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from batch import run_batch  # noqa: E402
from batch.engine import Engine  # noqa: E402
from batch.tasks import expand, run_task  # noqa: E402


def _noop(x):
    return x


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm(scenario: str) -> float:
    t0 = time.perf_counter()
    row = run_task(expand([], [(scenario, 999)], ["default"], {}, ["method1", "method2"], duration_s=700.0,
                          sim_overrides={"scenario.outage_start_s": 600.0})[0])
    if row["error"]:
        raise RuntimeError(row["error"])
    return time.perf_counter() - t0


def bench(n: int, workers: int, scenario: str, duration_s: float | None, noop: int) -> dict:
    tasks = expand([], [(scenario, s) for s in range(1, n + 1)], ["default"], {}, ["method1", "method2"],
                   duration_s=duration_s)
    with Engine(cluster=f"local:{workers}") as engine:
        t0 = time.perf_counter()
        warm = engine.run_on_workers(lambda: _warm(scenario))
        warm_wall = time.perf_counter() - t0
        base_rss = engine.run_on_workers(_peak_rss_mb)
        t0 = time.perf_counter()
        rows, _ = run_batch(tasks, None, engine)
        wall = time.perf_counter() - t0
        rss = engine.run_on_workers(_peak_rss_mb)
        t0 = time.perf_counter()
        for _ in engine.imap_unordered(_noop, list(range(noop))):
            pass
        noop_s = (time.perf_counter() - t0) / max(noop, 1)
    failed = [r["error"] for r in rows if r["error"]]
    if failed:
        raise RuntimeError(failed[0])
    task_s = sum(r["runtime_s"] for r in rows)
    return {
        "workers": workers, "tasks": n, "wall_s": wall, "warmup_wall_s": warm_wall,
        "warmup_per_worker_s": sorted(warm.values()),
        "task_s_sum": task_s, "task_cpu_s_sum": sum(r["cpu_s"] for r in rows), "simulate_s_sum": sum(r["simulate_s"] for r in rows),
        "method1_s_sum": sum(r["method1.runtime_s"] for r in rows),
        "method2_s_sum": sum(r["method2.runtime_s"] for r in rows),
        "outage_s": rows[0]["outage_s"],
        "peak_rss_mb_per_worker": sorted(rss.values()), "rss_before_batch_mb": sorted(base_rss.values()),
        "result_bytes": len(pickle.dumps(rows[0])),
        "overhead_per_task_s": (wall - task_s / workers) / n, "noop_task_s": noop_s,
        "max_horizontal_error_m": {m: [r[f"{m}.max_horizontal_error_m"] for r in rows] for m in ("method1", "method2")},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--scenario", default="tokyo-bay")
    ap.add_argument("--duration", type=float, default=None, help="default: the scenario's (70 min: a 60-min outage)")
    ap.add_argument("--noop", type=int, default=200)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = [bench(args.n, int(w), args.scenario, args.duration, args.noop) for w in args.workers.split(",")]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    one = results[0]["wall_s"]
    print(f"{args.n} simulated trials of {args.scenario} ({results[0]['outage_s']:.0f} s outage), "
          f"simulate + method1 + method2, os.cpu_count()={os.cpu_count()}")
    for r in results:
        n = r["tasks"]
        print(f"  {r['workers']} worker(s): wall {r['wall_s']:.1f} s ({r['wall_s'] / n:.1f} s/task, "
              f"x{one / r['wall_s']:.2f} vs the first), warm-up {r['warmup_wall_s']:.1f} s")
        print(f"    per task: simulate {r['simulate_s_sum'] / n:.2f} s, method1 {r['method1_s_sum'] / n:.2f} s, "
              f"method2 {r['method2_s_sum'] / n:.2f} s, whole task {r['task_s_sum'] / n:.2f} s "
              f"(CPU {r['task_cpu_s_sum'] / n:.2f} s)")
        print(f"    peak RSS per worker {', '.join(f'{m:.0f}' for m in r['peak_rss_mb_per_worker'])} MB "
              f"(before the batch {', '.join(f'{m:.0f}' for m in r['rss_before_batch_mb'])} MB); "
              f"a result is {r['result_bytes']} bytes")
        print(f"    scheduler overhead per task: {r['overhead_per_task_s'] * 1e3:.0f} ms (batch wall less task time / W), "
              f"{r['noop_task_s'] * 1e3:.1f} ms (empty tasks)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
