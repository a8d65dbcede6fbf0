"""Benchmark: Method 2 against pyins (PyPI ``python-ins``) on the same simulated trial.

    pip install python-ins        # for this benchmark only, not a seatrial dependency
    python bench/bench_pyins.py [--seed 1] [--duration S] [--heading-aid none]

Both get the same IMU, GNSS (until the outage start) and DVL data of the
default tokyo-bay trial and are judged against the same truth over the
outage. pyins runs ``pyins.filters.run_feedback_filter`` with ``Position``
and ``NedVelocity`` (antenna lever arm) and ``BodyVelocity`` measurements;
pyins has no DVL model, so its body velocity is the DVL ping rotated by the
mounting misalignment and moved to the IMU with the gyro rate
(``v_b = C_bd v_d - omega x r``). pyins gets the *true* initial
position/velocity/attitude (an advantage: Method 2 aligns on GNSS itself),
the same IMU noise model (random-constant bias plus random walk, its only
kind) and the IMU samples as increments (the seatrial sample is the mean over
its interval). With pandas 3 the object-string option pyins was written for
is set (its per-step label indexing is ~3x slower with Arrow strings).
Prints both runtimes and both errors.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _errors(t_ns, lat, lon, trial, outage_ns):
    from nav import earth

    tru = trial.truth
    sel = (t_ns >= outage_ns) & (t_ns <= tru.t_ns[-1])
    t = t_ns[sel]
    tl = np.interp(t, tru.t_ns, tru["lat_rad"])
    to = np.interp(t, tru.t_ns, tru["lon_rad"])
    R_N, R_E = earth.radii(tl)
    dn = (lat[sel] - tl) * R_N
    de = earth.wrap_pi(lon[sel] - to) * R_E * np.cos(tl)
    h = np.hypot(dn, de)
    return {"max": float(h.max()), "p95": float(np.percentile(h, 95)), "final": float(h[-1])}



def pyins_inputs(trial, seen, t0: int):
    """The blinded trial as pyins takes it: (increments, initial PVA from the truth, antenna lever arm,
    GNSS positions, GNSS NED velocities, DVL body velocities at the IMU); times in s from ``t0``."""
    import pandas as pd
    from pyins import strapdown

    from nav.measurements.dvl import misalignment_dcm

    imu = seen.imu
    ts = (imu.t_ns - t0) * 1e-9
    dt = np.diff(ts, prepend=ts[0] - 0.01)
    inc = pd.DataFrame(np.column_stack([imu["omega_ib_b"] * dt[:, None], imu["f_ib_b"] * dt[:, None]]), index=ts,
                       columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    increments = strapdown.compute_increments_from_imu(inc, "increment")
    tru = trial.truth
    k0 = int(np.searchsorted(tru.t_ns, imu.t_ns[0]))
    pva = pd.Series({"lat": np.degrees(tru["lat_rad"][k0]), "lon": np.degrees(tru["lon_rad"][k0]),
                     "alt": tru["height_m"][k0], "VN": tru["v_n"][k0, 0], "VE": tru["v_n"][k0, 1],
                     "VD": tru["v_n"][k0, 2], "roll": np.degrees(tru["roll_rad"][k0]),
                     "pitch": np.degrees(tru["pitch_rad"][k0]), "heading": np.degrees(tru["yaw_rad"][k0]) % 360})
    pva.name = float(ts[0])
    r_ant = np.asarray(trial.mounting["gnss"]["lever_arm_m"], float)
    r_dvl = np.asarray(trial.mounting["dvl"]["lever_arm_m"], float)
    mis = np.deg2rad(np.asarray(trial.mounting["dvl"]["misalignment_deg"], float))
    fix, vel, dvl = seen.gnss_fix, seen.gnss_vel, seen.dvl
    pos = pd.DataFrame({"lat": np.degrees(fix["lat_rad"]), "lon": np.degrees(fix["lon_rad"]), "alt": fix["height_m"]},
                       index=(fix.t_ns - t0) * 1e-9)
    nedv = pd.DataFrame(vel["v_n"], columns=["VN", "VE", "VD"], index=(vel.t_ns - t0) * 1e-9)
    lock = np.asarray(dvl["bottom_lock"], bool) & np.isfinite(dvl["v_d"]).all(axis=1)
    C_bd, _ = misalignment_dcm(*mis)
    v_b = dvl["v_d"][lock] @ C_bd.T
    w_at = np.column_stack([np.interp(dvl.t_ns[lock], imu.t_ns, imu["omega_ib_b"][:, j]) for j in range(3)])
    v_b = v_b - np.cross(w_at, r_dvl)
    bodyv = pd.DataFrame(v_b, columns=["VX", "VY", "VZ"], index=(dvl.t_ns[lock] - t0) * 1e-9)
    return increments, pva, r_ant, pos, nedv, bodyv

def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=None, help="simulate only the first S seconds")
    args = p.parse_args()

    try:
        import pandas as pd
        from pyins import filters, inertial_sensor, measurements
    except ModuleNotFoundError:
        print("pyins is not installed: pip install python-ins (for this benchmark only)")
        return 2
    if int(pd.__version__.split(".")[0]) >= 3:
        # pyins indexes pandas Series by column names at every step; pandas 3's Arrow-backed
        # strings make that ~3x slower. Give pyins the object strings it was written for.
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pd.options.future.infer_string = False

    import sim
    from nav import method2
    from nav.replay import blind

    result = sim.simulate("tokyo-bay", args.seed, duration_s=args.duration)
    trial = result.as_trial()
    t_out = trial.outage_start_ns
    seen = blind(trial, t_out)
    t0 = int(trial.imu.t_ns[0])
    print(f"trial: tokyo-bay seed {args.seed}, {result.duration_s / 60:.0f} min, outage from "
          f"{(t_out - t0) / 60e9:.0f} min, {len(trial.imu)} IMU samples at 100 Hz")

    # ---------------------------------------------------------------- Method 2
    cfg = method2.Method2Config()
    method2.run(seen, t_out, cfg)  # numba: load the compiled code once
    t = time.perf_counter()
    tr = method2.run(seen, t_out, cfg)
    m2_time = time.perf_counter() - t
    m2 = _errors(tr["solution/lat_rad"].t_ns, tr["solution/lat_rad"].values, tr["solution/lon_rad"].values, trial, t_out)

    # ---------------------------------------------------------------- pyins on the same data
    deg = np.pi / 180
    t_prep = time.perf_counter()
    increments, pva, r_ant, pos, nedv, bodyv = pyins_inputs(trial, seen, t0)
    arw = np.asarray(cfg.gyro_arw_deg_rth) * deg / 60
    vrw = np.asarray(cfg.accel_vrw_mps_rth) / 60
    gyro_model = inertial_sensor.EstimationModel(
        bias_sd=np.asarray(cfg.gyro_static_bias_deg_s) * deg, noise=arw,
        bias_walk=np.asarray(cfg.gyro_bias_instability_deg_h) * deg / 3600 * np.sqrt(2 / np.asarray(cfg.gyro_bias_tau_s)))
    accel_model = inertial_sensor.EstimationModel(
        bias_sd=np.asarray(cfg.accel_static_bias_mps2), noise=vrw,
        bias_walk=np.asarray(cfg.accel_bias_instability_mps2) * 3 * np.sqrt(2 / np.asarray(cfg.accel_bias_tau_s)))
    meas = [measurements.Position(pos, 0.05, imu_to_antenna_b=r_ant),
            measurements.NedVelocity(nedv, 0.02, imu_to_antenna_b=r_ant),
            measurements.BodyVelocity(bodyv, 0.11)]
    prep = time.perf_counter() - t_prep
    t = time.perf_counter()
    res = filters.run_feedback_filter(pva, 1.0, 0.2, 1.0, 5.0, increments, gyro_model=gyro_model,
                                      accel_model=accel_model, measurements=meas)
    py_time = time.perf_counter() - t
    traj = res.trajectory
    t_py = t0 + np.round(np.asarray(traj.index, float) * 1e9).astype(np.int64)
    py = _errors(t_py, np.deg2rad(traj["lat"].to_numpy()), np.deg2rad(traj["lon"].to_numpy()), trial, t_out)

    print(f"{'':28s}{'runtime s':>12s}{'max m':>10s}{'p95 m':>10s}{'final m':>10s}")
    print(f"{'Method 2 (seatrial)':28s}{m2_time:12.2f}{m2['max']:10.1f}{m2['p95']:10.1f}{m2['final']:10.1f}")
    print(f"{'pyins run_feedback_filter':28s}{py_time:12.2f}{py['max']:10.1f}{py['p95']:10.1f}{py['final']:10.1f}"
          f"   (+ {prep:.1f} s increments/DataFrames)")
    print(f"speed-up {py_time / m2_time:.0f}x; error ratio (max) {py['max'] / m2['max']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
