"""Decode rate of every registered protocol's decoder on the simulator's own wire output.

    python bench/bench_protocols.py [--seconds 120]

Simulates the default trial, encodes it as each protocol (NMEA GNSS, gyrocompass, FOG and
DVL sentences; IMU frames; u-blox NAV-PVT and ESF-RAW; Septentrio PVTGeodetic and AttEuler),
feeds the bytes to a fresh decoder in 512-byte reads and prints messages per second of CPU.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import sim  # noqa: E402
from recorder import protocols  # noqa: E402
from recorder.protocols import sbf, ubx  # noqa: E402


def _rate(name: str, data: bytes, rate_hz: float = 0.0) -> tuple[int, float]:
    dec = protocols.decoder(name, protocols.Context("dev", rate_hz=rate_hz))
    t0 = time.process_time()
    n = 0
    for i in range(0, len(data), 512):
        n += len(dec.feed(data[i:i + 512], i, 1_603_846_800 * 10**9))
    n += len(dec.flush())
    return n, time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="trial length simulated (s)")
    args = ap.parse_args()
    res = sim.simulate("tokyo-bay", seed=1, duration_s=args.seconds)
    wire = sim.trial_wire(res)
    fix, vel, imu = res.streams["gnss_fix"], res.streams["gnss_vel"], res.streams["imu"]
    lat, lon = np.rad2deg(fix["lat_rad"]), np.rad2deg(fix["lon_rad"])
    cases = {
        "nmea (GNSS: GGA RMC VTG ZDA GST)": ("nmea", wire["gnss"].data(), 0.0),
        "nmea (gyrocompass, FOG, DVL)": ("nmea", wire["gyrocompass"].data() + wire["fog"].data() + wire["dvl"].data(), 0.0),
        "imu-frame": ("imu-frame", wire["imu"].data(), 100.0),
        "ubx NAV-PVT": ("ubx", sim.wire.gnss_ubx_wire(res).data(), 0.0),
        "ubx ESF-RAW (10 samples a frame)": ("ubx", b"".join(
            ubx.esf_raw([(int(k), imu["omega_ib_b"][k], imu["f_ib_b"][k], 25.0) for k in range(j, min(j + 10, len(imu["t_ns"])))])
            for j in range(0, len(imu["t_ns"]), 10)), 0.0),
        "sbf PVTGeodetic + AttEuler": ("sbf", b"".join(
            sbf.pvt_geodetic(int(t), lat[i], lon[i], fix["height_m"][i], fix["geoid_separation_m"][i],
                             vel_ned_mps=vel["v_n"][i]) + sbf.att_euler(int(t), 10.0, 1.0, 2.0)
            for i, t in enumerate(fix["t_ns"])), 0.0),
    }
    for label, (name, data, rate) in cases.items():
        n, cpu = _rate(name, data, rate)
        print(f"{label:36s} {n:7d} messages, {len(data) / 1e6:6.2f} MB in {cpu:6.3f} s CPU: "
              f"{n / cpu:10,.0f} messages/s, {len(data) / cpu / 1e6:6.2f} MB/s")


if __name__ == "__main__":
    main()
