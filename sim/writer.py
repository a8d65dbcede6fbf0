"""``write_trial``: a SimResult into an MCAP dataset through ``schemas.dataset.DatasetWriter``.

Every stream becomes its contract channel (DESIGN.md), messages in time
order, ``log_time = publish_time = time of validity`` (a simulated device has
no receive latency). ``/gnss/fix`` is mirrored to ``/gnss/location`` by the
writer. The ``seatrial.dataset`` metadata is ``SimResult.info``; the scenario
TOML travels as the ``config.toml`` attachment. With ``[wire] dvl_protocol =
"pd0"`` the DVL's PD0 ensembles go on ``/raw/dvl`` (log time: when sent) and
``/dvl`` is what ``recorder.protocols.pd0`` decodes from them; likewise
``imu_protocol = "xsens"``: ``/raw/imu`` and ``/imu`` through ``recorder.protocols.xsens``.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable

import numpy as np

from schemas.dataset import DatasetWriter
from schemas.imu_frame import utc_ns_to_gps
from schemas.messages import (
    Annotation, Attitude, AttitudeErrorState, Depth, Dvl, DvlErrorState, GnssErrorState, GnssFix, GnssVelocity,
    Heading, HeadingErrorState, Imu, ImuErrorState, TruthPose,
)
from schemas.recorder_pb2 import RawBytes
from sim.simulate import TOPIC_OF, SimResult
from sim.wire import dvl_pd0_wire, dvl_protocol, imu_protocol, imu_xsens_wire


def _vec(target, row) -> None:
    target.x, target.y, target.z = row


def _serialize_imu(s: dict) -> list[bytes]:
    m = Imu(frame_id="imu")
    week, tow = utc_ns_to_gps(s["t_ns"])
    out = []
    av, sf = m.angular_velocity_b, m.specific_force_b
    for t, w, f, temp, seq, st, wk, tw in zip(s["t_ns"].tolist(), s["omega_ib_b"].tolist(), s["f_ib_b"].tolist(),
                                               s["temperature_c"].tolist(), s["sequence"].tolist(),
                                               s["status"].tolist(), week.tolist(), tow.tolist()):
        m.time_ns = t
        av.x, av.y, av.z = w
        sf.x, sf.y, sf.z = f
        m.temperature_c = temp
        m.sequence = seq
        m.status = st
        m.gps_week = wk
        m.gps_tow_ns = tw
        out.append(m.SerializeToString())
    return out


def _serialize_dvl(s: dict) -> list[bytes]:
    m = Dvl(frame_id="dvl")
    out = []
    for t, v, bl, vw, wl, d, st in zip(s["t_ns"].tolist(), s["v_d"].tolist(), s["bottom_lock"].tolist(),
                                       s["water_v_d"].tolist(), s["water_lock"].tolist(), s["depth_m"].tolist(),
                                       s["status"].tolist()):
        m.time_ns = t
        _vec(m.bottom_velocity_d, v)
        m.bottom_lock = bl
        _vec(m.water_velocity_d, vw)
        m.water_lock = wl
        m.depth_m = d
        m.status = st
        out.append(m.SerializeToString())
    return out


def _serialize_gnss_vel(s: dict) -> list[bytes]:
    m = GnssVelocity(frame_id="gnss")
    out = []
    for t, v, sp, c, sd in zip(s["t_ns"].tolist(), s["v_n"].tolist(), s["speed_mps"].tolist(),
                               s["course_rad"].tolist(), s["speed_sd_mps"].tolist()):
        m.time_ns = t
        _vec(m.v_n, v)
        m.speed_mps = sp
        m.course_rad = c
        m.speed_sd_mps = sd
        out.append(m.SerializeToString())
    return out


def _serialize_heading(s: dict) -> list[bytes]:
    m = Heading(frame_id="gyrocompass", has_rate_of_turn=True)
    out = []
    for t, h, r, v in zip(s["t_ns"].tolist(), s["heading_rad"].tolist(), s["rot_rad_s"].tolist(), s["valid"].tolist()):
        m.time_ns = t
        m.heading_rad = h
        m.rate_of_turn_rad_s = r
        m.valid = v
        out.append(m.SerializeToString())
    return out


def _serialize_attitude(s: dict) -> list[bytes]:
    m = Attitude(frame_id="fog")
    out = []
    for t, r, p in zip(s["t_ns"].tolist(), s["roll_rad"].tolist(), s["pitch_rad"].tolist()):
        m.time_ns = t
        m.roll_rad = r
        m.pitch_rad = p
        out.append(m.SerializeToString())
    return out


def _serialize_depth(s: dict) -> list[bytes]:
    m = Depth(frame_id="dvl")
    out = []
    for t, d, o in zip(s["t_ns"].tolist(), s["depth_m"].tolist(), s["offset_m"].tolist()):
        m.time_ns = t
        m.depth_m = d
        m.offset_m = o
        out.append(m.SerializeToString())
    return out


def _serialize_truth(s: dict) -> list[bytes]:
    m = TruthPose()
    out = []
    deg = np.rad2deg
    for row in zip(s["t_ns"].tolist(), deg(s["lat_rad"]).tolist(), deg(s["lon_rad"]).tolist(), s["height_m"].tolist(),
                   s["q_nb_wxyz"].tolist(), s["roll_rad"].tolist(), s["pitch_rad"].tolist(), s["yaw_rad"].tolist(),
                   s["v_n"].tolist(), s["v_b"].tolist(), s["omega_nb_b"].tolist(), s["sideslip_rad"].tolist(),
                   s["current_n"].tolist(), s["water_depth_m"].tolist()):
        t, la, lo, h, q, r, p, y, vn, vb, w, slip, c, wd = row
        m.time_ns = t
        m.latitude_deg, m.longitude_deg, m.height_m = la, lo, h
        m.q_nb.w, m.q_nb.x, m.q_nb.y, m.q_nb.z = q
        m.roll_rad, m.pitch_rad, m.yaw_rad = r, p, y
        _vec(m.v_n, vn)
        _vec(m.v_b, vb)
        _vec(m.omega_nb_b, w)
        m.sideslip_rad = slip
        _vec(m.current_n, c)
        m.water_depth_m = wd
        out.append(m.SerializeToString())
    return out


def _serialize_imu_error(s: dict) -> list[bytes]:
    m = ImuErrorState()
    out = []
    for t, g, a, temp in zip(s["t_ns"].tolist(), s["gyro_bias_b"].tolist(), s["accel_bias_b"].tolist(),
                             s["temperature_c"].tolist()):
        m.time_ns = t
        _vec(m.gyro_bias_b, g)
        _vec(m.accel_bias_b, a)
        m.temperature_c = temp
        out.append(m.SerializeToString())
    return out


def _serialize_dvl_error(s: dict) -> list[bytes]:
    m = DvlErrorState()
    out = []
    for t, e, j, sc, mis, bl in zip(s["t_ns"].tolist(), s["velocity_error_d"].tolist(), s["jump_d"].tolist(),
                                    s["scale_error"].tolist(), s["misalignment_yaw_rad"].tolist(),
                                    s["bottom_lock"].tolist()):
        m.time_ns = t
        _vec(m.velocity_error_d, e)
        _vec(m.jump_d, j)
        m.scale_error = sc
        m.misalignment_yaw_rad = mis
        m.bottom_lock = bl
        out.append(m.SerializeToString())
    return out


def _serialize_heading_error(s: dict) -> list[bytes]:
    m = HeadingErrorState()
    out = []
    for t, e in zip(s["t_ns"].tolist(), s["heading_error_rad"].tolist()):
        m.time_ns = t
        m.heading_error_rad = e
        out.append(m.SerializeToString())
    return out


def _serialize_attitude_error(s: dict) -> list[bytes]:
    m = AttitudeErrorState()
    out = []
    for t, r, p in zip(s["t_ns"].tolist(), s["roll_error_rad"].tolist(), s["pitch_error_rad"].tolist()):
        m.time_ns = t
        m.roll_error_rad = r
        m.pitch_error_rad = p
        out.append(m.SerializeToString())
    return out


def _serialize_gnss_error(s: dict) -> list[bytes]:
    m = GnssErrorState()
    out = []
    for t, p, v in zip(s["t_ns"].tolist(), s["position_error_n"].tolist(), s["velocity_error_n"].tolist()):
        m.time_ns = t
        _vec(m.position_error_n, p)
        _vec(m.velocity_error_n, v)
        out.append(m.SerializeToString())
    return out


_SERIALIZERS = {
    "imu": (Imu, _serialize_imu),
    "dvl": (Dvl, _serialize_dvl),
    "gnss_vel": (GnssVelocity, _serialize_gnss_vel),
    "heading": (Heading, _serialize_heading),
    "attitude_ref": (Attitude, _serialize_attitude),
    "depth": (Depth, _serialize_depth),
    "truth": (TruthPose, _serialize_truth),
    "truth_imu_error": (ImuErrorState, _serialize_imu_error),
    "truth_dvl_error": (DvlErrorState, _serialize_dvl_error),
    "truth_heading_error": (HeadingErrorState, _serialize_heading_error),
    "truth_attitude_error": (AttitudeErrorState, _serialize_attitude_error),
    "truth_gnss_error": (GnssErrorState, _serialize_gnss_error),
}


def _fix_messages(s: dict):
    """GnssFix messages one by one (the writer mirrors each to /gnss/location)."""
    deg = np.rad2deg
    for row in zip(s["t_ns"].tolist(), deg(s["lat_rad"]).tolist(), deg(s["lon_rad"]).tolist(), s["height_m"].tolist(),
                   s["quality"].tolist(), s["satellites"].tolist(), s["hdop"].tolist(), s["sd_n_m"].tolist(),
                   s["sd_e_m"].tolist(), s["sd_d_m"].tolist(), s["geoid_separation_m"].tolist(),
                   s["correction_age_s"].tolist()):
        t, la, lo, h, q, sats, hdop, sn, se, sd, geoid, age = row
        yield GnssFix(time_ns=t, frame_id="gnss", latitude_deg=la, longitude_deg=lo, height_m=h, quality=q,
                      satellites=sats, hdop=hdop, sd_north_m=sn, sd_east_m=se, sd_down_m=sd,
                      geoid_separation_m=geoid, correction_age_s=age)


#: messages are encoded and merged a window of data time at a time (bounded memory)
WINDOW_NS = 60 * 10**9


def _decoded_streams(device: str, protocol: str, wire, latency_s: float, topic: str, cls) -> list:
    """/raw/<device> (the wire's payloads, logged when sent) and ``topic`` as the protocol's decoder reads them."""
    from recorder.protocols import Context, decoder

    dec = decoder(protocol, Context(device=device, latency_ns=int(round(latency_s * 1e9))))
    raw, msg_t, msgs = [], [], []
    for k, (t, payload) in enumerate(zip(wire.t_ns.tolist(), wire.payloads)):
        raw.append(RawBytes(time_ns=t, device=device, data=payload, monotonic_ns=t, sequence=k).SerializeToString())
        for tp, m in dec.feed(payload, t, t):
            if tp == topic:
                msg_t.append(m.time_ns)
                msgs.append(m.SerializeToString())
    raw_cols = {"t_ns": wire.t_ns, "row": np.arange(len(raw))}
    cols = {"t_ns": np.array(msg_t, dtype=np.int64), "row": np.arange(len(msgs))}
    return [(topic, cls, lambda p: [msgs[i] for i in p["row"].tolist()], cols),
            (f"/raw/{device}", RawBytes, lambda p: [raw[i] for i in p["row"].tolist()], raw_cols)]


def _xsens_imu_streams(result: SimResult) -> list:
    """/raw/imu (Xsens MTData2) and /imu decoded from it by recorder.protocols.xsens."""
    w = result.scenario["wire"]
    return _decoded_streams("imu", "xsens", imu_xsens_wire(result, w["imu_latency_s"]), w["imu_latency_s"], "/imu", Imu)


def _pd0_dvl_streams(result: SimResult) -> list:
    """/raw/dvl (the PD0 ensembles, logged when sent) and /dvl decoded from them by recorder.protocols.pd0.

    The decoder runs as the recorder's does (receive time minus the device
    latency), so /dvl has the times of validity and the values to PD0's
    precision that a recording of this DVL would hold.
    """
    w = result.scenario["wire"]
    wire = dvl_pd0_wire(result, w["dvl_latency_s"], w["dvl_baud"], w["dvl_pd0_coordinates"])
    return _decoded_streams("dvl", "pd0", wire, w["dvl_latency_s"], "/dvl", Dvl)


def write_trial(result: SimResult, path: str | os.PathLike, *,
                progress: Callable[[str, float], None] | None = None) -> dict[str, int]:
    """Write a simulated trial to an MCAP dataset; returns message counts per topic.

    Messages go out in time order (log_time = publish_time = time of
    validity), encoded a minute of data at a time so memory stays bounded
    for trials of hours. Raises OSError (with the path) when the file cannot
    be written.
    """
    report = progress or (lambda stage, frac: None)
    # (topic, message class, serializer of a row slice, stream columns); serializer None: GnssFix objects
    streams: list[tuple[str, type, Callable | None, dict]] = []
    for group, (cls, fn) in _SERIALIZERS.items():
        s = result.streams.get(group)
        if s and len(s["t_ns"]):
            streams.append((TOPIC_OF[group], cls, fn, s))
    if result.streams.get("dvl") and len(result.streams["dvl"]["t_ns"]) and dvl_protocol(result.scenario) == "pd0":
        streams = [x for x in streams if x[0] != TOPIC_OF["dvl"]] + _pd0_dvl_streams(result)
    if result.streams.get("imu") and len(result.streams["imu"]["t_ns"]) and imu_protocol(result.scenario) == "xsens":
        streams = [x for x in streams if x[0] != TOPIC_OF["imu"]] + _xsens_imu_streams(result)
    fix = result.streams.get("gnss_fix")
    if fix and len(fix["t_ns"]):
        streams.append(("/gnss/fix", GnssFix, None, fix))
    if result.annotations:
        ann = [Annotation(start_ns=a.start_ns, end_ns=a.end_ns, label=a.label, text=a.text,
                          author="seatrial.sim").SerializeToString() for a in result.annotations]
        cols = {"t_ns": np.array([a.start_ns for a in result.annotations], dtype=np.int64),
                "row": np.arange(len(ann))}
        streams.append(("/annotations", Annotation, lambda s: [ann[i] for i in s["row"].tolist()], cols))
    first = min((int(s["t_ns"][0]) for *_, s in streams), default=result.start_ns)
    last = max((int(s["t_ns"].max()) for *_, s in streams), default=result.start_ns)
    gc_was_on = gc.isenabled()
    with DatasetWriter(path) as w:
        for topic, cls, _, _ in streams:
            w.channel(topic, cls)
        w.set_dataset_info(result.info)
        w.attach("config.toml", result.scenario.text.encode("utf-8"), time_ns=result.start_ns)
        gc.disable()  # millions of short-lived bytes objects: the cyclic collector only costs time here
        try:
            for w0 in range(first, last + 1, WINDOW_NS):
                _write_window(w, streams, w0, w0 + WINDOW_NS)
                report("writing", min(1.0, (w0 + WINDOW_NS - first) / (last + 1 - first)))
        finally:
            if gc_was_on:
                gc.enable()
        report("writing", 1.0)
        return dict(w.counts)


def _write_window(w: DatasetWriter, streams, lo_ns: int, hi_ns: int) -> None:
    """Encode and write, in time order, every message with lo_ns <= t < hi_ns."""
    topics, classes, payloads, times, fixes = [], [], [], [], []
    for topic, cls, fn, s in streams:
        t = s["t_ns"]
        lo, hi = np.searchsorted(t, [lo_ns, hi_ns])
        if hi <= lo:
            continue
        part = {k: v[lo:hi] for k, v in s.items()}
        topics.append(topic)
        classes.append(cls)
        times.append(part["t_ns"])
        if fn is None:
            payloads.append(list(_fix_messages(part)))
            fixes.append(len(topics) - 1)
        else:
            payloads.append(fn(part))
    if not times:
        return
    all_t = np.concatenate(times)
    which = np.concatenate([np.full(len(t), i, dtype=np.int64) for i, t in enumerate(times)])
    rows = np.concatenate([np.arange(len(t), dtype=np.int64) for t in times])
    order = np.lexsort((which, all_t))
    write = w.write_serialized
    fix_index = fixes[0] if fixes else -1
    for t, k, r in zip(all_t[order].tolist(), which[order].tolist(), rows[order].tolist()):
        if k == fix_index:
            w.write("/gnss/fix", payloads[k][r], t, t)
        else:
            write(topics[k], classes[k], payloads[k][r], t, t)
