"""Benchmark: Method 1's live start on GNSS legs of a few hours, in line and in a worker thread.

    python bench/bench_method1_start.py --set /work/scratch/flat/long24 --hours 0.25 1 6 23.9 [--catch-up 20]

For each length H the first hourly files of ``--set`` (an hourly rotated
simulated set, as ``bench/bench_long.py`` reads) are loaded, GNSS is cut at H
hours (``nav.replay.blind``) and Method 1 starts there as live navigation
starts it: ``init`` on the leg and the step that calibrates (the speed filter
over the leg, the alignment, the ship model's verdict; 2 s of data after the
cut, the first DVL ping). Measured:

- in line: the wall and CPU time of the start (what the poll that reached
  the outage start waited before ``LiveNav(background_start=True)``);
- in a worker thread (as ``record --nav`` runs it, ``nav.live._Method1``): its
  wall time, and the longest a main thread doing a poll's small numpy work
  every 1 ms waited meanwhile (the GIL: the start's numba loops release it,
  some of its numpy calls hold it); the outputs are checked equal to the in
  line ones;
- with ``--catch-up S``: the step after the start over S s of data (the data
  that came while the worker ran, stepped on the poll thread).
"""

from __future__ import annotations

import argparse
import glob
import pathlib
import threading
import time


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", required=True, help="folder of an hourly rotated trial (trial-*.mcap)")
    p.add_argument("--hours", type=float, nargs="+", default=[0.25, 1.0, 6.0])
    p.add_argument("--catch-up", type=float, default=None, help="data seconds of the step after the start")
    args = p.parse_args()

    import numpy as np

    from nav import method1
    from nav.dataset import Trial, load
    from nav.replay import blind

    files = sorted(glob.glob(str(pathlib.Path(args.set) / "trial-*.mcap")))
    method1.warm_up()
    for H in args.hours:
        n = max(1, int(np.ceil(H + 0.01)))
        if n > len(files):
            raise SystemExit(f"--hours {H:g}: the set has {len(files)} hourly files")
        trial = load(files[:n])
        cut = int(trial.imu.t_ns[0]) + int(H * 3600e9)
        tail_s = 3 + (args.catch_up or 0)
        if int(trial.imu.t_ns[-1]) < cut + int(tail_s * 1e9):
            raise SystemExit(f"--hours {H:g}: less than {tail_s:g} s of data after the cut in {n} files")
        leg = Trial(streams={g: s.between(None, cut + int(tail_s * 1e9)) for g, s in trial.streams.items()},
                    info=trial.info, annotations=[], path="bench")
        seen = blind(leg, cut)

        def start():
            st = method1.init(None, seen, cut)
            st, out = method1.step(st, method1.after(seen, cut, cut + 2 * 10**9))
            if not st.calibrated:
                raise SystemExit("not calibrated 2 s after the cut")
            return st, out

        c0, w0 = time.process_time(), time.perf_counter()
        _, out_a = start()
        w_line, c_line = time.perf_counter() - w0, time.process_time() - c0
        box: dict = {}
        th = threading.Thread(target=lambda: box.update(r=start()))
        x = np.random.default_rng(1).normal(size=1000)
        gaps = []
        w0 = time.perf_counter()
        th.start()
        t_prev = time.perf_counter()
        while th.is_alive():
            np.cumsum(x)
            float(np.sum(x * x))
            time.sleep(0.001)
            t = time.perf_counter()
            gaps.append(t - t_prev)
            t_prev = t
        th.join()
        w_thread = time.perf_counter() - w0
        st_b, out_b = box["r"]
        same = all(np.array_equal(out_a[k], out_b[k]) for k in out_a)
        g = np.array(gaps)
        print(f"GNSS leg {H:g} h: start in line {w_line:.3f} s wall, {c_line:.3f} s CPU | in a worker {w_thread:.3f} s "
              f"wall; the main thread's longest wait {g.max() * 1e3:.1f} ms (p99 {np.percentile(g, 99) * 1e3:.1f} ms, "
              f"{len(g)} ticks); the same outputs: {same}", flush=True)
        if args.catch_up:
            t = cut + 2 * 10**9
            c0, w0 = time.process_time(), time.perf_counter()
            method1.step(st_b, method1.after(seen, t, t + int(args.catch_up * 1e9)))
            print(f"  the step after it over {args.catch_up:g} s of data: {time.perf_counter() - w0:.3f} s wall, "
                  f"{time.process_time() - c0:.3f} s CPU", flush=True)
        trial = leg = seen = st_b = box = None      # let the hours go before the next
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
