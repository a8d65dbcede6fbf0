"""GNSS integrity monitor over seeds: detection delays, false alarms, and what the alarm's outage start costs.

    python bench/bench_integrity.py --seeds 1-20            # every scenario, Method 2 for the position error
    python bench/bench_integrity.py --seeds 1-3 --scenarios tokyo-bay-spoof-drift --no-nav

For each seed, sequentially (one process; the machine is shared):

- the clean trials (tokyo-bay, tokyo-bay-clean): every alarm over the whole
  trial is a false alarm (the monitor runs on all of GNSS, the marked outage
  is not used); they carry GSV (C/N0) as tokyo-bay-jamming does, unless
  ``--no-gsv`` (which also keeps it from the jamming trials);
- the attack trials (tokyo-bay-spoof-step, -spoof-drift, -time-jump,
  -jamming): the detection delay (first alarm at or after the attack's
  start, from the attack's truth in the trial), where its evidence began
  against the attack's start, alarms before the attack (false), and, unless
  ``--no-nav``, Method 2's horizontal error at the trial's end (60 to 62
  minutes of attack) with the outage from the alarm's evidence start against
  the outage marked at the attack's true start, and (``--early-s``, 2 s by
  default) with the outage that long before the true start: a cut that uses
  no attacked fix by construction, whose difference from the true start's is
  Method 2's own sensitivity to the cut instant (the comparison's noise floor);
- (``--floor``, default -5,-2,-1,1,2,5 s) the noise floor measured: the same
  seed's trial without the attack (``attack.kind = "none"``: the same
  honest data throughout, before and after the attack's start), Method 2's
  final error with the outage at the attack's start moved by each offset,
  against the one at the start (signed and absolute, over the seeds);
- the alarm's outage split in two: on the honest trial, the outage at the
  alarm's evidence start against the one at the attack's start ("cut
  instant": what moving an honest cut there costs, the floor's kind of
  difference) and, on the attack trial against the honest one, both at the
  alarm's evidence start ("attack": what the attacked fixes used before the
  outage cost; exactly 0 when none was used, the data before the cut being
  the same); and the attacked fixes used (the attack trial's fixes that are
  not the honest trial's, before the outage start), with the largest of
  their position offsets from the honest fixes of their time.

The bars (issue 17): drift delay <= 60 s, step delay <= 2 s, no false alarm
on any clean seed, the error with the alarm's outage no worse than with the
true start's (tolerance: --tolerance-m + --tolerance-rel, default 1 m + 2 %:
Method 2's final error moves by that much when its outage starts a few
seconds earlier or later, e.g. 332.9 m against 338.6 m for a start 2.4 s
earlier on tokyo-bay-spoof-drift seed 2). A per-seed table, then the
summary with PASS/FAIL per bar.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

CLEAN = ("tokyo-bay", "tokyo-bay-clean")
ATTACKS = ("tokyo-bay-spoof-step", "tokyo-bay-spoof-drift", "tokyo-bay-time-jump", "tokyo-bay-jamming")
BARS_S = {"tokyo-bay-spoof-step": 2.0, "tokyo-bay-spoof-drift": 60.0}


def seeds_of(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def final_error(trial, outage_start_ns: int) -> float:
    from nav.replay import replay

    _, _, summary = replay(trial, "method2", outage_start=(outage_start_ns - trial.start_ns) / 1e9)
    return float(summary["methods"]["method2"]["final_horizontal_error_m"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1-20")
    p.add_argument("--scenarios", default=",".join(ATTACKS + CLEAN))
    p.add_argument("--no-nav", action="store_true", help="skip the Method 2 position-error comparison")
    p.add_argument("--tolerance-m", type=float, default=1.0)
    p.add_argument("--tolerance-rel", type=float, default=0.02)
    p.add_argument("--early-s", type=float, default=2.0,
                   help="also the error with the outage this long before the attack's true start (no attacked fix "
                        "used, by construction): Method 2's own sensitivity to the cut instant, the comparison's noise "
                        "floor (0: not run)")
    p.add_argument("--floor", default="-5,-2,-1,1,2,5",
                   help="offsets (s) of the outage from the attack's start on the trial without the attack: the noise "
                        "floor of the comparison (empty: not run)")
    p.add_argument("--json", default=None, help="write the per-seed rows (with the floor's errors) to this file")
    p.add_argument("--no-gsv", action="store_true",
                   help="no GSV (C/N0) for the monitor; by default the clean trials carry it too (gnss.gsv_rate_hz = 1)")
    args = p.parse_args(argv)

    import sim
    from nav.integrity.offline import run, sim_gnss, sim_gsv

    seeds = seeds_of(args.seeds)
    scenarios = [s for s in args.scenarios.split(",") if s]
    offsets = [float(x) for x in args.floor.split(",") if x.strip()]
    honest_cache: dict = {}      # (seed, start_ns) -> (honest trial's gnss_fix, {offset s: final error m})
    honest_trial: dict = {}      # the last honest trial simulated, by the same key

    def honest(sc, seed, start_ns):
        """The seed's trial without the attack: its fixes, and the final error for the outage at start + each offset
        (and at the start: offset 0). The attack scenarios differ only in their [attack]: one run serves all."""
        key = (seed, int(start_ns))
        if key not in honest_cache:
            h = sim.simulate(sc, seed=seed, overrides={"attack.kind": "none"}).as_trial()
            errs = {d: final_error(h, int(start_ns) + int(round(d * 1e9))) for d in [0.0] + offsets} if offsets else {}
            honest_cache[key] = (h.gnss_fix, errs)
            honest_trial.clear()          # one kept (the scenarios of a seed come one after the other per scenario)
            honest_trial[key] = h
        return honest_cache[key]

    def attacked_used(fix, honest_fix, cut_ns):
        """The attack trial's fixes before ``cut_ns`` that are not the honest trial's (time, position): how many,
        and the largest horizontal distance of theirs from the honest fix of the same time (m, NaN: none)."""
        t, ht = np.asarray(fix.t_ns), np.asarray(honest_fix.t_ns)
        k = np.clip(np.searchsorted(ht, t), 0, len(ht) - 1)
        same_t = ht[k] == t
        dn = (np.asarray(fix["lat_rad"]) - np.asarray(honest_fix["lat_rad"])[k]) * 6.371e6
        de = (np.asarray(fix["lon_rad"]) - np.asarray(honest_fix["lon_rad"])[k]) * 6.371e6 * np.cos(np.asarray(fix["lat_rad"]))
        d = np.hypot(dn, de)
        bad = ~(same_t & (d == 0)) & (t < cut_ns)
        moved = d[bad & same_t]
        return int(bad.sum()), float(moved.max()) if len(moved) else float("nan")

    def cut_cost(r):
        """Honest trial: the outage at the alarm's start less the one at the attack's start (m); None: not run."""
        return None if r.get("err_h_alarm") is None else r["err_h_alarm"] - r["honest"][0.0]

    def attack_cost(r):
        """The alarm's outage on the attack trial less the same outage on the honest trial (m); None: not run."""
        return None if r.get("err_h_alarm") is None else r["err_alarm"] - r["err_h_alarm"]

    rows = []
    print(f"{'scenario':24s} {'seed':>4s} {'alarms':>6s} {'false':>5s} {'first':>9s} {'delay s':>8s} {'start-attack s':>14s} "
          f"{'err alarm m':>11s} {'err truth m':>11s} {'err early m':>11s} {'cut m':>6s} {'attack m':>8s} {'used':>4s} {'wall s':>6s}",
          flush=True)
    for sc in scenarios:
        for seed in seeds:
            t0 = time.perf_counter()
            gsv_on = not args.no_gsv and sc in CLEAN
            r = sim.simulate(sc, seed=seed, overrides={"gnss.gsv_rate_hz": 1.0} if gsv_on else None)
            trial = r.as_trial()
            res = run(trial, gnss=sim_gnss(r), gsv=None if args.no_gsv else sim_gsv(r))
            s = res.summary()
            attack = s.get("attack")
            row = {"scenario": sc, "seed": seed, "alarms": len(res.alarms), "first": res.alarms[0].kind if res.alarms else "-"}
            if attack is None:
                row["false"] = len(res.alarms)
                row["delay"] = row["start_off"] = None
            else:
                row["false"] = s["false_alarms"]
                row["delay"] = s["detection_delay_s"]
                row["start_off"] = s["evidence_start_offset_s"]
            row["err_alarm"] = row["err_truth"] = row["err_early"] = row["err_h_alarm"] = None
            row["used"], row["used_m"] = None, None
            if attack is not None and not args.no_nav and res.alarms:
                hit = next(a for a in res.alarms if a.detected_ns >= attack["start_ns"]) if row["delay"] is not None else None
                start = res.alarms[0].start_ns  # what `replay --integrity` uses: the first alarm's evidence start
                if hit is not None:
                    row["err_alarm"] = final_error(trial, start)
                    row["err_truth"] = final_error(trial, int(attack["start_ns"]))
                    if args.early_s > 0:
                        row["err_early"] = final_error(trial, int(attack["start_ns"]) - int(args.early_s * 1e9))
                    hfix, herr = honest(sc, seed, attack["start_ns"])
                    row["used"], row["used_m"] = attacked_used(trial.gnss_fix, hfix, start)
                    if herr:
                        row["honest"] = herr
                        key = (seed, int(attack["start_ns"]))
                        if key not in honest_trial:     # simulated again (one kept at a time: memory)
                            honest_trial.clear()
                            honest_trial[key] = sim.simulate(sc, seed=seed, overrides={"attack.kind": "none"}).as_trial()
                        row["err_h_alarm"] = final_error(honest_trial[key], start)
            row["wall"] = time.perf_counter() - t0
            rows.append(row)
            f = lambda v, fmt: "-" if v is None else fmt.format(v)  # noqa: E731
            print(f"{sc:24s} {seed:4d} {row['alarms']:6d} {row['false']:5d} {row['first']:>9s} {f(row['delay'], '{:8.2f}'):>8s} "
                  f"{f(row['start_off'], '{:+14.2f}'):>14s} {f(row['err_alarm'], '{:11.1f}'):>11s} "
                  f"{f(row['err_truth'], '{:11.1f}'):>11s} {f(row['err_early'], '{:11.1f}'):>11s} "
                  f"{f(cut_cost(row), '{:+6.1f}'):>6s} {f(attack_cost(row), '{:+8.2f}'):>8s} "
                  f"{f(row['used'], '{:4d}'):>4s} {row['wall']:6.1f}",
                  flush=True)

    print("\nsummary")
    ok_all = True
    clean = [r for r in rows if r["scenario"] in CLEAN]
    if clean:
        n_false = sum(r["false"] for r in clean)
        ok = n_false == 0
        ok_all &= ok
        print(f"  clean trials: {len(clean)}, false alarms over whole trials: {n_false}  {'PASS' if ok else 'FAIL'} (bar 0)")
    for sc in ATTACKS:
        rs = [r for r in rows if r["scenario"] == sc]
        if not rs:
            continue
        d = np.array([np.inf if r["delay"] is None else r["delay"] for r in rs])
        missed = int(np.sum(~np.isfinite(d)))
        fin = d[np.isfinite(d)]
        false = sum(r["false"] for r in rs)
        line = (f"  {sc}: detected {len(fin)}/{len(rs)}, delay median {np.median(fin) if len(fin) else float('nan'):.2f} s, "
                f"max {np.max(d):.2f} s; false alarms before the attack {false}")
        bar = BARS_S.get(sc)
        if bar is not None:
            ok = missed == 0 and np.max(d) <= bar and false == 0
            ok_all &= ok
            line += f"  {'PASS' if ok else 'FAIL'} (bar {bar:g} s)"
        print(line)
        errs = [(r["err_alarm"], r["err_truth"]) for r in rs if r["err_alarm"] is not None]
        if errs:
            ea, et = np.array(errs).T
            worse = int(np.sum(ea > et * (1.0 + args.tolerance_rel) + args.tolerance_m))
            before = sum(1 for r in rs if r["err_alarm"] is not None and r["start_off"] is not None and r["start_off"] <= 0)
            ok = worse == 0 and len(errs) == len(rs)
            ok_all &= ok
            print(f"    Method 2 final error, outage from the alarm: median {np.median(ea):.1f} m, max {np.max(ea):.1f} m; "
                  f"from the attack's true start: median {np.median(et):.1f} m, max {np.max(et):.1f} m; "
                  f"difference median {np.median(ea - et):+.1f} m, mean {np.mean(ea - et):+.1f} m; "
                  f"worse by more than {args.tolerance_m:g} m + {100 * args.tolerance_rel:g} % on {worse}/{len(errs)} seeds "
                  f"({before} seeds cut before the attack began: no attacked GNSS used)  {'PASS' if ok else 'FAIL'}")
            early = [(r["err_early"], r["err_truth"]) for r in rs if r["err_early"] is not None]
            if early:
                ee, et2 = np.array(early).T
                worse_e = int(np.sum(ee > et2 * (1.0 + args.tolerance_rel) + args.tolerance_m))
                print(f"    the same comparison for the outage {args.early_s:g} s before the true start (no attacked fix "
                      f"used): |difference| median {np.median(np.abs(ee - et2)):.1f} m, max {np.max(np.abs(ee - et2)):.1f} m; "
                      f"worse by more than the tolerance on {worse_e}/{len(early)} seeds (Method 2's sensitivity to the "
                      f"cut instant)")
            fl = [r for r in rs if r.get("err_h_alarm") is not None]
            if fl:
                cc = np.array([cut_cost(r) for r in fl])
                ac = np.array([attack_cost(r) for r in fl])
                off = np.array([r["start_off"] for r in fl])
                used = [(r["seed"], r["used"], r["used_m"]) for r in fl if r["used"]]
                print(f"    split (on the trial without the attack): the cut instant (outage at the alarm's start against "
                      f"at the attack's, {off.min():+.1f} to {off.max():+.1f} s) {np.mean(cc):+.1f} m mean, median "
                      f"{np.median(cc):+.1f}, {cc.min():+.1f} to {cc.max():+.1f} m; the attacked fixes used "
                      f"{np.mean(ac):+.2f} m mean, {ac.min():+.2f} to {ac.max():+.2f} m (0 on {int(np.sum(ac == 0))}/"
                      f"{len(ac)} seeds); attacked fixes used before the alarm's outage: "
                      f"{', '.join(f'seed {a}: {b} ({c:.3f} m off)' for a, b, c in used) or 'none'}")
    if honest_cache and offsets:
        errs = [e for _, e in honest_cache.values()]
        parts = []
        for d in offsets:
            v = np.array([e[d] - e[0.0] for e in errs])
            parts.append(f"{d:+g} s: mean {np.mean(v):+.1f}, |d| median {np.median(np.abs(v)):.1f}, p90 "
                         f"{np.percentile(np.abs(v), 90):.1f}, max {np.abs(v).max():.1f} m")
        print(f"  noise floor over {len(errs)} seeds (the trial without the attack, the outage at the attack's start "
              f"moved by the offset, final error less the one at the start): " + "; ".join(parts))
    if args.json:
        import json

        with open(args.json, "w") as fh:
            json.dump([{k: ({str(d): e for d, e in v.items()} if isinstance(v, dict) else v) for k, v in r.items()}
                       for r in rows], fh, indent=1)
    print(f"  overall: {'PASS' if ok_all else 'FAIL'}")
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
