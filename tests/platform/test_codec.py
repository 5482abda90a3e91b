import base64
import json

import numpy as np
import pytest

from pipescan.errors import RejectedMessage
from schemas import (ALL_MESSAGES, BY_SCHEMA, STREAMS, PackedArray, Pose, TvsSample, decode, encode, encode_json,
                     json_schema)


def make_pose(**kw):
    base = dict(stamp_ns=10, estimator="ekf", position_m=(1.0, 2.0, 3.0), rpy_rad=(0.0, 0.1, 0.2),
                speed_mps=0.01, yaw_rate_radps=0.0, travelled_m=1.0, covariance_diag=(0,) * 6)
    base.update(kw)
    return Pose(**base)


def test_round_trip_is_byte_identical():
    pose = make_pose()
    data = encode(pose)
    again = decode(data, Pose)
    assert again == pose
    assert encode(again) == data


def test_every_model_pins_name_and_version_and_is_registered():
    for model in ALL_MESSAGES:
        assert model.SCHEMA and model.VERSION >= 1
        assert model.model_fields["schema_name"].default == model.SCHEMA
        assert model.model_fields["schema_version"].default == model.VERSION
        assert BY_SCHEMA[model.SCHEMA] is model
        schema = json_schema(model)
        assert schema["$id"] == f"{model.SCHEMA}/v{model.VERSION}"
    for stream in STREAMS.values():
        assert stream.model in ALL_MESSAGES


@pytest.mark.parametrize("payload,reason", [
    (b"{not json", "bad_json"),
    (b"[]", "invalid"),
])
def test_malformed_payloads_are_classified(payload, reason):
    with pytest.raises(RejectedMessage) as err:
        decode(payload, Pose)
    assert err.value.reason == reason


def test_wrong_schema_and_wrong_version_are_told_apart():
    data = json.loads(encode(make_pose()))
    with pytest.raises(RejectedMessage) as err:
        decode(json.dumps(dict(data, schema_name="pipescan.raw.Imu")).encode(), Pose)
    assert err.value.reason == "wrong_schema"
    with pytest.raises(RejectedMessage) as err:
        decode(json.dumps(dict(data, schema_version=2)).encode(), Pose)
    assert err.value.reason == "wrong_version"


def test_nan_is_refused():
    with pytest.raises(Exception):
        make_pose(speed_mps=float("nan"))
    data = encode(make_pose()).replace(b'"speed_mps":0.01', b'"speed_mps":NaN')
    with pytest.raises(RejectedMessage):
        decode(data, Pose)


def test_packed_arrays_travel_as_standard_base64():
    arr = np.array([[1.5, -2.0, 3.25]] * 40, dtype=np.float64)  # bytes that need + and / in base64
    packed = PackedArray.from_numpy(arr)
    wire = json.loads(packed.model_dump_json())
    assert wire["dtype"] == "f8" and wire["shape"] == [40, 3]
    assert base64.b64decode(wire["data"], validate=True) == arr.tobytes()
    back = PackedArray.model_validate_json(packed.model_dump_json())
    np.testing.assert_array_equal(back.to_numpy(), arr)


def test_packed_array_size_must_match_shape():
    with pytest.raises(Exception, match="needs 24 bytes"):
        PackedArray(dtype="f8", shape=(3,), data=b"\x00" * 16)


def test_urlsafe_base64_is_refused():
    bad = {"dtype": "u1", "shape": [3], "data": "-_-_"}
    with pytest.raises(Exception):
        PackedArray.model_validate(bad)


def test_tvs_sample_refuses_negative_counts():
    with pytest.raises(Exception):
        TvsSample(stamp_ns=0, device_t_us=0, scan_id=0, ring_id=0, point_index=0, valid=True,
                  alpha_steps=0, gamma_steps=0, alpha_rad=0, gamma_rad=0, beta_rad=0, beta_step_rad=0,
                  k_requested=1, k_valid=1, period_counts_sum=-1, stop_counts_sum=0, sa_rpm=1,
                  duration_ns=0)


def make_batch(n=50):
    from schemas import PointBatch, PointTable
    rng = np.random.default_rng(1)
    points = PointTable.from_columns(
        xyz_m=rng.normal(size=(n, 3)), stamp_ns=np.arange(n, dtype=np.int64),
        point_index=np.arange(n, dtype=np.uint16), light=rng.random(n).astype(np.float32),
        flags=np.zeros(n, np.uint8), motion_m=np.zeros(n, np.float32))
    return PointBatch(stamp_ns=5, scan_id=1, ring_id=2, pass_index=0, pass_kind="outbound", side="left",
                      points=points, sensor_origin_m=(0, 0, 0), sensor_rpy_rad=(0, 0, 0))


@pytest.mark.parametrize("form", ["packed", "framed"])
def test_bus_form_and_archive_form_are_the_same_message(form):
    from schemas import PointBatch, encode_json, to_json_form
    from schemas.codec import MAGIC, MAGIC_PACKED, encode_framed
    batch = make_batch()
    bus, archive = (encode(batch) if form == "packed" else encode_framed(batch)), encode_json(batch)
    assert bus.startswith(MAGIC_PACKED if form == "packed" else MAGIC) and archive.startswith(b"{")
    assert len(bus) < len(archive)  # no base64 on the bus
    a, b = decode(bus, PointBatch), decode(archive, PointBatch)
    assert a == b == batch
    np.testing.assert_array_equal(a.points["xyz_m"], batch.points["xyz_m"])
    assert to_json_form(bus, PointBatch) == archive
    assert (encode(b) if form == "packed" else encode_framed(b)) == bus


def test_truncated_or_inconsistent_bus_form_is_refused():
    from schemas import PointBatch
    bus = encode(make_batch())
    for bad in (bus[:-1], bus[:12], bus + b"\x00"):
        with pytest.raises(RejectedMessage) as err:
            decode(bad, PointBatch)
        assert err.value.reason in ("bad_frame", "invalid")


def test_table_layout_is_pinned_per_stream():
    from schemas import PointTable
    with pytest.raises(ValueError, match="needs layout"):
        PointTable.from_columns(xyz_m=np.zeros((2, 3)))
    data = json.loads(encode_json(make_batch()))
    data["points"]["layout"] = "xyz_m:f8[3]"
    from schemas import PointBatch
    with pytest.raises(RejectedMessage):
        decode(json.dumps(data).encode(), PointBatch)


def test_table_size_must_match_layout():
    from schemas import PointBatch
    data = json.loads(encode_json(make_batch(4)))
    data["points"]["rows"] = 5
    with pytest.raises(RejectedMessage, match="needs"):
        decode(json.dumps(data).encode(), PointBatch)
