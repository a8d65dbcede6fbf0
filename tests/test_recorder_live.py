"""`seatrial record --rerun`: the live data reaches viz.live's logger (here into an .rrd file)."""

from __future__ import annotations

import pathlib
import sys
from collections import defaultdict

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _recorder_harness import free_udp_port, read_topics, start_recorder, wait_connected

import sim
from sim.devices import UdpDevice, start_all


def test_record_streams_live_data_to_rerun(tmp_path):
    from rerun.chunk import RrdReader

    result = sim.simulate("tokyo-bay-clean", seed=2, duration_s=6.0)
    wire = sim.trial_wire(result)
    devs = {name: UdpDevice(wire[name], ("127.0.0.1", free_udp_port()), name=name, speed=4.0)
            for name in ("gyrocompass", "fog")}
    config = tmp_path / "live.toml"
    config.write_text("".join(f'[devices.{n}]\ntransport = "udp"\nbind = "127.0.0.1"\nport = {d.address[1]}\n'
                              for n, d in devs.items()))
    out, rrd = tmp_path / "live.mcap", tmp_path / "live.rrd"
    proc = start_recorder(config, out, "--rerun", str(rrd), "--duration", "3.5")
    try:
        wait_connected(out, set(devs), proc)
        start_all(devs.values())
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        for d in devs.values():
            d.stop()
    assert proc.returncode == 0, stderr.decode()
    assert len(read_topics(out)["/heading"]) == len(result.streams["heading"]["t_ns"])
    rows = defaultdict(int)
    for chunk in RrdReader(rrd).store().stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.to_record_batch().num_rows
    assert rows["/attitude/heading/gyrocompass"] == len(result.streams["heading"]["t_ns"])
    assert rows["/attitude/roll/fog"] == len(result.streams["attitude_ref"]["t_ns"])
    assert rows["/events/recorder"] >= 2  # connections, "recording finished"
