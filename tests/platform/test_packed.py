"""Packed frames (schemas/packed.py): the same messages and the same verdicts as pydantic's
validation of the JSON header, for every field of every packed model."""
import math
import struct

import numpy as np
import pytest
from pydantic import ValidationError, field_validator

from pipescan.errors import RejectedMessage
from schemas import (ALL_MESSAGES, PointBatch, PointTable, RingSegmentation, RingTable, decode, encode, encode_json,
                     to_json_form)
from schemas.base import Message
from schemas.codec import MAGIC, MAGIC_PACKED, encode_framed, stamped_encoder_for, with_seq
from schemas.packed import compile_plan, plan_for


def point_batch(n=6, seed=0, **over):
    rng = np.random.default_rng(seed)
    points = PointTable.from_columns(
        xyz_m=rng.normal(size=(n, 3)), stamp_ns=np.arange(n, dtype=np.int64) * 7,
        point_index=np.arange(n, dtype=np.uint16), light=rng.random(n).astype(np.float32),
        flags=(np.arange(n) % 4).astype(np.uint8), motion_m=rng.random(n).astype(np.float32))
    fields = dict(stamp_ns=123456789, seq=4, scan_id=2, ring_id=9, pass_index=1, pass_kind="return", side="right",
                  pass_end=True, points=points, sensor_origin_m=(0.5, -1.25, 3.0), sensor_rpy_rad=(0.01, -0.02, 3.1))
    fields.update(over)
    return PointBatch(**fields)


def ring_segmentation(n=5, seed=1):
    from schemas import RING_COLUMNS
    rng = np.random.default_rng(seed)
    columns = {}
    for name, (dtype, shape) in RING_COLUMNS.items():
        columns[name] = (rng.random((n,) + shape) * 10).astype(np.dtype(dtype).newbyteorder("<") if dtype != "b1" else bool)
    points = RingTable.from_columns(**columns)
    return RingSegmentation(stamp_ns=77, seq=3, scan_id=1, ring_id=4, pass_index=0, pass_kind="rescan", side="left",
                            chainage_m=-2.5, axis_point_m=(0, 0, 0), axis_dir=(1, 0, 0), centre_m=(0.1, 0.2, 0.3),
                            radius_m=0.3048, radius_sigma_m=0.001, fit_rms_m=0.0004, coverage_deg=360, inliers=n,
                            points=points)


MESSAGES = {"PointBatch": point_batch, "RingSegmentation": ring_segmentation}


def test_the_table_carrying_models_are_packed_and_no_others():
    packed = {m.__name__ for m in ALL_MESSAGES if plan_for(m) is not None}
    assert packed == {"PointBatch", "RingSegmentation"}


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_packed_frame_decodes_to_the_message_the_json_header_decodes_to(name):
    message = MESSAGES[name]()
    packed, framed = encode(message), encode_framed(message)
    assert packed.startswith(MAGIC_PACKED) and framed.startswith(MAGIC)
    assert len(packed) < len(framed)
    a, b = decode(packed, type(message)), decode(framed, type(message))
    assert a == b == message
    # the same Python types, field by field, and the same fields counted as set
    assert {k: type(v) for k, v in a.__dict__.items()} == {k: type(v) for k, v in b.__dict__.items()}
    assert {k: type(v) for k, v in a.points.__dict__.items() if k != "data"} == \
        {k: type(v) for k, v in b.points.__dict__.items() if k != "data"}
    # the table's bytes: a read-only view of the (immutable) frame itself, not a copy of them
    view = a.points.data
    assert type(view) is memoryview and view.readonly and view.obj is packed
    assert view == b.points.data and bytes(view) == b.points.data and type(b.points.data) is bytes
    assert hash(a) == hash(b) and hash(a.points) == hash(message.points)
    assert type(a.points) is type(b.points)
    assert a.__pydantic_fields_set__ == b.__pydantic_fields_set__
    assert a.points.__pydantic_fields_set__ == b.points.__pydantic_fields_set__
    assert encode_json(a) == encode_json(message) == to_json_form(packed, type(message))
    assert encode(a) == packed
    with pytest.raises(ValidationError):
        a.seq = 1  # still frozen
    assert with_seq(a, 11).seq == 11


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_a_publisher_stamps_the_sequence_number_as_it_encodes(name):
    """What TypedPublisher.put sends is the stamped copy's frame, byte for byte, in every frame
    kind, without that copy being made (and the message itself keeps its own number)."""
    message = MESSAGES[name]()
    stamped = stamped_encoder_for(type(message))
    for seq in (0, 1, 12345, 2 ** 62):
        assert stamped(message, seq) == encode(with_seq(message, seq))
        assert decode(stamped(message, seq), type(message)).seq == seq
    assert message.seq != 0
    # past the struct's i8: the JSON-header frame, as encode would send it
    assert stamped(message, 2 ** 64).startswith(MAGIC)
    assert decode(stamped(message, 2 ** 64), type(message)).seq == 2 ** 64
    # a model without a plan
    from schemas import Health
    health = Health(stamp_ns=5, service="segmenter", state="running", uptime_s=1.0)
    assert stamped_encoder_for(Health)(health, 7) == encode(with_seq(health, 7))


@pytest.mark.parametrize("kind", [bytes, bytearray, memoryview])
def test_any_buffer_decodes_and_the_table_does_not_alias_it(kind):
    message = point_batch()
    buf = kind(bytearray(encode(message))) if kind is not bytes else encode(message)
    got = decode(buf, PointBatch)
    assert got == message
    # bytes cannot change: the table views them; a mutable buffer is copied, the copy is the table's
    assert type(got.points.data) is (memoryview if kind is bytes else bytes)
    if kind is not bytes:
        raw = buf.obj if kind is memoryview else buf
        raw[-4:] = b"\xff\xff\xff\xff"
        assert got == message


def _mutated(message, path, raw):
    """The packed frame of `message` with body value `path` replaced by `raw`."""
    plan = plan_for(type(message))
    frame = encode(message)
    values = list(plan.body.unpack_from(frame, len(plan.prefix)))
    values[plan.body_names.index(path)] = raw
    return plan.prefix + plan.body.pack(*values) + frame[plan.fixed_size:]


def _python_value(message, path, raw):
    """What `raw` in the struct means as a field value, for pydantic to judge."""
    field = path.split(".")[0]
    from typing import get_args
    ann = type(message).model_fields[field].annotation
    if path.endswith(".layout"):
        layouts = get_args(ann.model_fields["layout"].annotation)
        return layouts[raw] if raw < len(layouts) else "x:f8"
    values = get_args(ann)
    if values and isinstance(values[0], str):
        return values[raw] if raw < len(values) else "no such value"
    return raw


def _cases(message):
    plan = plan_for(type(message))
    for path, code in zip(plan.body_names, plan.body.format.lstrip("<")):
        if path.endswith(".rows"):
            continue  # rows decide the frame's length: tested on their own below
        if code == "q":
            raws = [0, 5, -1, -(2 ** 63)]
        elif code == "d":
            raws = [0.0, -0.0, 359.5, 360.0, 360.25, -1e-300, -2.0, math.inf, -math.inf, math.nan, 1e308]
        else:
            raws = [0, 1, 2, 3, 255]
        for raw in raws:
            yield path, raw


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_every_field_gets_the_verdict_pydantic_gives(name):
    message = MESSAGES[name]()
    model = type(message)
    checked = {"accepted": 0, "refused": 0}
    for path, raw in _cases(message):
        data = message.model_dump()
        field, _, sub = path.partition(".")
        value = _python_value(message, path, raw)
        if sub == "layout":
            data[field]["layout"] = value
        elif sub:
            items = list(data[field])
            items[int(sub)] = value
            data[field] = tuple(items)
        else:
            data[field] = value
        try:
            expected = model.model_validate(data)
        except ValidationError:
            expected = None
        frame = _mutated(message, path, raw)
        if expected is None:
            with pytest.raises(RejectedMessage) as err:
                decode(frame, model)
            assert err.value.reason == "invalid" and path in err.value.detail, (path, raw)
            checked["refused"] += 1
        else:
            got = decode(frame, model)
            assert got == expected, (path, raw)
            assert encode_json(got) == encode_json(expected)
            checked["accepted"] += 1
    assert checked["accepted"] > 10 and checked["refused"] > 10  # both verdicts were exercised


@pytest.mark.parametrize("cut", ["one_byte", "body", "prefix", "magic_only", "extra_byte", "rows_too_many",
                                 "rows_too_few"])
def test_bad_framing_is_refused_as_bad_frame(cut):
    message = point_batch()
    plan = plan_for(PointBatch)
    frame = encode(message)
    rows_at = plan.body_names.index("points.rows")
    values = list(plan.body.unpack_from(frame, len(plan.prefix)))

    def with_rows(rows):
        values[rows_at] = rows
        return plan.prefix + plan.body.pack(*values) + frame[plan.fixed_size:]

    bad = {"one_byte": frame[:-1], "body": frame[:plan.fixed_size - 3], "prefix": frame[:len(plan.prefix) - 2],
           "magic_only": MAGIC_PACKED, "extra_byte": frame + b"\x00", "rows_too_many": with_rows(len(message.points) + 1),
           "rows_too_few": with_rows(0)}[cut]
    with pytest.raises(RejectedMessage) as err:
        decode(bad, PointBatch)
    assert err.value.reason == "bad_frame", err.value.detail


def test_another_schema_or_version_or_field_set_is_refused_by_name():
    frame = encode(point_batch())
    with pytest.raises(RejectedMessage) as err:
        decode(frame.replace(b"PointBatch", b"PointBatcx", 1), PointBatch)
    assert err.value.reason == "wrong_schema"
    with pytest.raises(RejectedMessage) as err:
        decode(frame, RingSegmentation)  # a packed model, but not this one
    assert err.value.reason == "wrong_schema" and "PointBatch" in err.value.detail
    from schemas import Pose
    with pytest.raises(RejectedMessage) as err:
        decode(frame, Pose)  # a model that is never packed
    assert err.value.reason == "wrong_schema"
    plan = plan_for(PointBatch)
    name_end = 5 + len(PointBatch.SCHEMA)
    version_2 = frame[:name_end] + struct.pack("<H", 2) + frame[name_end + 2:]
    with pytest.raises(RejectedMessage) as err:
        decode(version_2, PointBatch)
    assert err.value.reason == "wrong_version" and "got 2" in err.value.detail
    other_fields = frame[:name_end + 2] + b"\x00\x00\x00\x00" + frame[len(plan.prefix):]
    with pytest.raises(RejectedMessage) as err:
        decode(other_fields, PointBatch)
    assert err.value.reason == "wrong_version" and "VERSION" in err.value.detail


def test_values_the_struct_cannot_hold_travel_in_the_json_header_frame():
    huge = point_batch(stamp_ns=2 ** 64)  # valid (ge=0, no upper bound) but past i8
    frame = encode(huge)
    assert frame.startswith(MAGIC)
    assert decode(frame, PointBatch) == huge
    unvalidated = PointBatch.model_construct(**{**point_batch().__dict__, "pass_kind": "sideways"})
    frame = encode(unvalidated)
    assert frame.startswith(MAGIC)  # not packed: its receiver validates it in full and refuses it
    with pytest.raises(RejectedMessage) as err:
        decode(frame, PointBatch)
    assert err.value.reason == "invalid"


class _WithText(Message):
    SCHEMA = "test.WithText"
    VERSION = 1
    schema_name: str = "test.WithText"
    schema_version: int = 1
    note: str
    points: PointTable


class _WithValidator(Message):
    SCHEMA = "test.WithValidator"
    VERSION = 1
    from typing import Literal as _L
    schema_name: _L["test.WithValidator"] = "test.WithValidator"
    schema_version: _L[1] = 1
    ring_id: int
    points: PointTable

    @field_validator("ring_id")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("even")
        return v


def test_a_model_the_plan_cannot_state_keeps_the_json_header_frame():
    assert compile_plan(_WithText) is None
    assert compile_plan(_WithValidator) is None
    m = _WithValidator(stamp_ns=1, ring_id=3, points=point_batch().points)
    frame = encode(m)
    assert frame.startswith(MAGIC) and decode(frame, _WithValidator) == m


def test_plans_describe_themselves_and_the_description_is_the_fingerprint():
    import zlib
    plan = plan_for(PointBatch)
    assert plan.prefix.endswith(struct.pack("<HI", PointBatch.VERSION, zlib.crc32(plan.description.encode())))
    assert "pass_kind:literal('outbound', 'return', 'rescan')" in plan.description
    assert "def decode" in plan.source and "def encode" in plan.source
