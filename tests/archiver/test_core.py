import base64
import json
import math

import numpy as np
import pytest

from pipescan.errors import RejectedMessage
from pipescan.geometry import rpy_matrix
from schemas import STREAMS, Battery, Health, PointBatch, PointTable, Pose, encode, encode_json, json_schema
from schemas.codec import encode_framed
from services.archiver import foxglove
from services.archiver.core import (ArchiveCore, ArchiveRecord, ChannelRegistry, ChunkPolicy, StreamOrder,
                                    chunk_order)

STD_B64 = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/=")


def battery(stamp, seq=0):
    return Battery(stamp_ns=stamp, seq=seq, device_t_us=1, voltage_v=12.0, state_of_charge=0.5)


def pose(stamp, seq=0, rpy=(0.0, 0.0, 0.0)):
    return Pose(stamp_ns=stamp, seq=seq, estimator="ekf", position_m=(1.0, 2.0, 0.5), rpy_rad=rpy, speed_mps=0.1,
                yaw_rate_radps=0.0, travelled_m=1.0, covariance_diag=(0.0,) * 6)


def batch(n=20, stamp=5, seq=0):
    # bytes chosen so their base64 needs '+' and '/': the alphabet Foxglove and the URL-safe one differ on
    xyz = np.full((n, 3), np.frombuffer(b"\xfb\xff\xbf\xfe\xfb\xff\xbf\xfe", dtype="<f8")[0])
    xyz[:, 0] = np.linspace(0, 1, n)
    return PointBatch(stamp_ns=stamp, seq=seq, scan_id=1, ring_id=2, pass_index=0, pass_kind="outbound", side="left",
                      points=PointTable.from_columns(
                          xyz_m=xyz, stamp_ns=np.arange(n, dtype=np.int64), point_index=np.arange(n, dtype=np.uint16),
                          light=np.full(n, 0.25, dtype=np.float32), flags=(np.arange(n) % 3).astype(np.uint8),
                          motion_m=np.zeros(n, dtype=np.float32)),
                      sensor_origin_m=(0.0, 0.0, 0.0), sensor_rpy_rad=(0.0, 0.0, 0.0))


def test_registry_holds_every_stream_health_and_views_with_their_json_schemas():
    reg = ChannelRegistry()
    topics = [spec.topic for spec in reg]
    assert topics[:len(STREAMS)] == list(STREAMS)
    assert "health/archiver" in reg and "foxglove/cloud/points" in reg
    assert [spec.rank for spec in reg] == list(range(len(topics)))
    spec = reg.get("state/pose")
    assert spec.schema_name == "pipescan.state.Pose"
    assert json.loads(spec.schema_data) == json.loads(json.dumps(json_schema(Pose)))
    assert spec.metadata == {"category": "derived", "schema_version": "1"}
    assert reg.get("foxglove/tf").schema_name == "foxglove.FrameTransform"
    # a service the graph does not know still gets a health channel, after the known ones
    late = reg.get("health/visitor")
    assert late.rank == len(topics)
    with pytest.raises(KeyError):
        reg.get("no/such/stream")


def test_accepted_bytes_are_written_exactly_as_received():
    core = ArchiveCore()
    payload = encode(battery(10, 0))
    message, records = core.accept("raw/battery", payload)
    assert message.stamp_ns == 10
    assert [(r.topic, r.stamp_ns, r.seq, r.data) for r in records] == [("raw/battery", 10, 0, payload)]
    # valid but not our codec's bytes: written as received, and counted
    spaced = json.dumps(json.loads(encode(battery(11, 1)))).encode()
    _, records = core.accept("raw/battery", spaced)
    assert records[0].data == spaced and core.non_canonical == 1


@pytest.mark.parametrize("stream,payload,reason", [
    ("no/such", b"{}", "unknown_stream"),
    ("raw/battery", b"{not json", "bad_json"),
    ("raw/battery", encode(pose(1)), "wrong_schema"),
    ("raw/battery", encode(battery(1)).replace(b'"schema_version":1', b'"schema_version":7'), "wrong_version"),
    ("raw/battery", encode(battery(1)).replace(b'"voltage_v":12.0', b'"voltage_v":-1.0'), "invalid"),
])
def test_rejects_carry_a_reason(stream, payload, reason):
    with pytest.raises(RejectedMessage) as err:
        ArchiveCore().accept(stream, payload)
    assert err.value.reason == reason


def test_duplicates_are_refused_on_data_streams_but_not_on_health():
    core = ArchiveCore()
    core.accept("raw/battery", encode(battery(1, 5)))
    with pytest.raises(RejectedMessage) as err:
        core.accept("raw/battery", encode(battery(2, 5)))
    assert err.value.reason == "duplicate"
    h = Health(stamp_ns=0, service="segmenter", state="running", uptime_s=1.0)
    core.accept("health/segmenter", encode(h))
    core.accept("health/segmenter", encode(h))  # a restarted service starts its health over


def test_chunk_closes_at_its_size():
    policy = ChunkPolicy(max_bytes=1000, max_age_ns=10**18)
    rec = ArchiveRecord("raw/battery", 1, 0, b"x" * 200)
    closes = [policy.add(rec) for _ in range(5)]
    assert closes == [False, False, False, False, True]
    policy.reset()
    assert policy.size == 0 and not policy.add(rec)


def test_chunk_age_runs_on_the_archive_watermark_not_on_late_stamps():
    policy = ChunkPolicy(max_bytes=10**9, max_age_ns=1000)
    assert not policy.add(ArchiveRecord("raw/imu", 5000, 0, b"x"))
    # a derived message far behind in sensor time does not make the chunk "old"
    assert not policy.add(ArchiveRecord("analysis/defects", 100, 0, b"x"))
    assert not policy.add(ArchiveRecord("raw/imu", 5999, 1, b"x"))
    assert policy.add(ArchiveRecord("raw/imu", 6000, 2, b"x"))


def test_chunk_order_is_by_stamp_then_topic_then_seq_and_keeps_each_stream_in_seq_order():
    reg = ChannelRegistry()
    order = StreamOrder()
    records = [ArchiveRecord("raw/imu", 20, 0, b""), ArchiveRecord("raw/tvs", 20, 0, b""),
               ArchiveRecord("analysis/defects", 30, 0, b""), ArchiveRecord("analysis/defects", 10, 1, b""),
               ArchiveRecord("raw/tvs", 25, 1, b"")]
    for rec in records:  # in arrival order
        order.assign([rec])
    out = [(r.topic, r.seq) for r in chunk_order(records, reg)]
    # the defect revised from an older ring (stamp 10) stays after its predecessor
    assert out == [("raw/tvs", 0), ("raw/imu", 0), ("raw/tvs", 1), ("analysis/defects", 0), ("analysis/defects", 1)]


@pytest.mark.parametrize("encoder, magic", [(encode, b"PSB\x02"), (encode_framed, b"PSB\x01")])
def test_binary_fields_are_archived_as_standard_base64_as_foxglove_expects(encoder, magic):
    b = batch()
    bus_form = encoder(b)
    assert bus_form[:4] == magic  # raw blobs on the bus (packed frame, or JSON header frame) ...
    _, records = ArchiveCore().accept("cloud/points", bus_form)
    stored = records[0].data
    assert stored == encode_json(b)  # ... compact JSON in the recording
    data = json.loads(stored)["points"]["data"]
    assert set(data) <= STD_B64 and ("+" in data or "/" in data)
    assert base64.b64decode(data, validate=True) == b.points.data
    # what pydantic's default for bytes would have given is URL-safe; the codec refuses that alphabet
    urlsafe = base64.urlsafe_b64encode(b.points.data).decode()
    assert urlsafe != data
    with pytest.raises(RejectedMessage) as err:
        ArchiveCore().accept("cloud/points", stored.replace(data.encode(), urlsafe.encode()))
    assert err.value.reason == "invalid"


def test_json_form_is_kept_as_received():
    core = ArchiveCore()
    stored = encode_json(batch())
    _, records = core.accept("cloud/points", stored)
    assert records[0].data == stored and core.non_canonical == 0


def test_point_cloud_view_follows_foxglove_point_cloud():
    b = batch(n=7)
    topic, data = foxglove.view_of("cloud/points", b)
    assert topic == "foxglove/cloud/points"
    msg = json.loads(data)
    assert msg["timestamp"] == {"sec": 0, "nsec": 5} and msg["frame_id"] == "ccs1"
    raw = base64.b64decode(msg["data"], validate=True)
    assert set(msg["data"]) <= STD_B64
    assert len(raw) == 7 * msg["point_stride"]
    fields = {f["name"]: f for f in msg["fields"]}
    assert fields["x"]["type"] == foxglove.FLOAT64 and fields["flags"]["type"] == foxglove.UINT8
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(7, msg["point_stride"])
    x = rows[:, fields["x"]["offset"]:fields["x"]["offset"] + 8].copy().view("<f8").ravel()
    flags = rows[:, fields["flags"]["offset"]]
    np.testing.assert_array_equal(x, b.points["xyz_m"][:, 0])
    np.testing.assert_array_equal(flags, b.points["flags"])
    for name in foxglove.SCHEMAS[foxglove.POINT_CLOUD]["required"]:
        assert name in msg


def test_frame_transform_view_rotates_like_the_pose():
    rpy = (0.1, -0.3, 2.0)
    topic, data = foxglove.view_of("state/pose", pose(3_000_000_123, rpy=rpy))
    msg = json.loads(data)
    assert topic == "foxglove/tf" and msg["timestamp"] == {"sec": 3, "nsec": 123}
    assert (msg["parent_frame_id"], msg["child_frame_id"]) == ("ccs1", "base_link")
    q = msg["rotation"]
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    from_q = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(from_q, rpy_matrix(*rpy), atol=1e-12)
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0)
    assert json.dumps(msg, separators=(",", ":")).encode() == data  # plain compact JSON
