"""The one codec of the bus and the archive.

Two encodings of one model, both deterministic, converting into each other without loss:

    archive form   compact JSON; binary fields standard base64. What MCAP channels hold (encoding
                   `json`, schema `jsonschema`), what tools read and what digests are taken of.
    bus form       for a message without binary fields: the archive form itself. A message
                   with one packed table whose other fields are plain numbers, literals and
                   tuples of floats (point batches, ring segmentations): a packed frame,
                   MAGIC_PACKED "PSB\x02", name, version, fingerprint, the fields in one struct,
                   the table's bytes (schemas/packed.py). Any other message with binary fields:
                   MAGIC "PSB\x01", u32 header length, the JSON header (each binary field
                   "@blob:<i>"), then the blobs. Point arrays cross the bus packed: no base64, no
                   JSON strings.

`decode` accepts every form, so a replay can publish archived bytes as they are, and a receiver
takes the JSON-header frame of a sender that could not pack a message (an int past 64 bits).
"""
from __future__ import annotations

import struct
from typing import Callable, TypeVar

from pydantic import ValidationError

from pipescan.errors import RejectedMessage

from .base import Message
from .packed import (MAGIC_PACKED, _Unpackable, _new, _set_dict, _set_extra, _set_fields_set, _set_private,
                     diagnose_prefix, plan_for)

M = TypeVar("M", bound=Message)
MAGIC = b"PSB\x01"
BUS_FRAME_MAGICS = (MAGIC, MAGIC_PACKED)
_LEN = struct.Struct("<I")
_BLOB_LEN = struct.Struct("<I")


def is_bus_frame(data: bytes | bytearray | memoryview) -> bool:
    """Whether `data` is one of the bus's binary frames (not the archive's JSON)."""
    return bytes(data[:4]) in BUS_FRAME_MAGICS


def encode(message: Message) -> bytes:
    """Bus form."""
    plan = plan_for(type(message))
    if plan is not None:
        try:
            return plan.encode(message)
        except _Unpackable:
            pass  # values the struct cannot hold: the JSON-header frame carries them
    return encode_framed(message)


def encoder_for(model: type[M]) -> Callable[[M], bytes]:
    """`encode` for messages of exactly one model, its packed plan bound once (a publisher's)."""
    plan = plan_for(model)
    if plan is None:
        return encode
    encode_packed = plan.encode

    def encode_one(message: M) -> bytes:
        if type(message) is model:
            try:
                return encode_packed(message)
            except _Unpackable:
                pass
        return encode(message)

    return encode_one


def stamped_encoder_for(model: type[M]) -> Callable[[M, int], bytes]:
    """`encoder_for(model)(with_seq(message, seq))`, what a publisher sends: a packed model gets
    the sequence number written into its frame, without the stamped copy of the message."""
    plan = plan_for(model)
    if plan is None:
        return lambda message, seq: encode(with_seq(message, seq))
    encode_packed = plan.encode

    def encode_stamped(message: M, seq: int) -> bytes:
        if type(message) is model:
            try:
                return encode_packed(message, seq)
            except _Unpackable:
                pass
        return encode(with_seq(message, seq))

    return encode_stamped


def encode_framed(message: Message) -> bytes:
    """Bus form with a JSON header (MAGIC), for any message."""
    blobs: list[bytes] = []
    header = message.__pydantic_serializer__.to_json(message, context={"blobs": blobs})
    if not blobs:
        return header
    parts = [MAGIC, _LEN.pack(len(header)), header, _LEN.pack(len(blobs))]
    for blob in blobs:
        parts.append(_BLOB_LEN.pack(len(blob)))
    parts.extend(blobs)
    return b"".join(parts)


def with_seq(message: M, seq: int) -> M:
    """`message.model_copy(update={"seq": seq})`, without its generic machinery: this runs for every
    message stamped in process. Messages are frozen, so the fields themselves are shared, not copied."""
    if message.seq == seq and "seq" in message.__pydantic_fields_set__:
        return message
    if message.__pydantic_extra__ is not None or message.__pydantic_private__ is not None:
        return message.model_copy(update={"seq": seq})
    fields = message.__dict__.copy()
    fields["seq"] = seq
    stamped = _new(type(message))  # model_construct, written out (schemas/packed.py)
    _set_dict(stamped, fields)
    _set_fields_set(stamped, message.__pydantic_fields_set__ | _SEQ)
    _set_extra(stamped, None)
    _set_private(stamped, None)
    return stamped


_SEQ = frozenset(("seq",))


def encode_json(message: Message) -> bytes:
    """Archive form."""
    return message.__pydantic_serializer__.to_json(message)


def to_json_form(data: bytes, model: type[M]) -> bytes:
    """Archive form of bytes in either form (validating them on the way)."""
    if not is_bus_frame(data):
        decode(data, model)
        return bytes(data)
    return encode_json(decode(data, model))


def decode(data: bytes | bytearray | memoryview, model: type[M]) -> M:
    """Validate `data` (either form) as `model`; raise RejectedMessage with a short reason class
    otherwise. Reasons: bad_json, bad_frame, wrong_schema, wrong_version, invalid.

    pydantic-core parses and validates the JSON in one pass (no json.loads, no intermediate dict);
    blobs stay views on `data` until the field validator copies each into its bytes. A packed
    frame is read from `data` in place (a bytearray or memoryview is not copied first); its
    table's bytes are a read-only view of `data` if `data` is bytes (immutable: the message keeps
    the frame alive, nothing is copied), else copied once into the message."""
    if data[:4] == MAGIC_PACKED:
        plan = plan_for(model)
        if plan is None or data[:len(plan.prefix)] != plan.prefix:
            raise diagnose_prefix(data, model, plan)
        return plan.decode(data, len(data))
    if not isinstance(data, bytes):
        data = bytes(data)
    validator = model.__pydantic_validator__
    try:
        if data[:4] == MAGIC:
            header, blobs = _split(data)
            return validator.validate_json(header, context={"blobs": blobs})
        return validator.validate_json(data)
    except ValidationError as exc:
        raise RejectedMessage(_classify(exc), _summarise(exc)) from None


def decoder_for(model: type[M]) -> Callable[[bytes], M]:
    """`decode(data, model)` for one model, with its packed frame's check bound once: for a
    subscription, which decodes the same model for every message it receives."""
    plan = plan_for(model)
    if plan is None:
        return lambda data: decode(data, model)
    prefix, decode_packed = plan.prefix, plan.decode

    def decode_one(data: bytes) -> M:
        if type(data) is bytes and data.startswith(prefix):
            return decode_packed(data, len(data))  # type: ignore[return-value]
        return decode(data, model)

    return decode_one


_SIZES: dict[int, struct.Struct] = {}
_ONE_BLOB = struct.Struct("<II")  # blob count, first blob's length


def _split(data: bytes) -> tuple[bytes, list[memoryview]]:
    """Header and blobs of a bus-form message; every length is checked against the frame."""
    size = len(data)
    try:
        (hlen,) = _LEN.unpack_from(data, 4)
        pos = 8 + hlen
        count, first = _ONE_BLOB.unpack_from(data, pos) if pos + 8 <= size else (_LEN.unpack_from(data, pos)[0], 0)
        pos += 4
        if count == 1:  # a point batch: one table
            if pos + 4 + first != size:
                raise RejectedMessage("bad_frame", f"packed message of {size} bytes does not match its lengths")
            return data[8:8 + hlen], [memoryview(data)[pos + 4:]]
        sizes_struct = _SIZES.get(count)
        if sizes_struct is None:
            if 4 * count > size:
                raise struct.error
            sizes_struct = struct.Struct(f"<{count}I")
            if count <= 64:
                _SIZES[count] = sizes_struct
        sizes = sizes_struct.unpack_from(data, pos)
    except struct.error:
        raise RejectedMessage("bad_frame", "packed message truncated") from None
    pos += 4 * count
    if pos + sum(sizes) != size:
        raise RejectedMessage("bad_frame", f"packed message of {size} bytes does not match its lengths")
    view = memoryview(data)
    blobs = []
    for blob_size in sizes:
        blobs.append(view[pos:pos + blob_size])
        pos += blob_size
    return data[8:8 + hlen], blobs


def _classify(exc: ValidationError) -> str:
    errors = exc.errors(include_url=False)
    for err in errors:
        if err["type"] in ("json_invalid", "json_type"):
            return "bad_json"
    for err in errors:
        if err["loc"] and err["loc"][0] == "schema_name":
            return "wrong_schema"
    for err in errors:
        if err["loc"] and err["loc"][0] == "schema_version":
            return "wrong_version"
    return "invalid"


def _summarise(exc: ValidationError, limit: int = 3) -> str:
    parts = []
    for err in exc.errors(include_url=False)[:limit]:
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        parts.append(f"{loc}: {err['msg']}")
    more = exc.error_count() - limit
    if more > 0:
        parts.append(f"... {more} more")
    return "; ".join(parts)


def json_schema(model: type[Message]) -> dict:
    """JSON Schema of a model, as written into MCAP channels (encoding 'jsonschema')."""
    schema = model.model_json_schema(mode="serialization")
    schema.setdefault("title", model.SCHEMA or model.__name__)
    schema["$id"] = f"{model.SCHEMA}/v{model.VERSION}"
    return schema
