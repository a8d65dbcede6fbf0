"""A/B of two checkouts: alternate fresh `seatrial replay FILE --method both` runs of each tree; wall and CPU medians.

    python bench/bench_ab.py TREE_A,TREE_B N FILE.mcap [replay options]

Each run is a new process with PYTHONPATH and the working directory at its tree
(its own numba cache: run once per tree first so that no run compiles).
"""
import os, statistics, subprocess, sys, time
trees = sys.argv[1].split(",")
n = int(sys.argv[2]); path = sys.argv[3]; extra = sys.argv[4:]
res = {t: [] for t in trees}
loads = []
for i in range(n):
    for t in trees:
        env = dict(os.environ, PYTHONPATH=t); env.pop("PYTHONDONTWRITEBYTECODE", None)
        w = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "seatrial", "replay", path, "--method", "both", *extra], cwd=t, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _, st, ru = os.wait4(p.pid, 0)
        res[t].append((time.perf_counter() - w, ru.ru_utime + ru.ru_stime))
        loads.append(os.getloadavg()[0])
for t, r in res.items():
    ws, cs = [x[0] for x in r], [x[1] for x in r]
    print(f"{t}: wall median {statistics.median(ws):.2f} s (min {min(ws):.2f}, max {max(ws):.2f}), cpu median {statistics.median(cs):.2f} s, n={len(r)}")
print(f"load average during: {min(loads):.2f} to {max(loads):.2f}")
