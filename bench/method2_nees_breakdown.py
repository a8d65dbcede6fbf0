"""Method 2's consistency over the outage, state group by state group and quarter hour by quarter hour (issue 10).

    python bench/method2_nees_breakdown.py [--scenario tokyo-bay] [--seeds 1-8] [--variants default,no-dataset-imu,take-held]
        [--set KEY=JSON ...]

For each seed: simulate the trial, replay it through Method 2 (GNSS cut at
the outage start), and print the outage mean NEES of the 9 navigation states
(9 consistent, 27 the issue's bar), the max and final horizontal error, and
the rms normalized error (error over the filter's sd; 1 consistent) of each
state group over each quarter of the outage: tilt (north, east), heading,
horizontal and vertical velocity, horizontal and vertical position. Then the
same over the seeds. The variants, each a way the method could take the
data:

- ``default``: as ``seatrial replay`` runs it;
- ``no-dataset-imu``: the dataset's ``imu_noise`` metadata (its IMU's Allan
  figures, Table 1) left out: Method 2 on its default error model;
- ``take-held``: every DVL record taken, held readings too
  (``dvl_skip_held = false``);
- ``neither``: both of the above.

``--set KEY=JSON`` (repeatable) changes the simulated trial (``sim.simulate``'s
overrides), e.g. ``--set imu.mounting_misalignment_deg=[0,0,0]`` takes one of
the simulator's error sources out: which of them the filter's
over-confidence comes from.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

GROUPS = {"tilt": [0, 1], "heading": [2], "v_h": [3, 4], "v_d": [5], "p_h": [6, 7], "p_d": [8]}
QUARTERS_MIN = [(0, 15), (15, 30), (30, 45), (45, 60)]
VARIANTS = {"default": (True, True), "no-dataset-imu": (False, True), "take-held": (True, False), "neither": (False, False)}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def breakdown(scenario: str, seed: int, dataset_imu: bool, skip_held: bool, overrides: dict | None = None) -> dict:
    """One seed's outage figures: ``nees`` (mean), ``max_m``, ``final_m``, and per group the rms normalized error
    of each quarter of the outage (measured from the outage start, in minutes)."""
    import sim
    from nav.replay import replay

    trial = sim.simulate(scenario, seed, overrides=overrides or None).as_trial()
    if not dataset_imu:
        trial.info.pop("imu_noise", None)
    _, traces, summary = replay(trial, "2", config={"method2": {"dvl_skip_held": skip_held}})
    m, tr = summary["methods"]["method2"], traces["method2"]
    z = tr["consistency/normalized_error"]
    t_min = (np.asarray(z.t_ns) - trial.outage_start_ns) / 60e9
    zv = np.asarray(z.values)
    out = {"nees": m["nees_nav_mean_outage"], "max_m": m["max_horizontal_error_m"],
           "final_m": m["final_horizontal_error_m"], "held": m.get("dvl_held"), "imu_noise": m["imu_noise"]["source"]}
    for g, cols in GROUPS.items():
        out[g] = [float(np.sqrt(np.nanmean(zv[(t_min >= a) & (t_min < b)][:, cols] ** 2))) for a, b in QUARTERS_MIN]
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="tokyo-bay")
    p.add_argument("--seeds", default="1-8")
    p.add_argument("--variants", default="default,no-dataset-imu,take-held")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="a scenario override, e.g. imu.gyro.scale_factor_ppm=[0,0,0] (repeatable)")
    args = p.parse_args()
    overrides = {k: json.loads(v) for k, _, v in (item.partition("=") for item in args.set)}
    seeds = _seeds(args.seeds)
    quarters = "/".join(f"{a}-{b}" for a, b in QUARTERS_MIN)
    print(f"{args.scenario}{' with ' + json.dumps(overrides) if overrides else ''}: rms normalized error per group "
          f"over the outage's minutes {quarters} (1 consistent)")
    for name in args.variants.split(","):
        dataset_imu, skip_held = VARIANTS[name]
        rows = []
        t0, c0 = time.perf_counter(), time.process_time()
        for seed in seeds:
            r = breakdown(args.scenario, seed, dataset_imu, skip_held, overrides)
            rows.append(r)
            print(f"{name:15s} seed {seed:3d}  NEES {r['nees']:5.1f}  max {r['max_m']:6.1f} m  final {r['final_m']:6.1f} m  "
                  + "  ".join(f"{g} " + "/".join(f"{x:.2f}" for x in r[g]) for g in GROUPS), flush=True)
        nees = np.array([r["nees"] for r in rows])
        print(f"{name:15s} {len(rows)} seeds: NEES mean {nees.mean():.1f} worst {nees.max():.1f} (within 27 on "
              f"{int(np.sum(nees <= 27))}), max mean {np.mean([r['max_m'] for r in rows]):.1f} m, final mean "
              f"{np.mean([r['final_m'] for r in rows]):.1f} m; rms over seeds  "
              + "  ".join(f"{g} " + "/".join(f"{x:.2f}" for x in np.sqrt(np.mean([np.square(r[g]) for r in rows], axis=0)))
                          for g in GROUPS)
              + f"  [error model: {rows[0]['imu_noise']}; {time.perf_counter() - t0:.0f} s wall, "
                f"{time.process_time() - c0:.0f} s CPU]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
