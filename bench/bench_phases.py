"""Where a long replay's memory goes: VmRSS sampled every 5 ms through the phases of ``seatrial replay FILES
--method both --json`` (in process: the finishes, the trace builds' parts, the evaluation's parts).

    python bench/bench_phases.py SET_DIR HOURS OUT.json [--tm]     # the first HOURS hourly files of SET_DIR
    SIZES=1 python bench/bench_phases.py ...                        # and each trace's series held in memory

Prints a JSON line per phase (stderr): its start and seconds, VmRSS at entry, exit and its peak within (MB);
with ``--tm`` tracemalloc's figures too (slow). The replay's --json goes to OUT.json (to compare runs).
"""
import contextlib, io, json, os, sys, threading, time, functools

SET, hours, outp = sys.argv[1], int(sys.argv[2]), sys.argv[3]
tm = "--tm" in sys.argv
files = sorted(os.path.join(SET, f) for f in os.listdir(SET) if f.endswith(".mcap"))[:hours]

def rss():
    with open("/proc/self/status") as f:
        for l in f:
            if l.startswith("VmRSS:"):
                return int(l.split()[1]) / 1024

stack = ["start"]
peaks = {}
log = []
lock = threading.Lock()
done = False

def sampler():
    while not done:
        r = rss()
        with lock:
            for p in stack:
                peaks[p] = max(peaks.get(p, 0), r)
        time.sleep(0.005)

if tm:
    import tracemalloc
    tracemalloc.start(8)

def wrap(mod, name, label=None):
    f = getattr(mod, name)
    label = label or f"{mod.__name__}.{name}"
    @functools.wraps(f)
    def g(*a, **k):
        r0 = rss()
        with lock:
            stack.append(label)
            peaks[label] = r0
        if tm:
            c0, _ = tracemalloc.get_traced_memory(); tracemalloc.reset_peak()
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            r1 = rss()
            with lock:
                stack.pop()
                pk = peaks.pop(label)
            ent = {"phase": label, "t0": round(t0 - T0, 2), "s": round(time.perf_counter() - t0, 2), "rss_in": round(r0), "rss_out": round(r1), "rss_peak": round(max(pk, r1))}
            if tm:
                c1, p1 = tracemalloc.get_traced_memory()
                ent.update(tm_in=round(c0 / 2**20), tm_out=round(c1 / 2**20), tm_peak=round(p1 / 2**20))
            log.append(ent)
            print(json.dumps(ent), file=sys.stderr, flush=True)
    setattr(mod, name, g)
    return g

T0 = time.perf_counter()
import numpy as np
from nav import stream_replay, evaluate, method1
from nav.method2 import trace as m2trace
import nav.method2 as m2
wrap(evaluate, "evaluate")
wrap(evaluate, "reference")
wrap(evaluate, "dvl_speed")
wrap(evaluate, "_baseline_errors")
_sp0 = stream_replay._spilled
def _sp(trace, store):
    if os.environ.get("SIZES"):
        from nav.spill import _on_disk
        rows = []
        for k, se in trace.series.items():
            for what, a in (("t", se.t_ns), ("v", se.values)):
                if isinstance(a, np.ndarray) and not _on_disk(a) and a.nbytes > 1e6:
                    rows.append((a.nbytes / 2**20, k, what, id(a)))
        seen = set(); tot = 0
        for mb, k, w, i in sorted(rows, reverse=True):
            if i in seen: continue
            seen.add(i); tot += mb
            print(f"  SIZE {trace.method} {k} {w} {mb:.1f} MB", file=sys.stderr)
        print(f"  SIZE {trace.method} total in memory {tot:.0f} MB", file=sys.stderr)
    return _sp0(trace, store)
stream_replay._spilled = _sp
wrap(stream_replay, "_spilled")
wrap(stream_replay._Kept, "whole", "Kept.whole")
wrap(stream_replay._EvalImu, "stream", "EvalImu.stream")
wrap(stream_replay._Method1, "finish", "M1.finish")
wrap(stream_replay._Method2, "finish", "M2.finish")
wrap(method1, "_assemble") if hasattr(method1, "_assemble") else None
wrap(method1, "_write_trace") if hasattr(method1, "_write_trace") else None
wrap(method1, "_advance")
wrap(m2trace, "build")
for n in ("_solution", "_states", "_dvl", "_attitude", "_summary"):
    wrap(m2trace, n)
if hasattr(m2, "evaluate_consistency"):
    wrap(m2, "evaluate_consistency")
wrap(stream_replay, "_run_blocks")
from seatrial.cli import main
buf = io.StringIO()
th = threading.Thread(target=sampler, daemon=True); th.start()
t0 = time.perf_counter(); c0 = time.process_time()
with contextlib.redirect_stdout(buf):
    rc = main(["replay", *files, "--method", "both", "--json"])
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
done = True
assert rc == 0
open(outp, "w").write(buf.getvalue())
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")) / 1024
print(json.dumps({"hours": hours, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "vmhwm_mb": round(hwm), "load": os.getloadavg()}), file=sys.stderr)
if tm:
    snap = tracemalloc.take_snapshot()
    for s in snap.statistics("lineno")[:15]:
        print("TM-end", s, file=sys.stderr)
