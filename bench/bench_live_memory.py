"""Benchmark: the memory of live navigation (``seatrial record --nav both``) over hours of data (issue 19).

    python bench/bench_live_memory.py --set DIR [--hours 3] [--outage-h H] [--nav both] [--no-integrity]
                                      [--poll 0.05]

The hourly files of ``DIR`` (``trial-000.mcap``, ... as the recorder rotates
them, e.g. a simulated day) are read message by message in log order and
handed to :class:`nav.live.LiveNav` as the recorder's writer loop hands them
over (a poll every ``--poll`` s of data, faster than real time: no sleep),
set up as ``record --nav`` sets it up (warmed up, the set-up frozen, the
integrity monitor on, Method 1's start in a worker thread, the default
``keep_s``/``checkpoint_s``). GNSS is used throughout (``record --nav``
without ``[nav] gnss_until``) unless ``--outage-h H``: GNSS stops being used
H hours into the data (Method 1 then runs from there).

After each hour of data it prints the process's resident memory (RSS,
``/proc/self/status``) and the bytes held by each structure: the live store
(per stream, the arrays' capacity), Method 2's live state (its outputs and
event rows, the complementary rows, the aids' growing buffers, the
checkpoints), Method 1's state (and what it wrote to disk) and the
integrity monitor (numpy arrays reachable from them, each buffer counted
once; the monitor's histories are Python deques, not counted), with the CPU
and wall time.
One process, one core: run it alone.
"""

from __future__ import annotations

import argparse
import gc
import pathlib
import resource
import time

import numpy as np


def rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def array_bytes(obj, seen: set, depth: int = 0) -> int:
    """The bytes of the numpy buffers reachable from ``obj`` (each base buffer once), a bounded walk."""
    if depth > 8:
        return 0
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if id(base) in seen:
            return 0
        seen.add(id(base))
        return int(base.nbytes) if base.dtype != object else sum(array_bytes(x, seen, depth + 1) for x in obj.flat)
    if isinstance(obj, (str, bytes, int, float, bool, type(None), type)) or callable(obj) and not hasattr(obj, "__dict__"):
        return 0
    if isinstance(obj, dict):
        return sum(array_bytes(v, seen, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return sum(array_bytes(v, seen, depth + 1) for v in obj)
    d = getattr(obj, "__dict__", None)
    if d is None and hasattr(obj, "__slots__"):
        d = {s: getattr(obj, s, None) for s in obj.__slots__}
    if d is None and hasattr(obj, "_fields"):
        return sum(array_bytes(v, seen, depth + 1) for v in obj)
    if d is None:
        return 0
    return sum(array_bytes(v, seen, depth + 1) for k, v in d.items() if not k.startswith("__"))


def structures(nav) -> dict:
    """Bytes held per structure (MB), the store first (its buffers are then not counted again)."""
    seen: set = set()
    mb = 1 / 2**20
    out = {}
    store = nav.store
    out["store"] = sum(array_bytes(c.buf, seen) for cols in store.cols.values() for c in cols.values()) * mb
    out["store/imu"] = sum(c.buf.nbytes for c in store.cols.get("imu", {}).values()) * mb
    m2 = nav.runners.get("method2")
    if m2 is not None and m2.state is not None:
        st = m2.state
        s2 = set(seen)
        out["m2/outputs+events"] = (array_bytes(st.outputs, s2) + array_bytes(st.block_events, s2)) * mb
        out["m2/cf_parts"] = array_bytes(st.cf_parts, s2) * mb
        out["m2/aids+times"] = (array_bytes(st.aids, s2) + array_bytes(st.kind_t, s2)
                                + array_bytes(st.live_grow, s2)) * mb
        out["m2/state"] = array_bytes(st, s2) * mb
        out["m2/checkpoints"] = array_bytes(m2.checkpoints, s2) * mb
        out["m2/checkpoint count"] = len(m2.checkpoints)
    m1 = nav.runners.get("method1")
    if m1 is not None and m1.state is not None:
        out["m1/state"] = array_bytes(m1.state, set(seen)) * mb
        spill = getattr(m1.state, "store", None)
        if spill is not None:
            out["m1/on disk"] = spill.bytes_written * mb
    if nav.guard is not None:
        out["monitor"] = array_bytes({k: v for k, v in vars(nav.guard).items() if k != "nav"}, set(seen)) * mb
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", required=True, help="a directory of hourly MCAP files (trial-000.mcap, ...)")
    p.add_argument("--hours", type=float, default=3.0, help="hours of data to feed")
    p.add_argument("--outage-h", type=float, default=None, help="GNSS not used from this many hours in")
    p.add_argument("--nav", default="both")
    p.add_argument("--poll", type=float, default=0.05, help="data seconds between polls")
    p.add_argument("--no-integrity", action="store_true")
    args = p.parse_args()

    from nav.dataset import load
    from nav.live import LiveNav, freeze_setup, warm_up
    from schemas.dataset import DatasetReader

    files = sorted(pathlib.Path(args.set).glob("*.mcap"))
    if not files:
        raise SystemExit(f"no .mcap in {args.set}")
    print(f"warm-up: {warm_up(args.nav):.1f} s")
    first = load(files[0], streams=("imu",))
    t0 = int(first.imu.t_ns[0])
    info = first.info
    del first
    guard = None
    if not args.no_integrity:
        from nav.integrity.live import LiveIntegrity

        guard = LiveIntegrity(say=lambda line: print(f"  monitor: {line}"))
    until = None if args.outage_h is None else t0 + int(args.outage_h * 3600e9)
    nav = LiveNav(args.nav, info, gnss_until=until, on_block=guard, background_start=True)
    nav.guard = guard
    if guard is not None:
        guard.nav = nav
    print(f"set-up frozen: {freeze_setup()} objects; RSS {rss_mb():.0f} MB before the data")
    step = int(args.poll * 1e9)
    end_ns = t0 + int(args.hours * 3600e9)
    next_report = t0 + int(3600e9)
    last = None
    c0, w0 = time.process_time(), time.perf_counter()
    n_messages = 0
    print("hours fed | RSS MB | store MB (imu) | m2 outputs+events / cf / aids+times / state / checkpoints MB "
          "| m1 state MB | monitor MB (its numpy arrays) | CPU s | wall s")

    def report(h: float) -> None:
        gc.collect()
        s = structures(nav)
        m2 = (f"{s['m2/outputs+events']:.1f} / {s['m2/cf_parts']:.1f} / {s['m2/aids+times']:.1f} / "
              f"{s['m2/state']:.1f} / {s['m2/checkpoints']:.1f} ({s['m2/checkpoint count']})"
              if "m2/state" in s else "-")
        m1 = f"{s['m1/state']:.1f}" if "m1/state" in s else "-"
        if "m1/on disk" in s:
            m1 += f" ({s['m1/on disk']:.1f} on disk)"
        mon = f"{s['monitor']:.1f}" if "monitor" in s else "-"
        print(f"{h:5.2f} | {rss_mb():6.0f} | {s['store']:.1f} ({s['store/imu']:.1f}) | {m2} | {m1} | {mon} | "
              f"{time.process_time() - c0:.0f} | {time.perf_counter() - w0:.0f}", flush=True)

    done = False
    for path in files:
        for topic, m, raw in DatasetReader(path).decoded():
            n_messages += 1
            nav.add(topic, m, raw.log_time)
            if topic != "/imu" or (last is not None and m.time_ns - last < step):
                continue
            last = m.time_ns
            nav.poll()
            if m.time_ns >= next_report:
                report((m.time_ns - t0) / 3600e9)
                next_report += int(3600e9)
            if m.time_ns >= end_ns:
                done = True
                break
        if done:
            break
    nav.finish()
    report((nav.newest_imu_ns - t0) / 3600e9)
    print(f"finished: {n_messages} messages; errors {nav.errors or 'none'}; late rows {nav.store.late}; "
          f"rewinds {nav.rewinds}; alarms {len(guard.alarms) if guard else '-'}; "
          f"notes {getattr(nav, 'notes', [])}; peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
