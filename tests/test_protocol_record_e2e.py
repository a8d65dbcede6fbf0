"""A PD0 DVL and an Xsens IMU recorded end to end: virtual serial devices into `seatrial record`.

The simulator speaks the vendors' own protocols (``wire.dvl_protocol = "pd0"``,
``wire.imu_protocol = "xsens"``) on ptys, beside an NMEA receiver that
disciplines the clock; the recorder finds the decoders in the registry by
the config's ``protocol`` and writes what they decode. Values must come back
to the wire's precision, every byte must be kept raw, and reparse must
reproduce the parsed channels byte for byte.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _recorder_harness import col, read_topics, record_devices, vec  # noqa: E402

import sim  # noqa: E402
from sim.devices import PtyDevice  # noqa: E402

SPEED = 10.0
DURATION_S = 60.0


def test_a_pd0_dvl_and_an_xsens_imu_record_end_to_end(tmp_path):
    result = sim.simulate("tokyo-bay-clean", seed=6, duration_s=DURATION_S,
                          overrides={"wire.dvl_protocol": "pd0", "wire.imu_protocol": "xsens"})
    wire = sim.trial_wire(result)
    devices = {name: PtyDevice(wire[name], name=name, speed=SPEED, directory=str(tmp_path))
               for name in ("gnss", "dvl", "imu")}
    w = result.scenario["wire"]
    config = tmp_path / "trial.toml"
    config.write_text(f"""
[clock]
source = "gnss"
max_drift_ppm = 2e7
max_step_s = 2.0
[devices.gnss]
transport = "serial"
port = "{devices['gnss'].path}"
protocol = "nmea"
latency_s = {w['gnss_latency_s']!r}
[devices.dvl]
transport = "serial"
port = "{devices['dvl'].path}"
protocol = "pd0"
latency_s = {w['dvl_latency_s']!r}
[devices.imu]
transport = "serial"
port = "{devices['imu'].path}"
protocol = "xsens"
rate_hz = 100
""")
    out = tmp_path / "vendors.mcap"
    rc, _, stderr = record_devices(config, out, devices, DURATION_S / SPEED + 30)
    assert rc == 0, stderr.decode()
    topics = read_topics(out)
    for name in ("dvl", "imu"):  # every byte kept
        assert b"".join(m.data for m, _ in topics[f"/raw/{name}"]) == wire[name].data(), name

    # the DVL: one /dvl per ensemble, velocities to PD0's 1 mm/s, in the DVL's own frame
    s = result.streams["dvl"]
    d = topics["/dvl"]
    assert len(d) == len(s["t_ns"])
    lock = s["bottom_lock"]
    np.testing.assert_array_equal(col(d, "bottom_lock"), lock)
    np.testing.assert_allclose(vec(d, "bottom_velocity_d")[lock], s["v_d"][lock], rtol=0, atol=0.0005 + 1e-12)
    t_dvl = col(d, "time_ns")
    assert np.all(np.diff(t_dvl) > 0)
    # timed by receive time less the latency (the PD0 clock is not UTC): within the pty's jitter at 10x
    assert np.median(np.abs(t_dvl - s["t_ns"])) < 50_000_000

    # the IMU: every sample, timed by its own UtcTime, float32 values
    si = result.streams["imu"]
    imu = topics["/imu"]
    assert len(imu) == len(si["t_ns"])
    np.testing.assert_array_equal(col(imu, "time_ns"), si["t_ns"])
    np.testing.assert_allclose(vec(imu, "angular_velocity_b"), si["omega_ib_b"], rtol=2e-7, atol=1e-9)
    np.testing.assert_allclose(vec(imu, "specific_force_b"), si["f_ib_b"], rtol=2e-7, atol=1e-6)

    # reparse finds both decoders in the registry and reproduces the parsed channels byte for byte
    from recorder.reparse import reparse
    from schemas.dataset import DatasetReader

    reparse(out, tmp_path / "again.mcap")

    def parsed(path):
        return [(t, raw.data) for t, _, raw in DatasetReader(path).decoded() if t in ("/dvl", "/imu")]

    assert parsed(out) == parsed(tmp_path / "again.mcap")
