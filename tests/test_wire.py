"""The bulk wire-format path (schemas.wire, schemas.streams) against protobuf itself.

Decoding: the compiled decoder with its protobuf fallback gives exactly what
protobuf's own decode gives, on simulated trials and on messages of every
unusual shape (unknown fields, wrong wire types, repeated and merged fields,
overlong and out-of-range varints, strings protobuf must check, cut
messages, random damage). Encoding: byte for byte ``SerializeToString``.
"""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf.message import DecodeError

from nav import dataset
from schemas.dataset import CorruptDatasetError, DatasetWriter
from schemas.messages import GnssVelocity, Heading, Imu, TruthPose
from schemas.streams import BY_GROUP, BY_TOPIC, STREAMS, serialize
from schemas.wire import Layout


def _tag(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


def _varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while v >= 0x80:
        out.append(v & 0x7F | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _double(x: float) -> bytes:
    return np.float64(x).tobytes()


def _imu(**kw) -> bytes:
    m = Imu(time_ns=1_600_000_000_000_000_000, frame_id="imu", temperature_c=21.5, sequence=7, status=1)
    m.angular_velocity_b.x, m.angular_velocity_b.y, m.angular_velocity_b.z = 0.01, -0.02, 0.03
    m.specific_force_b.z = -9.8
    for k, v in kw.items():
        setattr(m, k, v)
    return m.SerializeToString()


GOOD = _imu()
#: messages of unusual shape that protobuf decodes (each with what makes it unusual)
UNUSUAL = {
    "unknown field": GOOD + _tag(50, 0) + _varint(3),
    "unknown length-delimited field": GOOD + _tag(20, 2) + _varint(2) + b"ab",
    "wrong wire type on a double": GOOD + _tag(5, 0) + _varint(4),
    "wrong wire type on a varint": GOOD + _tag(6, 1) + _double(1.0),
    "wrong wire type on a sub-message": GOOD + _tag(3, 1) + _double(1.0),
    "a field twice (last wins)": GOOD + _tag(5, 1) + _double(-3.25),
    "a sub-message twice (merged)": GOOD + _tag(3, 2) + _varint(9) + _tag(2, 1) + _double(5.0),
    "overlong varint": GOOD + _tag(6, 0) + b"\x85\x80\x80\x00",
    "uint32 varint beyond 32 bits": GOOD + _tag(6, 0) + _varint((1 << 40) + 5),
    "negative int64 (10 bytes)": GOOD + _tag(9, 0) + _varint(-12345),
    "bool of 2": Heading(time_ns=5).SerializeToString() + _tag(5, 0) + _varint(2),
    "unknown field in a sub-message": GOOD + _tag(4, 2) + _varint(2) + _tag(9, 0) + _varint(1),
    "non-ASCII UTF-8 string": _imu(frame_id="imu-\u00e9\u00e8"),
    "empty message": b"",
    "only defaults": _imu(temperature_c=0.0, sequence=0, status=0),
    "negative zero and NaN": _imu(temperature_c=float("nan")) + _tag(3, 2) + _varint(9) + _tag(1, 1) + _double(-0.0),
}
#: messages protobuf refuses
BROKEN = {
    "invalid UTF-8 string": GOOD + _tag(2, 2) + _varint(2) + b"\xff\xfe",
    "cut in a double": GOOD[:-3],
    "length past the end": GOOD + _tag(3, 2) + _varint(40) + b"\x00",
    "varint never ends": GOOD + _tag(6, 0) + b"\xff" * 11,
    "field number 0": GOOD + _tag(0, 0) + b"\x01",
}


def _protobuf_tables(lay: Layout, cls, payloads: list[bytes]):
    n = len(payloads)
    F, I, P = np.zeros((n, lay.n_float)), np.zeros((n, lay.n_int), np.int64), np.zeros(n, np.uint64)
    for i, b in enumerate(payloads):
        lay.fill_from(i, cls.FromString(b), F, I, P)
    return F, I, P


def _decode(lay: Layout, payloads: list[bytes]):
    buf = np.frombuffer(b"".join(payloads) or b"\0", np.uint8)
    lengths = np.array([len(b) for b in payloads], np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    return lay.decode(buf, starts, lengths), buf, starts, lengths


def _check_equal(lay: Layout, cls, payloads: list[bytes]):
    (F, I, P, unusual), buf, starts, lengths = _decode(lay, payloads)
    for i in np.flatnonzero(unusual).tolist():
        lay.fill_from(i, cls.FromString(payloads[i]), F, I, P)
    Fp, Ip, Pp = _protobuf_tables(lay, cls, payloads)
    for path in lay.paths:  # every leaf as protobuf gives it, bit for bit (-0.0 and NaN too)
        got, want = lay.column(path, F, I), lay.column(path, Fp, Ip)
        assert got.dtype == want.dtype, path
        np.testing.assert_array_equal(np.ascontiguousarray(got).view(np.uint8), np.ascontiguousarray(want).view(np.uint8),
                                      err_msg=str(path))
    np.testing.assert_array_equal(P, Pp)
    return unusual


def test_canonical_messages_take_the_compiled_path():
    lay = Layout.of(Imu)
    unusual = _check_equal(lay, Imu, [GOOD, _imu(sequence=2**32 - 1, status=0), _imu(temperature_c=-0.0)])
    assert not unusual.any()


@pytest.mark.parametrize("name", sorted(UNUSUAL))
def test_unusual_messages_decode_as_protobuf_decodes_them(name):
    payload = UNUSUAL[name]
    cls = Heading if name == "bool of 2" else Imu
    _check_equal(Layout.of(cls), cls, [GOOD if cls is Imu else b"", payload, GOOD if cls is Imu else b""])


def test_every_unusual_message_is_handed_to_protobuf_or_decoded_identically():
    lay = Layout.of(Imu)
    (_, _, _, unusual), *_ = _decode(lay, [UNUSUAL[k] for k in sorted(UNUSUAL) if k != "bool of 2"])
    names = [k for k in sorted(UNUSUAL) if k != "bool of 2"]
    flagged = {n for n, u in zip(names, unusual.tolist()) if u}
    # shapes the compiled loop must not decode itself
    for must in ("unknown field", "wrong wire type on a double", "wrong wire type on a varint",
                 "unknown field in a sub-message", "non-ASCII UTF-8 string", "negative int64 (10 bytes)"):
        assert must in flagged, must
    # shapes it handles exactly (checked equal to protobuf above)
    for fine in ("a field twice (last wins)", "a sub-message twice (merged)", "overlong varint", "empty message"):
        assert fine not in flagged, fine


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_broken_messages_are_flagged_for_protobuf_to_refuse(name):
    with pytest.raises(DecodeError):
        Imu.FromString(BROKEN[name])
    (_, _, _, unusual), *_ = _decode(Layout.of(Imu), [GOOD, BROKEN[name]])
    assert unusual.tolist() == [False, True]


def test_random_damage_decodes_as_protobuf_or_is_refused_like_it():
    rng = np.random.default_rng(18)
    lay = Layout.of(TruthPose)
    base = TruthPose(time_ns=123456789, latitude_deg=35.5, longitude_deg=139.8, yaw_rad=1.0, water_depth_m=20.0)
    base.q_nb.w, base.v_n.x, base.current_n.y = 1.0, 2.5, -0.3
    good = base.SerializeToString()
    decodable, refused = [], 0
    for _ in range(3000):
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            op = rng.integers(3)
            pos = int(rng.integers(len(b)))
            if op == 0:
                b[pos] = int(rng.integers(256))
            elif op == 1:
                del b[pos]
            else:
                b.insert(pos, int(rng.integers(256)))
        try:
            TruthPose.FromString(bytes(b))
        except DecodeError:
            refused += 1
            (_, _, _, unusual), *_ = _decode(lay, [bytes(b)])
            assert unusual[0], bytes(b).hex()
            continue
        decodable.append(bytes(b))
    assert refused > 100 and len(decodable) > 300
    unusual = _check_equal(lay, TruthPose, decodable)
    assert (~unusual).sum() > 100  # damaged but canonical messages go through the compiled path, still exact


def _file(path, payloads_by_topic):
    with DatasetWriter(path) as w:
        t = 1_600_000_000_000_000_000
        for topic, payloads in payloads_by_topic.items():
            for b in payloads:
                t += 10**7
                w.write_serialized(topic, BY_TOPIC[topic].message, b, t, t)


def _assert_same_trial(a, b):
    assert a.streams.keys() == b.streams.keys()
    for g in a.streams:
        sa, sb = a.streams[g], b.streams[g]
        assert list(sa) == list(sb), g
        for k in sa:
            assert sa[k].dtype == sb[k].dtype and sa[k].shape == sb[k].shape, (g, k)
            np.testing.assert_array_equal(sa[k].view(np.uint8), sb[k].view(np.uint8), err_msg=f"{g}.{k}")


def test_load_of_a_file_with_unusual_messages_equals_protobufs(tmp_path):
    path = tmp_path / "odd.mcap"
    no_v_n = GnssVelocity(time_ns=0, speed_mps=2.0, course_rad=0.5).SerializeToString()
    _file(path, {
        "/imu": [GOOD, *(UNUSUAL[k] for k in sorted(UNUSUAL) if k != "bool of 2"), GOOD],
        "/heading": [UNUSUAL["bool of 2"], Heading(time_ns=9, heading_rad=1.0).SerializeToString()],
        "/gnss/velocity": [no_v_n, GnssVelocity(speed_mps=1.0, course_rad=0.1, v_n={"x": 1.0}).SerializeToString()],
    })
    fast, ref = dataset.load(path), dataset.load(path, decoder="protobuf")
    _assert_same_trial(fast, ref)
    assert len(fast.imu) == len(UNUSUAL) + 1
    v = fast.gnss_vel["v_n"]
    np.testing.assert_allclose(v[0], [2.0 * np.cos(0.5), 2.0 * np.sin(0.5), 0.0], rtol=1e-15)  # no v_n: from course
    assert v[1].tolist() == [1.0, 0.0, 0.0]
    assert np.isnan(fast.heading["rot_rad_s"]).all()  # no has_rate_of_turn


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_load_refuses_a_broken_message_on_both_paths(tmp_path, name):
    path = tmp_path / "broken.mcap"
    _file(path, {"/imu": [GOOD, BROKEN[name]]})
    for decoder in ("wire", "protobuf"):
        with pytest.raises(CorruptDatasetError, match="does not decode as seatrial.v1.Imu"):
            dataset.load(path, decoder=decoder)


def test_simulated_trials_load_identically_on_both_paths(sim_trial):
    for seed, scenario in ((1, "tokyo-bay"), (2, "tokyo-bay"), (1, "static")):
        path = sim_trial(scenario=scenario, seed=seed, duration_s=300.0)
        _assert_same_trial(dataset.load(path), dataset.load(path, decoder="protobuf"))


def _values(spec, rng, n):
    """Random columns for a stream, zeros and special values included (as the simulator might give)."""
    lay = spec.layout
    s = {"t_ns": np.sort(rng.integers(10**18, 2 * 10**18, n))}
    for c in spec.columns:
        f = lay.descriptor.fields_by_name[c.field]
        width = len(f.message_type.fields) if f.message_type is not None else 0
        shape = (n, width) if width else (n,)
        if f.type == f.TYPE_BOOL:
            s[c.name] = rng.random(shape) < 0.5
        elif f.type in (f.TYPE_UINT32, f.TYPE_ENUM, f.TYPE_INT64):
            s[c.name] = np.where(rng.random(shape) < 0.3, 0, rng.integers(0, 2**31 - 1, shape))
        else:
            v = rng.normal(0, 100, shape)
            pick = rng.random(shape)
            v[pick < 0.2] = 0.0
            v[(pick >= 0.2) & (pick < 0.25)] = -0.0
            if not c.when:
                v[(pick >= 0.25) & (pick < 0.28)] = np.nan
            s[c.name] = v
    return s


def _protobuf_serialize(spec, s):
    """The reference: each message built field by field and serialized by protobuf."""
    lay = spec.layout
    n = len(s["t_ns"])
    extra = spec.derived(s) if spec.derived else {}
    out = []
    for i in range(n):
        m = spec.message(time_ns=int(s["t_ns"][i]))
        if spec.frame_id and "frame_id" in lay.descriptor.fields_by_name:
            m.frame_id = spec.frame_id
        for c in spec.columns:
            v = np.rad2deg(s[c.name][i]) if c.degrees else s[c.name][i]
            f = lay.descriptor.fields_by_name[c.field]
            if f.message_type is not None:
                sub = getattr(m, c.field)
                for g, x in zip(f.message_type.fields, v.tolist()):
                    setattr(sub, g.name, x)
            else:
                setattr(m, c.field, v.item())
            if c.when:
                setattr(m, c.when, not np.isnan(v))
        for k, v in extra.items():
            setattr(m, k, int(v[i]))
        out.append(m.SerializeToString())
    return out


@pytest.mark.parametrize("group", [s.group for s in STREAMS])
def test_serialize_is_byte_for_byte_protobuf(group):
    spec = BY_GROUP[group]
    s = _values(spec, np.random.default_rng(abs(hash(group)) % 2**32), 300)
    data, ends = serialize(spec, s)
    got = [data[a:b] for a, b in zip([0, *ends[:-1].tolist()], ends.tolist())]
    assert got == _protobuf_serialize(spec, s)


def test_serialize_refuses_integers_out_of_range_as_protobuf_does():
    spec = BY_GROUP["imu"]
    s = _values(spec, np.random.default_rng(1), 3)
    s["sequence"] = np.array([0, 2**32, 1])
    with pytest.raises(ValueError):
        Imu(sequence=2**32)
    with pytest.raises(ValueError, match="sequence"):
        serialize(spec, s)


def test_loading_in_small_batches_gives_the_same_arrays(sim_trial, monkeypatch):
    """load() decodes a batch of chunks at a time (bounded memory): many small batches, the same trial."""
    path = sim_trial(scenario="tokyo-bay", seed=1, duration_s=300.0)
    whole = dataset.load(path)
    monkeypatch.setattr(dataset._Batch, "BATCH_BYTES", 50_000)
    _assert_same_trial(dataset.load(path), whole)


def test_a_foreign_schema_with_high_field_numbers_is_decoded_by_protobuf_exactly():
    """A layout from a descriptor built at run time (as from a file's own schema), fields numbered past 63."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fdp = descriptor_pb2.FileDescriptorProto(name="odd.proto", package="odd", syntax="proto3")
    m = fdp.message_type.add(name="Odd")
    for name, number, t in (("time_ns", 1, 3), ("x", 2, 1), ("far", 100, 1), ("n", 70, 13)):
        m.field.add(name=name, number=number, type=t, label=1)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("odd.Odd"))
    lay = Layout.of(cls)
    payloads = [cls(time_ns=5, x=1.5).SerializeToString(), cls(time_ns=6, x=2.5, far=-3.0, n=9).SerializeToString()]
    assert ("far",) in lay.paths and ("n",) in lay.paths
    unusual = _check_equal(lay, cls, payloads)  # equal to protobuf leaf by leaf, "far" and "n" included
    assert unusual.tolist() == [False, True]  # the high-numbered fields go to protobuf
