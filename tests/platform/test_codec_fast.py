"""The codec's fast paths: bus-form framing, inline blob references, sequence stamping, column views."""
import struct

import numpy as np
import pytest

from pipescan.errors import RejectedMessage
from schemas import PointBatch, PointTable, decode, encode, encode_json
from schemas.codec import MAGIC, encode_framed, with_seq


def make_batch(n=7, seq=0):
    rng = np.random.default_rng(n)
    points = PointTable.from_columns(
        xyz_m=rng.normal(size=(n, 3)), stamp_ns=np.arange(n, dtype=np.int64) * 3,
        point_index=np.arange(n, dtype=np.uint16), light=rng.random(n).astype(np.float32),
        flags=(np.arange(n) % 3).astype(np.uint8), motion_m=rng.random(n).astype(np.float32))
    return PointBatch(stamp_ns=5, seq=seq, scan_id=1, ring_id=2, pass_index=0, pass_kind="outbound", side="left",
                      points=points, sensor_origin_m=(0, 0, 0), sensor_rpy_rad=(0, 0, 0))


def frame(header: bytes, blobs: list[bytes], count: int | None = None) -> bytes:
    n = len(blobs) if count is None else count
    return b"".join([MAGIC, struct.pack("<I", len(header)), header, struct.pack("<I", n)]
                    + [struct.pack("<I", len(b)) for b in blobs] + blobs)


def header_and_blob(batch) -> tuple[bytes, bytes]:
    bus = encode_framed(batch)
    (hlen,) = struct.unpack_from("<I", bus, 4)
    return bus[8:8 + hlen], batch.points.data


@pytest.mark.parametrize("kind", [bytes, bytearray, memoryview])
def test_decode_accepts_any_buffer(kind):
    batch = make_batch()
    assert decode(kind(encode(batch)), PointBatch) == batch
    assert decode(kind(encode_json(batch)), PointBatch) == batch


def test_frame_built_here_matches_the_encoder():
    header, blob = header_and_blob(make_batch())
    assert frame(header, [blob]) == encode_framed(make_batch())


@pytest.mark.parametrize("case", ["count_beyond_frame", "header_beyond_frame", "blob_beyond_frame",
                                  "trailing_bytes", "only_magic"])
def test_bad_framing_is_refused_as_bad_frame(case):
    header, blob = header_and_blob(make_batch())
    bad = {
        "count_beyond_frame": frame(header, [blob], count=1 << 30),
        "header_beyond_frame": MAGIC + struct.pack("<I", 1 << 20) + header,
        "blob_beyond_frame": frame(header, [blob])[:-3],
        "trailing_bytes": frame(header, [blob]) + b"\x00",
        "only_magic": MAGIC,
    }[case]
    with pytest.raises(RejectedMessage) as err:
        decode(bad, PointBatch)
    assert err.value.reason == "bad_frame"


@pytest.mark.parametrize("ref, why", [(b"@blob:1", "does not name"), (b"@blob:x", "does not name"),
                                      (b"@blob:-1", "does not name")])
def test_blob_reference_must_name_a_blob(ref, why):
    header, blob = header_and_blob(make_batch())
    bad = frame(header.replace(b"@blob:0", ref), [blob])
    with pytest.raises(RejectedMessage, match=why) as err:
        decode(bad, PointBatch)
    assert err.value.reason == "invalid"


def test_blob_of_the_wrong_size_is_refused():
    header, blob = header_and_blob(make_batch())
    with pytest.raises(RejectedMessage, match="needs") as err:
        decode(frame(header, [blob[:-1]]), PointBatch)
    assert err.value.reason == "invalid"


def test_a_blob_reference_in_the_archive_form_is_not_a_reference():
    # without a frame there are no blobs: "@blob:0" is then just a string that is not base64
    header, _ = header_and_blob(make_batch())
    with pytest.raises(RejectedMessage, match="base64"):
        decode(header, PointBatch)


def test_decoded_blob_does_not_alias_the_received_buffer():
    batch = make_batch()
    buf = bytearray(encode(batch))
    got = decode(buf, PointBatch)
    buf[-8:] = b"\xff" * 8
    np.testing.assert_array_equal(got.points["motion_m"], batch.points["motion_m"])


def test_with_seq_is_model_copy():
    batch = make_batch(seq=0)
    stamped = with_seq(batch, 9)
    reference = batch.model_copy(update={"seq": 9})
    assert stamped == reference and stamped.seq == 9 and batch.seq == 0
    assert stamped.__pydantic_fields_set__ == reference.__pydantic_fields_set__
    assert "seq" not in PointBatch(**{k: getattr(batch, k) for k in PointBatch.model_fields if k != "seq"}).__pydantic_fields_set__
    assert encode(stamped) == encode(reference)
    assert with_seq(stamped, 9) is stamped  # frozen: nothing to copy
    with pytest.raises(Exception):
        stamped.seq = 1  # still frozen


@pytest.mark.parametrize("n", [0, 1, 5])
def test_columns_read_back(n):
    batch = make_batch(n)
    cols = dict(xyz_m=np.random.default_rng(n).normal(size=(n, 3)))
    table = batch.points
    for name in table.names:
        assert name in table
        col = table[name]
        assert col.shape[0] == n and not col.flags.writeable
    np.testing.assert_array_equal(table["xyz_m"], cols["xyz_m"])
    np.testing.assert_array_equal(table["stamp_ns"], np.arange(n) * 3)
    np.testing.assert_array_equal(table["flags"], np.arange(n) % 3)
    assert "nope" not in table
    with pytest.raises(KeyError, match="no column"):
        table["nope"]


def test_several_blobs_frame_and_refuse_like_one():
    # no stream model has two binary fields today; a test model does, so the general framing path runs
    from typing import ClassVar, Literal

    from schemas import Message, PackedArray

    class TwoArrays(Message):
        SCHEMA: ClassVar[str] = "test.TwoArrays"
        VERSION: ClassVar[int] = 1
        schema_name: Literal["test.TwoArrays"] = "test.TwoArrays"
        schema_version: Literal[1] = 1
        a: PackedArray
        b: PackedArray

    msg = TwoArrays(stamp_ns=1, a=PackedArray.from_numpy(np.arange(3.0)), b=PackedArray.from_numpy(np.arange(5, dtype=np.int32)))
    bus = encode(msg)
    assert struct.unpack_from("<I", bus, 8 + struct.unpack_from("<I", bus, 4)[0])[0] == 2
    got = decode(bus, TwoArrays)
    assert got == msg and decode(encode_json(msg), TwoArrays) == msg
    np.testing.assert_array_equal(got.b.to_numpy(), np.arange(5))
    for bad in (bus[:-1], bus + b"\x00"):
        with pytest.raises(RejectedMessage) as err:
            decode(bad, TwoArrays)
        assert err.value.reason == "bad_frame"
