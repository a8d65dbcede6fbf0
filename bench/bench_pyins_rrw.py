"""Benchmark: Method 2 against pyins (PyPI ``python-ins``) over seeds of a bias-random-walk trial.

    python bench/bench_pyins_rrw.py [--scenario tokyo-bay-rrw] [--seeds 1-5] [--duration S] [--json OUT]
                                    [--cache DIR] [--pyins-time-step 1.0] [--method2-only] [--true-init]

The independent simulator's kind of trial (issue 10, sim/scenarios/tokyo-bay-rrw.toml):
a z-gyro bias that wanders by a random walk (no Gauss-Markov), a body-frame
DVL at 1 Hz, 10 minutes of GNSS then 60 without. Both filters get the same
IMU, GNSS (until the outage start) and DVL data, and the same IMU error model:
the one the scenario states (angle and velocity random walk, constant bias
of the stated size, rate random walk), which Method 2 reads as the ``[imu]``
table ``seatrial allan`` writes and pyins as its ``EstimationModel`` (random
constant plus random walk, its only kind). pyins runs
``run_feedback_filter`` with ``Position``, ``NedVelocity`` (antenna lever arm)
and ``BodyVelocity`` (the DVL ping rotated by the mounting and moved to the
IMU with the gyro rate) and gets the *true* initial position, velocity and
attitude (an advantage: Method 2 aligns on GNSS itself). Judged against the
same truth over the outage: one row per seed (max and final horizontal
error of both, Method 2's NEES over the outage and heading error), then
whether Method 2 is ahead on both on every seed.

pyins' speed: its loop does pandas label indexing at every step, about
50 ms a step here, and a step is every measurement time and every
``time_step`` between them (its covariance propagation interval, default
0.1 s). With 5 Hz GNSS and 1 Hz DVL, ``time_step = 1.0`` (its own
parameter, within its documented "should not exceed 1 second") only drops
the steps between 1 Hz DVL pings in the outage: the same filter on the same
data, its strapdown still integrating every increment. On the first 15
minutes of seed 1 the two agree to 0.1 mm (max 5.2634 / 5.2633 m, final
4.0738 / 4.0737 m) and run in 207 s against 703 s (load 5). ``--cache DIR``
keeps pyins' trajectory per seed, keyed by the sha256 of the very inputs it
got (and its settings and version), so it is computed once.

``--method2-only`` runs Method 2 alone (a few seconds a seed, pyins not
needed) and compares it with :data:`PYINS_RECORDED`, pyins' figures on
seeds 1-5 of tokyo-bay-rrw as this bench measured them (pyins is
deterministic on these inputs: they change only with the simulator).
``--true-init`` adds a separately labelled row per seed: Method 2 started
from the true position, velocity and attitude at its alignment sample (what
pyins is given), its own alignment replaced, everything else the same: how
much of a gap the alignment makes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_pyins import _errors, pyins_inputs  # noqa: E402  (the same inputs and error figures as the tokyo-bay comparison)

DEG = np.pi / 180.0

#: pyins' max / final horizontal error over the outage (m) on tokyo-bay-rrw, per seed, as this bench measured
#: them (pyins 1.0.1, ``--pyins-time-step 1.0`` except seed 1 at pyins' default 0.1 s; 400-3,900 s a seed on
#: the shared machine; docs/method2.md, "The bias random walk trial")
PYINS_RECORDED = {1: (331.0, 31.8), 2: (207.2, 178.1), 3: (110.3, 85.5), 4: (259.6, 259.6), 5: (269.6, 158.2)}


def stated_imu_table(scenario) -> dict:
    """The scenario's IMU error model as the ``[imu]`` table of ``seatrial allan`` (what the simulator states:
    the dataset's ``imu_noise`` metadata, ``sim.sensors.imu_noise_table``)."""
    from sim.sensors import imu_noise_table

    return imu_noise_table(scenario.data["imu"])


def run_pyins(trial, seen, t_out, imu_table, time_step: float = 1.0, cache: pathlib.Path | None = None):
    """pyins' INS/DVL feedback filter on the blinded trial: (t_ns, lat, lon) of its trajectory and whether it
    came from ``cache`` (a folder; None: no cache), where it is keyed by the sha256 of pyins' inputs."""
    import pyins
    from pyins import filters, inertial_sensor, measurements

    t0 = int(seen.imu.t_ns[0])
    increments, pva, r_ant, pos, nedv, bodyv = pyins_inputs(trial, seen, t0)
    dvl_sd = float(np.mean(trial.info.get("dvl_error_model", {}).get("noise_mps", [0.11])[:2]))
    path = None
    if cache is not None:
        h = hashlib.sha256()
        for df in (increments, pos, nedv, bodyv):
            h.update(np.ascontiguousarray(df.index.to_numpy(float)).tobytes())
            h.update(np.ascontiguousarray(df.to_numpy(float)).tobytes())
        h.update(pva.to_numpy(float).tobytes())
        h.update(json.dumps([imu_table, r_ant.tolist(), dvl_sd, time_step, getattr(pyins, "__version__", "?")],
                            sort_keys=True).encode())
        path = cache / f"pyins-{h.hexdigest()[:24]}.npz"
        if path.is_file():
            z = np.load(path)
            return z["t_ns"], z["lat_rad"], z["lon_rad"], True
    g, a = imu_table["gyro"], imu_table["accel"]
    gyro_model = inertial_sensor.EstimationModel(
        bias_sd=np.asarray(g["static_bias_deg_s"]) * DEG, noise=np.asarray(g["random_walk_deg_rth"]) * DEG / 60,
        bias_walk=np.asarray(g["rate_random_walk_deg_h_rth"]) * DEG / 3600 / 60)
    accel_model = inertial_sensor.EstimationModel(
        bias_sd=np.asarray(a["static_bias_mps2"]), noise=np.asarray(a["random_walk_mps_rth"]) / 60,
        bias_walk=np.asarray(a["rate_random_walk_mps2_rth"]) / 60)
    meas = [measurements.Position(pos, 0.05, imu_to_antenna_b=r_ant),
            measurements.NedVelocity(nedv, 0.02, imu_to_antenna_b=r_ant),
            measurements.BodyVelocity(bodyv, dvl_sd)]
    res = filters.run_feedback_filter(pva, 1.0, 0.2, 1.0, 5.0, increments, gyro_model=gyro_model,
                                      accel_model=accel_model, measurements=meas, time_step=time_step)
    traj = res.trajectory
    t_py = t0 + np.round(np.asarray(traj.index, float) * 1e9).astype(np.int64)
    lat, lon = np.deg2rad(traj["lat"].to_numpy()), np.deg2rad(traj["lon"].to_numpy())
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, t_ns=t_py, lat_rad=lat, lon_rad=lon)
        tmp.replace(path)
    return t_py, lat, lon, False


def run_method2(seen, t_out, cfg, trial=None):
    """Method 2 on the blinded trial; with ``trial`` (the full one, truth included) it starts from the true
    position, velocity and attitude at its alignment sample instead of its own alignment (``--true-init``)."""
    from nav import method2
    from nav.method2 import runner
    from nav.strapdown import euler_to_quat

    if trial is None:
        return method2.run(seen, t_out, cfg)
    state = runner.init(cfg, seen, t_out)
    tru = trial.truth
    t_ns = state.inp.t0 + int(round(float(state.inp.imu_t[state.al.i0]) * 1e9))
    k = int(np.argmin(np.abs(tru.t_ns - t_ns)))
    nav = state.filt.nav
    nav[0:4] = euler_to_quat(float(tru["roll_rad"][k]), float(tru["pitch_rad"][k]), float(tru["yaw_rad"][k]))
    nav[4:7] = tru["v_n"][k]
    nav[7], nav[8], nav[9] = tru["lat_rad"][k], tru["lon_rad"][k], tru["height_m"][k]
    for block in runner.blocks(state):
        state, _ = runner.step(state, block)
    return runner.finish(state)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="tokyo-bay-rrw")
    p.add_argument("--seeds", default="1-5", help="e.g. 1-5 or 1,3")
    p.add_argument("--duration", type=float, default=None, help="simulate only the first S seconds")
    p.add_argument("--json", default=None, help="write the per-seed rows here")
    p.add_argument("--cache", default=None, help="folder keeping pyins' trajectory per seed (computed once)")
    p.add_argument("--pyins-time-step", type=float, default=1.0,
                   help="pyins' covariance propagation interval, s (its default 0.1; see the docstring)")
    p.add_argument("--method2-only", action="store_true",
                   help="run Method 2 alone and compare with pyins' recorded figures (PYINS_RECORDED)")
    p.add_argument("--true-init", action="store_true",
                   help="add a row per seed: Method 2 started from the true initial state (not the headline)")
    args = p.parse_args()
    try:
        if not args.method2_only:
            import pandas as pd
            import pyins  # noqa: F401
    except ModuleNotFoundError:
        print("pyins is not installed: pip install python-ins (for this benchmark only), or --method2-only")
        return 2
    if not args.method2_only and int(pd.__version__.split(".")[0]) >= 3:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pd.options.future.infer_string = False  # pyins was written for object strings (3x faster)

    import sim
    from nav import method2
    from nav.method2.consistency import evaluate_consistency
    from nav.evaluate import evaluate
    from nav.replay import blind

    if "-" in args.seeds:
        lo, hi = args.seeds.split("-")
        seeds = list(range(int(lo), int(hi) + 1))
    else:
        seeds = [int(s) for s in args.seeds.split(",")]
    if args.method2_only and (args.scenario != "tokyo-bay-rrw" or args.duration is not None):
        print("--method2-only: pyins' recorded figures are of the full tokyo-bay-rrw trial")
        return 2
    scenario = sim.load_scenario(args.scenario)
    table = stated_imu_table(scenario)
    cfg = method2.Method2Config.from_dict({"imu": table})
    print(f"scenario {scenario.name}: both filters get the stated IMU model: gyro ARW {table['gyro']['random_walk_deg_rth']} "
          f"deg/sqrt(h), rate random walk {table['gyro']['rate_random_walk_deg_h_rth']} deg/h/sqrt(h), bias instability "
          f"{table['gyro']['bias_instability_deg_h']} deg/h", flush=True)
    rows = []
    hdr = (f"{'seed':>4s} {'M2 max m':>9s} {'M2 final m':>10s} {'pyins max m':>11s} {'pyins final m':>13s} "
           f"{'M2 NEES/9':>9s} {'M2 hdg err deg':>14s} {'M2 s':>6s} {'pyins s':>7s}  ahead")
    print(hdr, flush=True)
    for seed in seeds:
        trial = sim.simulate(scenario, seed, duration_s=args.duration).as_trial()
        t_out = trial.outage_start_ns
        seen = blind(trial, t_out)
        t = time.perf_counter()
        tr = run_method2(seen, t_out, cfg)
        m2_s = time.perf_counter() - t
        m = evaluate(tr, trial, t_out)
        if seed == seeds[0]:
            print("Method 2's error model (its summary imu_noise):", json.dumps(tr.summary.get("imu_noise")), flush=True)
        c = evaluate_consistency(tr, trial, t_out)
        m2 = _errors(tr["solution/lat_rad"].t_ns, tr["solution/lat_rad"].values, tr["solution/lon_rad"].values, trial, t_out)
        t = time.perf_counter()
        if args.method2_only:
            if seed not in PYINS_RECORDED:
                print(f"{seed:4d} {m2['max']:9.1f} {m2['final']:10.1f}   (no recorded pyins figures for this seed)")
                continue
            py = dict(zip(("max", "final"), PYINS_RECORDED[seed]))
            py_s = float("nan")
        else:
            *py_traj, cached = run_pyins(trial, seen, t_out, table, args.pyins_time_step,
                                         pathlib.Path(args.cache) if args.cache else None)
            py = _errors(*py_traj, trial, t_out)
            py_s = float("nan") if cached else time.perf_counter() - t
        ahead = m2["max"] < py["max"] and m2["final"] < py["final"]
        row = {"seed": seed, "method2_max_m": m2["max"], "method2_final_m": m2["final"], "pyins_max_m": py["max"],
               "pyins_final_m": py["final"], "method2_nees_nav_mean_outage": c.get("nees_nav_mean_outage"),
               "method2_max_heading_error_deg": m["max_heading_error_deg"], "method2_s": m2_s, "pyins_s": py_s,
               "method2_ahead": ahead}
        rows.append(row)
        print(f"{seed:4d} {m2['max']:9.1f} {m2['final']:10.1f} {py['max']:11.1f} {py['final']:13.1f} "
              f"{row['method2_nees_nav_mean_outage'] / 9:9.2f} {m['max_heading_error_deg']:14.2f} {m2_s:6.1f} {py_s:7.1f}  "
              f"{'yes' if ahead else 'NO'}", flush=True)
        if args.true_init:
            tr0 = run_method2(seen, t_out, cfg, trial)
            e0 = _errors(tr0["solution/lat_rad"].t_ns, tr0["solution/lat_rad"].values, tr0["solution/lon_rad"].values,
                         trial, t_out)
            c0 = evaluate_consistency(tr0, trial, t_out)
            row.update({"method2_true_init_max_m": e0["max"], "method2_true_init_final_m": e0["final"],
                        "method2_true_init_nees_nav_mean_outage": c0.get("nees_nav_mean_outage")})
            print(f"  (Method 2 from the true initial state, not the headline: max {e0['max']:.1f} m, final "
                  f"{e0['final']:.1f} m, NEES/9 {c0.get('nees_nav_mean_outage') / 9:.2f})", flush=True)
    if not rows:
        return 0
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("method2_max_m", "method2_final_m", "pyins_max_m", "pyins_final_m")}
    print(f"mean {mean['method2_max_m']:9.1f} {mean['method2_final_m']:10.1f} {mean['pyins_max_m']:11.1f} "
          f"{mean['pyins_final_m']:13.1f}")
    n_ahead = sum(r["method2_ahead"] for r in rows)
    print(f"Method 2 ahead of pyins on max and final error on {n_ahead} of {len(rows)} seeds"
          + (" (pyins: the recorded figures)" if args.method2_only else ""))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
