"""Benchmark: live navigation (``seatrial record --nav both``) on a 100 Hz trial: lag and CPU.

    python bench/bench_live_nav.py [--duration 1800] [--outage 900] [--seed 1] [--nav both] [--cut-back 60]
                                   [--no-integrity] [--holdback 0.2] [--poll 0.05] [--inline-start]

The simulated tokyo-bay-clean trial is written to MCAP and its messages are
handed to :class:`nav.live.LiveNav` in file order, as the recorder's writer
loop hands them over, with a poll every ``--poll`` s of data (the writer loop
looks up about every 50 ms). As ``seatrial record --nav`` runs it: the
methods warmed up and the set-up frozen (:func:`nav.live.freeze_setup`)
before the first message, the GNSS integrity monitor on every poll
(``[nav] integrity = true``, the default; ``--no-integrity``: without), the
messages read from the file one by one (the process holds what a recording
holds, not the whole file: the full garbage collections walk what it holds). GNSS stops being used at ``--outage`` s
(``[nav] gnss_until``); with ``--cut-back S`` it is instead cut by
``cut_gnss_from`` S seconds in the past when the data reach ``--outage`` s
(the integrity monitor's way: a rewind and a re-run).
Method 1's start (its initialisation on the GNSS leg) runs in a worker thread
as ``record --nav`` runs it (``LiveNav(background_start=True)``); while it
runs the messages are handed over at real time (a poll every ``--poll`` s of
wall time), as the devices would give them, not as fast as the file reads.
``--inline-start``: the start within the poll that reaches the outage start
(as before).

Lag of a method after each poll, behind the newest IMU sample handed over:
the newest IMU time less the newest solution time given out (and, "data
taken", less the data time the method has stepped to), plus the poll's wall
time (the newest sample waits that long while the methods run). This
holds while the methods keep up with real time: the CPU figure, the methods'
CPU seconds per second of data, says they do by how much. Method 1 gives no
solution before the outage start, and its final rows wait for the next DVL
ping (its stated latency, ``nav.method1.latency_ns``); its provisional rows
(``/nav/method1/provisional``, the crew's current position: NMEA, the Rerun
marker, the status line) are measured the same way, and held against the
final row of their time once it comes ("off the final").
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1800.0)
    p.add_argument("--outage", type=float, default=900.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--nav", default="both")
    p.add_argument("--poll", type=float, default=0.05, help="data seconds between polls")
    p.add_argument("--holdback", type=float, default=0.2)
    p.add_argument("--cut-back", type=float, default=None)
    p.add_argument("--no-integrity", action="store_true", help="without the GNSS integrity monitor")
    p.add_argument("--inline-start", action="store_true", help="Method 1's start within the poll, not in a worker")
    args = p.parse_args()

    import gc

    import numpy as np

    import sim
    from nav.dataset import load
    from nav.live import LiveNav, freeze_setup, warm_up
    from schemas.dataset import DatasetReader

    t = time.perf_counter()
    result = sim.simulate("tokyo-bay-clean", args.seed, duration_s=args.duration)
    path = pathlib.Path(tempfile.mkdtemp()) / "bench_live.mcap"
    sim.write_trial(result, path)
    print(f"simulated and wrote {args.duration / 60:.0f} min (seed {args.seed}) in {time.perf_counter() - t:.1f} s")
    print(f"warm-up (as seatrial record --nav does before recording): {warm_up(args.nav):.1f} s")
    imu_only = load(path, streams=("imu",))
    t0 = int(imu_only.imu.t_ns[0])
    until = None if args.cut_back else float(args.outage)
    cut = {"done": False}
    nav = guard = None
    if not args.no_integrity:
        from nav.integrity.live import LiveIntegrity

        guard = LiveIntegrity(say=lambda line: print(f"  monitor: {line}"))

    def monitor(block):
        if guard is not None:
            guard(block)
        if args.cut_back and not cut["done"] and block.end_ns >= t0 + args.outage * 1e9:
            cut["done"] = True
            nav.cut_gnss_from(int(block.end_ns - args.cut_back * 1e9))

    if guard is not None:
        monitor.tap = guard.tap
    nav = LiveNav(args.nav, imu_only.info, gnss_until=until, holdback_s=args.holdback,
                  on_block=monitor if (args.cut_back or guard is not None) else None,
                  background_start=not args.inline_start)
    nav.guard = guard
    if guard is not None:
        guard.nav = nav
    del imu_only
    print(f"set-up frozen (nav.live.freeze_setup): {freeze_setup()} objects")
    full_gc: list = []          # (seconds, data time s) of each full collection
    gc_t = [0.0, 0.0]

    def on_gc(phase, info):
        if info["generation"] != 2:
            return
        if phase == "start":
            gc_t[0] = time.perf_counter()
        else:
            full_gc.append((time.perf_counter() - gc_t[0], gc_t[1]))

    gc.callbacks.append(on_gc)
    n_messages = 0
    lags: dict[str, list] = {n: [] for n in nav.runners}
    taken: dict[str, list] = {n: [] for n in nav.runners}
    newest_sol: dict[str, int] = {}
    prov_lags: dict[str, list] = {n: [] for n in nav.runners}
    newest_prov: dict[str, int] = {}
    prov_rows: dict[str, dict] = {n: {} for n in nav.runners}     # time -> (lat, lon) deg
    final_rows: dict[str, dict] = {n: {} for n in nav.runners}
    polls, poll_wall = 0, []
    step = int(args.poll * 1e9)
    last = None
    m1 = nav.runners.get("method1")
    w_last = wall0 = time.perf_counter()
    for topic, m, raw in DatasetReader(path).decoded():
        n_messages += 1
        nav.add(topic, m, raw.log_time)
        if topic != "/imu" or (last is not None and m.time_ns - last < step):
            continue
        last = m.time_ns
        gc_t[1] = (m.time_ns - t0) / 1e9
        if m1 is not None and m1.starting():    # real time while the worker runs: the data come as devices give them
            time.sleep(max(0.0, args.poll - (time.perf_counter() - w_last)))
        w = w_last = time.perf_counter()
        out = nav.poll()
        dw = time.perf_counter() - w
        poll_wall.append((dw, (m.time_ns - t0) / 1e9))
        polls += 1
        for tp, msg in out:
            if tp.startswith("/nav/"):
                name = tp.split("/")[2]
                kind = tp.split("/")[3]
                (newest_prov if kind == "provisional" else newest_sol)[name] = msg.time_ns
                (prov_rows if kind == "provisional" else final_rows)[name][msg.time_ns] = (msg.latitude_deg,
                                                                                           msg.longitude_deg)
        for name in lags:
            t_taken = nav.taken_ns(name)
            if t_taken is not None:
                taken[name].append((nav.newest_imu_ns - t_taken) / 1e9 + dw)
            if name in newest_sol:
                lags[name].append((nav.newest_imu_ns - newest_sol[name]) / 1e9 + dw)
            if name in newest_prov:
                prov_lags[name].append((nav.newest_imu_ns - newest_prov[name]) / 1e9 + dw)
    for tp, msg in nav.finish():
        if tp.startswith("/nav/") and tp.endswith("/solution"):
            final_rows[tp.split("/")[2]][msg.time_ns] = (msg.latitude_deg, msg.longitude_deg)
    wall = time.perf_counter() - wall0
    data_s = (nav.newest_imu_ns - t0) / 1e9
    print(f"{polls} polls over {data_s:.0f} s of data ({n_messages} messages), holdback {args.holdback:g} s, "
          f"poll every {args.poll:g} s of data")
    for name, v in lags.items():
        if not v:
            print(f"  {name}: no solution")
            continue
        v, k = np.array(v), np.array(taken[name])
        print(f"  {name}: final rows' lag behind the newest IMU sample: median {np.median(v):.3f} s, p99 "
              f"{np.percentile(v, 99):.3f} s, max {v.max():.3f} s ({len(v)} polls with a solution); "
              f"data taken: median {np.median(k):.3f} s, p99 {np.percentile(k, 99):.3f} s, max {k.max():.3f} s")
        pv = np.array(prov_lags[name])
        if not len(pv):
            print(f"  {name}: provisional rows: none (its final rows are its current position)")
            continue
        both = sorted(set(prov_rows[name]) & set(final_rows[name]))
        a = np.radians([prov_rows[name][t] for t in both])
        b = np.radians([final_rows[name][t] for t in both])
        off = np.hypot((a[:, 0] - b[:, 0]) * 6.371e6, (a[:, 1] - b[:, 1]) * 6.371e6 * np.cos(b[:, 0]))
        print(f"  {name}: provisional rows' lag: median {np.median(pv):.3f} s, p99 {np.percentile(pv, 99):.3f} s, "
              f"max {pv.max():.3f} s ({len(pv)} polls); off the final row of their time: median "
              f"{np.median(off):.3f} m, p99 {np.percentile(off, 99):.3f} m, max {off.max():.3f} m ({len(off)} rows)")
    pw, at = np.array(poll_wall).T
    print(f"  poll wall time: median {np.median(pw) * 1e3:.2f} ms, p99 {np.percentile(pw, 99) * 1e3:.1f} ms, "
          f"max {pw.max() * 1e3:.0f} ms (at {at[np.argmax(pw)]:.1f} s of data; the outage start: "
          f"{args.outage:g} s)")
    print(f"  CPU of the navigation: {nav.cpu_s:.1f} s for {data_s:.0f} s of data = {100 * nav.cpu_s / data_s:.1f} % "
          f"of one core at real time (the whole loop, decoding the file included: {wall:.1f} s wall)")
    gc.callbacks.remove(on_gc)
    if full_gc:
        g = np.array(full_gc)
        print(f"  full garbage collections: {len(g)}, longest {g[:, 0].max() * 1e3:.0f} ms (at {g[np.argmax(g[:, 0]), 1]:.1f}"
              f" s of data), {g[:, 0].sum():.2f} s in all")
    else:
        print("  full garbage collections: none")
    if guard is not None:
        print(f"  integrity monitor: {len(guard.alarms)} alarms{'' if not nav.monitor_error else ', ' + nav.monitor_error}")
    if m1 is not None:
        print(f"  method1 start: {'within the poll' if args.inline_start else 'in a worker thread'}"
              f"{'' if args.inline_start else f', {m1.starts_in_thread} workers, {m1.start_wall_s:.3f} s wall in all'}")
    print(f"  errors: {nav.errors or 'none'}; late rows: {nav.store.late}; rewinds: {nav.rewinds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
