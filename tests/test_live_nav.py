"""nav.live: a cut of GNSS in the past (the integrity monitor's way in) rewinds to what replay gives; failures.

The simulated trial's file is fed to :class:`nav.live.LiveNav` message by
message, in file order, as the recorder hands them over; a monitor callback
cuts GNSS 40 s in the past. Method 2 rewinds to its checkpoint before the cut
(or, with ``keep_s`` shorter than the reach back, re-runs from its
initialisation), Method 1 starts at the cut; both then give what ``replay``
of the file with the outage at the cut gives, to 1 mm. The rows given out
before the cut are those replay gives too.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _recorder_streams as S
from _recorder_harness import feed_live

import sim
from nav import replay
from nav.dataset import load
from nav.live import JOIN_STEPS, LiveNav, LiveNavError
from recorder.config import parse_config
from recorder.errors import ConfigError
from recorder.session import Recorder
from schemas.dataset import DatasetReader

R_EARTH = 6.371e6
CUT_S, CUT_AT_S = 120.0, 160.0      # GNSS cut from 120 s of the trial, when the data reach 160 s


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("livenav") / "t.mcap"
    sim.write_trial(sim.simulate("tokyo-bay-clean", seed=4, duration_s=200.0), path)
    return path


def _feed(path, nav, poll_every_ns=100_000_000):
    return feed_live(path, nav, poll_every_ns)


def _distance_m(lat_a, lon_a, lat_b, lon_b):
    return np.hypot((lat_a - lat_b) * R_EARTH, (lon_a - lon_b) * R_EARTH * np.cos(lat_b))


@pytest.mark.parametrize("keep_s", [300.0, 20.0])
def test_a_cut_in_the_past_gives_the_replay_with_the_outage_there(trial_file, keep_s):
    trial = load(trial_file)
    t_cut = trial.start_ns + int(CUT_S * 1e9)
    seen = {"imu": 0}
    nav = None

    behind = []     # after the cut, at each poll: how far Method 2 had stepped behind the previous horizon (s)

    def monitor(block):
        seen["imu"] += len(block.rows.streams.get("imu", ()))
        if nav.cut_ns is not None and len(behind) < 10:
            st = block.method2
            behind.append((block.start_ns - (st.inp.t0 + st.live_last_t * 1e9)) / 1e9)
        if block.end_ns >= trial.start_ns + CUT_AT_S * 1e9 and nav.cut_ns is None:
            assert block.method2 is not None        # the monitor sees the live filter
            nav.cut_gnss_from(t_cut, "integrity: test")

    nav = LiveNav("both", trial.info, keep_s=keep_s, on_block=monitor)
    msgs = _feed(trial_file, nav)
    assert not nav.errors and nav.store.late == 0 and nav.rewinds == 1 and nav.cut_ns == t_cut
    # Method 2's steps (about 2000 here) are held joined in runs, not an object each (a full garbage collection
    # walks every object held: nav.live.JOIN_STEPS); the joins before and after the rewind are replay's, below
    st = nav.runners["method2"].state
    assert len(st.outputs) == len(st.block_events) <= JOIN_STEPS + 10 and len(st.cf_parts) <= JOIN_STEPS + 10
    assert nav.runners["method2"].joined["outputs"] >= 1
    if keep_s > CUT_AT_S - CUT_S:
        # the re-run from the checkpoint before the cut (about 45 s of data, 5 ms a 10 s piece) is done within the
        # poll of the cut, the next at most on a loaded machine (nav.live.CATCH_UP_S), not a 10 s piece a poll (that
        # was 35, 25, 15, 5 s behind at the next polls)
        assert len(behind) == 10 and min(behind[:2]) < 0.5 and max(behind[2:]) < 0.5, behind
    assert seen["imu"] >= len(trial.imu) - 1000        # every row went past the monitor (all but the holdback)
    marks = [m for topic, m in msgs if topic == "/annotations"]
    assert [(m.start_ns, m.label) for m in marks] == [(t_cut, "gnss-outage-start")]
    _, traces, _ = replay.replay(trial_file, "both", outage_start=CUT_S)
    for name in ("method1", "method2"):
        ref, live = traces[name], nav.traces[name]
        T = ref["solution/lat_rad"].t_ns
        assert np.array_equal(T, live["solution/lat_rad"].t_ns), name
        d = _distance_m(live["solution/lat_rad"].values, live["solution/lon_rad"].values,
                        ref["solution/lat_rad"].values, ref["solution/lon_rad"].values)
        assert d.max() < 1e-3, (name, float(d.max()))
    # the live channel: before the cut and after the rewind as replay; between, what was given out with GNSS
    rows = [m for topic, m in msgs if topic == "/nav/method2/solution"]
    t = np.array([m.time_ns for m in rows])
    assert np.all(np.diff(t) > 0)                       # given out once each, in order
    ref = traces["method2"]
    k = np.searchsorted(ref["solution/lat_rad"].t_ns, t)
    d = _distance_m(np.radians([m.latitude_deg for m in rows]), np.radians([m.longitude_deg for m in rows]),
                    ref["solution/lat_rad"].values[k], ref["solution/lon_rad"].values[k])
    before, after = t < t_cut, t > trial.start_ns + (CUT_AT_S + 1.0) * 1e9
    assert before.sum() > 500 and after.sum() > 200
    assert d[before].max() < 1e-3 and d[after].max() < 1e-3
    assert not np.any(np.array([m.gnss_denied for m in rows])[before])
    m1 = [m for topic, m in msgs if topic == "/nav/method1/solution"]
    assert m1 and all(m.gnss_denied for m in m1) and m1[0].time_ns >= t_cut


def test_method1_provisional_position_is_current_and_near_the_final(trial_file):
    """Method 1's final rows wait for the next DVL ping (about 1 s); its provisional rows are at most 0.5 s behind
    the newest IMU sample (data time: each row against the newest sample at the poll that gave it) and within
    1 m of the final row of their time."""
    from recorder.status import nav_text

    trial = load(trial_file)
    t_cut = trial.start_ns + int(CUT_S * 1e9)
    nav = LiveNav("1", trial.info, gnss_until=t_cut)
    rows, last, status = [], None, ""
    for topic, m, raw in DatasetReader(trial_file).decoded():
        nav.add(topic, m, raw.log_time)
        if topic == "/imu" and (last is None or m.time_ns - last >= 50_000_000):   # the writer loop's 50 ms
            last = m.time_ns
            rows += [(tp, msg, nav.newest_imu_ns) for tp, msg in nav.poll()]
            if not status and nav.provisionals > 100:
                status = nav_text(type("Rec", (), {"nav": nav})())
    rows += [(tp, msg, nav.newest_imu_ns) for tp, msg in nav.finish()]
    assert not nav.errors and nav.store.late == 0
    final = [(m, newest) for tp, m, newest in rows if tp == "/nav/method1/solution"]
    prov = [(m, newest) for tp, m, newest in rows if tp == "/nav/method1/provisional"]
    span_s = (trial.end_ns - t_cut) / 1e9
    assert len(prov) > 9 * (span_s - 3) and nav.provisionals == len(prov)     # a row a poll at 10 Hz epochs
    lag_p = np.array([(newest - m.time_ns) / 1e9 for m, newest in prov])
    lag_f = np.array([(newest - m.time_ns) / 1e9 for m, newest in final[:-20]])   # (the last ones: at the end)
    assert lag_p.max() <= 0.5, lag_p.max()
    assert np.median(lag_f) > 0.6 and lag_f.max() > 1.0                        # what the provisional rows are for
    t_f = np.array([m.time_ns for m, _ in final])
    t_p = np.array([m.time_ns for m, _ in prov])
    assert np.all(np.diff(t_p) > 0) and np.all(np.isin(t_p, t_f)) and t_p[0] >= t_cut   # at the final rows' epochs
    assert all(m.gnss_denied and m.method == "method1" for m, _ in prov)
    k = np.searchsorted(t_f, t_p)
    d = _distance_m(np.radians([m.latitude_deg for m, _ in prov]), np.radians([m.longitude_deg for m, _ in prov]),
                    np.radians([final[i][0].latitude_deg for i in k]), np.radians([final[i][0].longitude_deg for i in k]))
    assert d.max() < 1.0 and np.median(d) < 0.1, (float(d.max()), float(np.median(d)))
    # the heading is final where the position is provisional
    np.testing.assert_allclose([m.yaw_rad for m, _ in prov], [final[i][0].yaw_rad for i in k], rtol=0, atol=1e-12)
    # the final rows are replay's (the provisional ones change nothing in the method's state)
    _, traces, _ = replay.replay(trial_file, "1", outage_start=CUT_S)
    ref = traces["method1"]["solution/lat_rad"]
    assert np.array_equal(t_f, ref.t_ns)
    assert np.array_equal(nav.traces["method1"]["solution/lat_rad"].values, ref.values)
    assert "M1 " in status and " final " in status and "DEAD RECKONING" in status, status


def test_live_method2_with_every_aid_is_the_replay(trial_file):
    trial = load(trial_file)
    config = {"method2": {"heading_aid": "gyrocompass", "roll_pitch": "complementary", "smooth": True}}
    nav = LiveNav("2", trial.info, config, gnss_until=trial.start_ns + int(CUT_S * 1e9))
    _feed(trial_file, nav)
    assert not nav.errors and nav.store.late == 0
    _, traces, _ = replay.replay(trial_file, "2", outage_start=CUT_S, config=config)
    ref, live = traces["method2"], nav.traces["method2"]
    assert len(ref["heading/innovation_rad"].t_ns) > 50                  # the aids were taken
    from nav.method2.models import ATTITUDE

    assert len(nav.runners["method2"].state.kind_t[ATTITUDE]) > 100
    assert live.summary["heading_nis_mean"] == ref.summary["heading_nis_mean"]
    for name in ("solution/lat_rad", "heading/innovation_rad", "smoother/position_sd_m",
                 "attitude/complementary_roll_rad", "solution/roll_rad"):
        assert np.array_equal(ref[name].t_ns, live[name].t_ns), name
        np.testing.assert_allclose(live[name].values, ref[name].values, rtol=0, atol=1e-12, err_msg=name)


def test_the_example_config_live_tables_parse_uncommented():
    text = (pathlib.Path(__file__).parents[1] / "recorder" / "example_trial.toml").read_text()
    head, tail = text.split("# Live navigation")
    live = "\n".join(line[2:] for line in tail.splitlines()[1:] if line.startswith("# "))
    cfg = parse_config(head + live, "example_trial.toml")
    assert cfg.nav.gnss_until == "15min" and cfg.nav.method2 == {"heading_aid": "gyrocompass"}
    assert cfg.output.nmea.transport == "udp://127.0.0.1:10110" and cfg.output.nmea.sentences == ("GGA", "RMC", "VTG", "HDT")
    nav = LiveNav("both", cfg.dataset_info(), {"method2": cfg.nav.method2}, gnss_until=cfg.nav.gnss_until)
    assert set(nav.runners) == {"method1", "method2"} and nav.cut_ns is None   # resolved at the first IMU sample


def test_bad_live_settings_are_one_line():
    with pytest.raises(LiveNavError, match="choose 1, 2 or both"):
        LiveNav("3")
    with pytest.raises(LiveNavError, match="nav config for unknown method 'method3'"):
        LiveNav("2", config={"method3": {}})
    with pytest.raises(ValueError, match="unknown Method 2 setting"):
        LiveNav("2", config={"method2": {"sextant": True}})
    with pytest.raises(LiveNavError, match="gnss_until"):
        LiveNav("2", gnss_until="soon")
    with pytest.raises(ConfigError, match=r"t\.toml: output\.nmea\.transport: 'tcp://x:1'"):
        parse_config('[output.nmea]\ntransport = "tcp://x:1"\n[devices.a]\ntransport = "udp"\nport = 1\n', "t.toml")
    with pytest.raises(ConfigError, match=r"t\.toml: nav: unknown key 'gnss_untill'"):
        parse_config('[nav]\ngnss_untill = 5\n[devices.a]\ntransport = "udp"\nport = 1\n', "t.toml")


def test_a_navigation_failure_and_a_missing_nmea_port_do_not_stop_the_recording(tmp_path, monkeypatch):
    from nav.method2 import runner

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(runner, "init", broken)
    (tmp_path / "gnss.cap").write_bytes(b"".join(S.gnss_stream(20.0).payloads))
    imu = S.imu_stream(20.0)
    (tmp_path / "imu.cap").write_bytes(b"".join(imu.payloads))
    cfg = parse_config(f"""
[output.nmea]
transport = "serial://{tmp_path / 'no-such-port'}"
[devices.gnss]
transport = "file"
path = "{tmp_path / 'gnss.cap'}"
bytes_per_s = 60000
[devices.imu]
transport = "file"
path = "{tmp_path / 'imu.cap'}"
bytes_per_s = 150000
protocol = "imu-frame"
""", "trial.toml")
    alerts = []
    nav = LiveNav("2", cfg.dataset_info())
    rec = Recorder(cfg, tmp_path / "rec.mcap", duration_s=30.0, fsync=False, on_alert=alerts.append, nav=nav)
    result = rec.run()
    assert result.stopped_by == "every capture file replayed"
    n_imu = sum(1 for _ in DatasetReader(tmp_path / "rec.mcap").messages(["/imu"]))
    assert n_imu == len(imu.payloads)                  # every IMU frame recorded
    said = [a for a in alerts if "live navigation" in a]
    assert said == ["live navigation: method2 stopped: RuntimeError: boom (the recording goes on)"]
    nmea = [a for a in alerts if "[output.nmea]" in a]
    assert len(nmea) == 1 and nmea[0].startswith(f"trial.toml: [output.nmea] serial://{tmp_path / 'no-such-port'}: "
                                                 "cannot open"), nmea
    assert nav.failures == 1 and nav.errors["method2"] == "RuntimeError: boom"
    from recorder.status import status_text

    assert "nav M2 FAILED GNSS in use" in status_text(rec)


def test_record_with_a_bad_nav_setting_is_one_line_naming_the_config(tmp_path, capsys):
    from seatrial.cli import main

    cfg = tmp_path / "trial.toml"
    cfg.write_text('[nav.method2]\nheading_aid = "sextant"\n[devices.a]\ntransport = "udp"\nport = 1\n')
    rc = main(["record", str(cfg), "-o", str(tmp_path / "x.mcap"), "--nav", "both", "--no-status"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1, err
    assert err[0].startswith(f"seatrial: {cfg}: --nav both: ") and "heading_aid" in err[0], err
    assert not (tmp_path / "x.mcap").exists()
    cfg.write_text('[output.nmea]\nmethod = "method1"\n[devices.a]\ntransport = "udp"\nport = 1\n')
    assert main(["record", str(cfg), "-o", str(tmp_path / "x.mcap"), "--nav", "2", "--no-status"]) != 0
    assert capsys.readouterr().err.strip() == f"seatrial: {cfg}: output.nmea.method: method1 is not run by --nav 2"


def test_live_solutions_in_the_rerun_view(tmp_path):
    from schemas.messages import NavSolution
    from tests.test_viz_recording import read_rrd, temporal
    from viz.live import LiveLogger

    t0 = 1_750_000_000_000_000_000
    path = tmp_path / "live.rrd"
    with LiveLogger(str(path)) as live:
        for k in range(300):                          # 30 s at 10 Hz, GNSS cut at 20 s
            m = NavSolution(time_ns=t0 + k * 100_000_000, method="method2", latitude_deg=35.0 + k * 1e-6,
                            longitude_deg=139.8, yaw_rad=np.radians(90.0), gnss_denied=k >= 200)
            m.v_n.x, m.v_n.y = 3.0, 4.0
            live.on_message("/nav/method2/solution", m, m.time_ns)
    assert live.errors == 0, live.last_error
    ents, _ = read_rrd(path)
    t, _ = temporal(ents, "/map/method2/position", "GeoPoints:positions")
    assert len(t) == 300 and t[0] == t0
    _, hd = temporal(ents, "/attitude/heading/method2", "Scalars:scalars")
    _, sp = temporal(ents, "/speed/method2", "Scalars:scalars")
    np.testing.assert_allclose(hd[:, 0], 90.0)
    np.testing.assert_allclose(sp[:, 0], 5.0)
    assert "/map/method2" in ents                     # the track, re-drawn every 10 s
    t, _ = temporal(ents, "/events/recorder", "TextLog:text")
    texts = [x[0] for b in ents["/events/recorder"]["temporal"] for x in b.column("TextLog:text").to_pylist()]
    assert texts == ["outage-start: method2: GNSS no longer used, dead reckoning from here"]
    assert list(t) == [t0 + 200 * 100_000_000]        # once, at the first row without GNSS


def test_method1_provisional_rows_move_the_marker_in_the_rerun_view(tmp_path):
    from schemas.messages import NavSolution
    from tests.test_viz_recording import read_rrd, temporal
    from viz.live import LiveLogger

    t0 = 1_750_000_000_000_000_000
    path = tmp_path / "live.rrd"

    def row(k):
        m = NavSolution(time_ns=t0 + k * 100_000_000, method="method1", latitude_deg=35.0 + k * 1e-6,
                        longitude_deg=139.8, yaw_rad=np.radians(90.0), gnss_denied=True)
        m.v_n.x, m.v_n.y = 3.0, 4.0
        return m

    with LiveLogger(str(path)) as live:
        for k in range(200):                          # final rows 1 s behind the provisional ones, as Method 1's
            live.on_message("/nav/method1/provisional", row(k + 10), row(k + 10).time_ns)
            live.on_message("/nav/method1/solution", row(k), row(k).time_ns)
    assert live.errors == 0, live.last_error
    ents, _ = read_rrd(path)
    t, _ = temporal(ents, "/map/method1/position", "GeoPoints:positions")
    assert sorted(t) == [t0 + (k + 10) * 100_000_000 for k in range(200)]     # the marker: the provisional rows
    t, _ = temporal(ents, "/speed/method1", "Scalars:scalars")
    assert sorted(t) == [t0 + k * 100_000_000 for k in range(200)]            # the plots: the final rows
    assert "/map/method1" in ents                     # the track (final rows)


def test_method1_start_runs_off_the_poll_and_gives_the_same_rows(trial_file, monkeypatch):
    """``background_start`` (what ``record --nav`` sets): Method 1's start (init on the whole GNSS leg and the steps
    until calibrated, whose work grows with the leg: 2.7 s after 6 h, 18 s after 24 h) runs in a worker thread. Here the worker's
    init is held until the feed has gone 3 s of data (60 polls) past the outage start: the polls go on meanwhile
    (they would wait forever in line), Method 2 keeps giving rows, and once the worker is let go Method 1's rows
    are replay's. What the poll thread gives Method 1 after the start is bounded: the steps it makes there take
    only the rows that came since the last (no whole-leg call on it: init and every uncalibrated step are the
    worker's)."""
    import threading

    from nav import method1

    method1.warm_up()       # as record --nav does: the machine code loaded before the worker needs it
    trial = load(trial_file)
    t_cut = trial.start_ns + int(CUT_S * 1e9)
    release = threading.Event()
    calls = []          # (what, on the main thread, state calibrated before, IMU rows of the block)
    real_init, real_step = method1.init, method1.step

    def init(config, leg, t_ns):
        main = threading.current_thread() is threading.main_thread()
        calls.append(("init", main, False, len(leg.imu)))
        assert main or release.wait(60.0)     # (in line it would hold the feed: said below, not waited for)
        return real_init(config, leg, t_ns)

    def step(state, block):
        calls.append(("step", threading.current_thread() is threading.main_thread(), state.calibrated,
                      len(block.imu)))
        return real_step(state, block)

    monkeypatch.setattr(method1, "init", init)
    monkeypatch.setattr(method1, "step", step)
    nav = LiveNav("both", trial.info, gnss_until=t_cut, background_start=True)
    msgs, last, m2_while = [], None, 0
    for topic, m, raw in DatasetReader(trial_file).decoded():
        nav.add(topic, m, raw.log_time)
        if topic == "/imu" and (last is None or m.time_ns - last >= 50_000_000):
            last = m.time_ns
            got = nav.poll()
            msgs += got
            job = nav.runners["method1"].job
            if release.is_set() and job is not None:
                # once let go, the worker is waited for before more is fed: how many rows the poll thread's
                # steps take then does not depend on how fast the worker runs beside this loop (the load)
                job.thread.join()
            if nav.runners["method1"].starting() and not release.is_set():
                m2_while += sum(1 for tp, _ in got if tp == "/nav/method2/solution")
                assert not any(tp.startswith("/nav/method1/") for tp, _ in got)
                if m.time_ns > t_cut + 3 * 10**9:
                    release.set()
    release.set()
    msgs += nav.finish()
    assert not nav.errors and nav.store.late == 0
    assert m2_while >= 25                     # 3 s of Method 2's 10 Hz rows while Method 1 was starting
    assert calls[0][:2] == ("init", False) and calls[0][3] > 100 * CUT_S * 0.99     # the whole leg, in the worker
    pre = [c for c in calls if c[0] == "step" and not c[2]]
    assert pre and not any(main for _, main, _, _ in pre)     # every calibrating step in the worker
    on_main = [n for what, main, _, n in calls if what == "step" and main]
    assert on_main and max(on_main) <= 100 * 6                # the rows since the worker's last horizon, not the leg
    assert sorted(on_main)[len(on_main) // 2] <= 6            # then a poll's rows (50 ms at 100 Hz)
    _, traces, _ = replay.replay(trial_file, "1", outage_start=CUT_S)
    ref = traces["method1"]["solution/lat_rad"]
    t_f = np.array([m.time_ns for tp, m in msgs if tp == "/nav/method1/solution"])
    assert np.array_equal(t_f, ref.t_ns)
    assert np.array_equal(nav.traces["method1"]["solution/lat_rad"].values, ref.values)
    assert np.array_equal(nav.traces["method1"]["solution/lon_rad"].values, traces["method1"]["solution/lon_rad"].values)
