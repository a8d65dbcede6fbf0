"""`seatrial replay PATH --method both` end to end, each run a fresh process (bar: <= 2 s for the 70-minute trial).

    python bench/bench_replay.py [PATH] [--repeat 5] [--method both] [--cold]

PATH defaults to the 70-minute default trial simulated into a temporary file
(646,810 messages). Printed:

* the wall time of ``python -m seatrial replay PATH --method both`` (output
  to /dev/null), median and range of --repeat fresh processes, and of a bare
  ``python -c pass`` for comparison;
* a breakdown from one more fresh process that runs the same command with
  timers around its phases: Python imports, numba's start-up (its typing and
  target contexts, paid once per process by the first compiled function),
  loading machine code from numba's cache (count and time), compiling (cache
  misses), ``replay()`` (the file read over blocks, the methods stepped,
  their finishes and evaluation; numba's start-up and loads included), and
  the rest (the table); then, inside ``replay()``, each phase's CPU by
  thread (the reader and Method 2 run in threads of their own beside
  Method 1: nav.stream_replay) and its wall span;
* the ``runtime_s`` each method reports.

--cold points NUMBA_CACHE_DIR at an empty directory first, so the first run
compiles everything (the first ``replay`` on a fresh install); the later runs
then load from that cache. Python's bytecode cache is on in the children
(PYTHONDONTWRITEBYTECODE is dropped from their environment), as in an
installed package. The machine may be shared: the load average is
printed beside the figures; compare before/after in the same conditions.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: the child: the CLI's replay with timers around its phases, printed as one JSON line on fd 3
_CHILD = r"""
import os, sys, time, json
clock = lambda: (time.perf_counter(), time.process_time())
T0 = clock()
timers, n, methods = {}, {"cache_load": 0, "compile": 0}, {}
def add(key, t0, less=(0.0, 0.0)):
    t = clock()
    w, c = timers.get(key, (0.0, 0.0))
    timers[key] = (w + t[0] - t0[0] - less[0], c + t[1] - t0[1] - less[1])
import seatrial.cli as cli
import nav.replay as R
import nav.method1, nav.method2
add("imports", T0)
import numba.core.base as base, numba.core.caching as caching, numba.core.dispatcher as disp

numba_time = [0.0, 0.0]  # numba's time so far, to take out of the outer phases
def timed(fn, key, counted=True):
    def wrapper(*a, **k):
        t0 = clock()
        try:
            return fn(*a, **k)
        finally:
            add(key, t0)
            t = clock()
            numba_time[0] += t[0] - t0[0]
            numba_time[1] += t[1] - t0[1]
            if counted:
                n[key] += 1
    return wrapper
_refresh, _first = base.BaseContext.refresh, [True]
def refresh(self):
    if not _first[0]:
        return _refresh(self)
    _first[0] = False
    return timed(_refresh, "numba_startup", counted=False)(self)
base.BaseContext.refresh = refresh
caching.Cache._load_overload = timed(caching.Cache._load_overload, "cache_load")
_outer_compile = timed(disp._FunctionCompiler.compile, "compile")  # the outermost compile: timed, counted
_inner_compile = disp._FunctionCompiler.compile
compiled, depth = [], [0]
def compile_(self, *a, **k):  # each function's compile, its callees' compiles included
    t0 = clock()
    depth[0] += 1
    try:
        return (_outer_compile if depth[0] == 1 else _inner_compile)(self, *a, **k)
    finally:
        depth[0] -= 1
        compiled.append((self.py_func.__module__ + "." + self.py_func.__qualname__, clock()[1] - t0[1], depth[0]))
disp._FunctionCompiler.compile = compile_
def outer(fn, key):
    def wrapper(*a, **k):
        t0, n0 = clock(), tuple(numba_time)
        try:
            return fn(*a, **k)
        finally:
            add(key, t0, (numba_time[0] - n0[0], numba_time[1] - n0[1]))
    return wrapper
import nav.stream_replay as S, nav.dataset as D, nav.evaluate as E, nav.method2 as M2, threading
thread_cpu = {}  # label -> {thread name: cpu s}: where each thread's CPU went (the methods step in threads of their own)
spans = {}       # label -> [first start, last end] wall (s from T0)
def phase(owner, name, label):
    fn = getattr(owner, name)
    def wrapper(*a, **k):
        w0, c0 = time.perf_counter(), time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            w1, c1 = time.perf_counter(), time.thread_time()
            by = thread_cpu.setdefault(label, {})
            th = threading.current_thread().name
            by[th] = by.get(th, 0.0) + c1 - c0
            sp = spans.setdefault(label, [w0 - T0[0], w1 - T0[0]])
            sp[1] = w1 - T0[0]
    setattr(owner, name, wrapper)
phase(S._Method1, "feed", "method1 steps"); phase(S._Method2, "feed", "method2 steps")
phase(M2, "warm_up", "method2 warm-up (numba start-up, its cache loads)")
phase(S._Method1, "finish", "method1 finish"); phase(S._Method2, "finish", "method2 finish")
phase(E, "evaluate", "evaluation"); phase(M2, "evaluate_consistency", "method2 NEES")
_iter = D.TrialBlocks.__iter__
def blocks(self):  # the reader's thread: reading, decompressing, decoding (calibration in _read_ahead's prepare)
    it = _iter(self)
    while True:
        w0, c0 = time.perf_counter(), time.thread_time()
        try:
            b = next(it)
        except StopIteration:
            return
        finally:
            w1, c1 = time.perf_counter(), time.thread_time()
            by = thread_cpu.setdefault("reader (read, check, decompress, decode)", {})
            th = threading.current_thread().name
            by[th] = by.get(th, 0.0) + c1 - c0
            sp = spans.setdefault("reader (read, check, decompress, decode)", [w0 - T0[0], w1 - T0[0]])
            sp[1] = w1 - T0[0]
        yield b
D.TrialBlocks.__iter__ = blocks
_replay = R.replay
def replay(*a, **k):
    t0 = clock()
    try:
        out = _replay(*a, **k)
        methods.update({n: {"runtime_s": m.get("runtime_s"), "compile_s": m.get("compile_s")}
                        for n, m in out[2]["methods"].items()})
        return out
    finally:
        add("replay", t0)
R.replay = replay
import seatrial.commands.replay as C
C.replay = replay
for k in ("numba_startup", "cache_load", "compile", "replay"):
    timers.setdefault(k, (0.0, 0.0))
sys.stdout = open(os.devnull, "w")
sys.argv = ["seatrial", *sys.argv[1:]]
rc = cli.main()  # as the entry point calls it
sys.stdout = sys.__stdout__
add("total", T0)
with open(os.environ["BENCH_REPLAY_OUT"], "w") as f:
    json.dump({"timers": timers, "n": n, "compiled": compiled, "methods": methods, "rc": rc, "thread_cpu": thread_cpu,
               "spans": spans}, f)
"""


def _env(cache_dir: str | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as an installed package: bytecode is cached after the first import
    if cache_dir:
        env["NUMBA_CACHE_DIR"] = cache_dir
    return env


def _wall(cmd: list[str], env: dict) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one fresh process."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    err = p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        sys.exit(f"bench_replay: {' '.join(cmd[:3])} ... failed:\n{err.decode()}")
    return wall, usage.ru_utime + usage.ru_stime


def _breakdown(args_cli: list[str], env: dict, tmp: str) -> dict:
    out = os.path.join(tmp, "breakdown.json")
    wall, cpu = _wall([sys.executable, "-c", _CHILD, *args_cli], dict(env, BENCH_REPLAY_OUT=out))
    with open(out) as f:
        acc = json.load(f)
    acc["wall"], acc["cpu"] = wall, cpu
    return acc


def _load() -> str:
    return f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", nargs="?")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--method", default="both")
    ap.add_argument("--cold", action="store_true", help="start from an empty numba cache (NUMBA_CACHE_DIR)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.path
        if path is None:
            sys.path.insert(0, ROOT)
            import sim

            path = os.path.join(tmp, "trial.mcap")
            sim.write_trial(sim.simulate("tokyo-bay", 1), path)
        cache = os.path.join(tmp, "numba-cache") if args.cold else None
        env = _env(cache)
        cli = ["replay", path, "--method", args.method]
        cmd = [sys.executable, "-m", "seatrial", *cli]
        print(f"{path}: seatrial {' '.join(cli[:1] + cli[2:])}")
        if args.cold:  # the breakdown is of the first run, which compiles
            b = _breakdown(cli, env, tmp)
            print(f"first run, empty numba cache:  {b['wall']:6.2f} s wall {b['cpu']:6.2f} s cpu   ({_load()})")
        else:
            _wall(cmd, env)  # a warm-up run: the cache is filled if it was not
        bare = [_wall([sys.executable, "-c", "pass"], env) for _ in range(3)]
        runs = [_wall(cmd, env) for _ in range(args.repeat)]
        walls, cpus = [w for w, _ in runs], [c for _, c in runs]
        print(f"end to end, median of {len(runs)} fresh processes: {statistics.median(walls):6.2f} s wall "
              f"(min {min(walls):.2f}, max {max(walls):.2f}; bar 2 s), {statistics.median(cpus):6.2f} s cpu   ({_load()})")
        print(f"python -c pass:                {statistics.median(w for w, _ in bare):6.2f} s wall "
              f"{statistics.median(c for _, c in bare):6.2f} s cpu")
        if not args.cold:
            b = _breakdown(cli, env, tmp)
        print(f"breakdown of {'the first' if args.cold else 'one more'} run ({b['wall']:.2f} s wall, {b['cpu']:.2f} s cpu, {_load()}), wall / cpu:")
        t = b["timers"]
        rows = [("interpreter start + exit", b["wall"] - t["total"][0], b["cpu"] - t["total"][1])]
        rows += [(label, *t[key]) for key, label in [
            ("imports", "imports (cli, nav.replay, methods)"),
            ("numba_startup", "numba start-up (its contexts)"),
            ("cache_load", f"numba cache loads ({b['n']['cache_load']} functions)"),
            ("compile", f"numba compiles ({len(b['compiled'])} functions)")]]
        rows.append(("replay() (load, methods, evaluation), all numba in", *t["replay"]))
        rows.append(("the rest (output: the table)", t["total"][0] - t["imports"][0] - t["replay"][0],
                     t["total"][1] - t["imports"][1] - t["replay"][1]))
        for label, w, c in rows:
            print(f"  {label:<52} {w:6.2f} s {c:6.2f} s")
        print("  inside replay(), each phase's CPU by thread (s; the reader and Method 2 run in threads of their own,")
        print("  numba's start-up and loads included where they happen) and its wall span (s from the start):")
        for label, by in b["thread_cpu"].items():
            lo, hi = b["spans"][label]
            threads = ", ".join(f"{th} {c:.2f}" for th, c in sorted(by.items()))
            print(f"    {label:<52} {sum(by.values()):5.2f} s cpu ({threads}); {lo:5.2f} to {hi:5.2f} s")
        if b["compiled"]:
            print("  slowest compiles (cpu s, callees included; indented: compiled as a callee):")
            for name, c, d in sorted(b["compiled"], key=lambda x: -x[1])[:12]:
                print(f"    {'  ' * d}{c:6.2f} s  {name}")
        for name, m in b["methods"].items():
            print(f"  {name}: runtime_s reported {m['runtime_s'] or 0:.3f} s, compile_s (apart) {m['compile_s'] or 0:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
