"""Time to load a trial file into the arrays the methods use (bar: <= 1 s for the 70-minute trial).

    python bench/bench_load.py [PATH] [--repeat 3] [--reference]

PATH defaults to a 70-minute default trial simulated into a temporary file
(646,810 messages). Prints the first load in this process (it includes
loading the compiled decoder from numba's cache, and numba's own start-up
that every compiled method pays once per process) and the best of --repeat
further loads, wall clock and CPU time of this process (the machine is
shared: under load, wall grows while CPU does not). --reference also times
the protobuf-per-message path (``decoder="protobuf"``), which gives the
same arrays.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", nargs="?")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--reference", action="store_true", help="also time decoder='protobuf'")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.path
        if path is None:
            import sim

            path = os.path.join(tmp, "trial.mcap")
            sim.write_trial(sim.simulate("tokyo-bay", 1), path)
        _, t_import, c_import = _timed(lambda: __import__("nav.dataset"))
        from nav.dataset import load

        trial, t_first, c_first = _timed(lambda: load(path))
        runs = [_timed(lambda: load(path))[1:] for _ in range(args.repeat)]
        t_best, c_best = min(runs)
        n = sum(len(s) for s in trial.streams.values()) + len(trial.annotations)
        print(f"{path}: {n} messages loaded, {os.path.getsize(path) / 1e6:.1f} MB")
        print("                          wall      cpu")
        print(f"import nav.dataset    {t_import:7.2f} s {c_import:6.2f} s")
        print(f"first load            {t_first:7.2f} s {c_first:6.2f} s   (includes numba's start-up and cache load)")
        print(f"load (best of {args.repeat})     {t_best:7.2f} s {c_best:6.2f} s   (bar: 1 s for the 70-minute trial)")
        if args.reference:
            _, t_ref, c_ref = _timed(lambda: load(path, decoder="protobuf"))
            print(f"load, protobuf path   {t_ref:7.2f} s {c_ref:6.2f} s")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
