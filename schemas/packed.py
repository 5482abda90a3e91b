"""Packed frames: the bus form of a message that carries one packed table (point batches, ring
segmentations), its other fields in one fixed little-endian struct instead of a JSON header.

    MAGIC_PACKED  b"PSB\\x02"
    u8            length of the schema name
    name          the model's SCHEMA, ASCII
    u16           the model's VERSION
    u32           fingerprint: CRC-32 of the plan (field names, kinds, bounds, literal values, layouts)
    struct        every other field in declaration order (below)
    table bytes   to the end of the frame, exactly rows * row bytes of the layout

    int     i8    bounds of the field (ge, gt, le, lt) checked
    float   f8    finite unless the model allows inf/nan; bounds checked
    bool    u1    0 or 1
    Literal u1    index into the Literal's values
    tuple   f8 x n of floats, each finite
    table   u1 layout index into the table's Literal layouts, u4 rows; its bytes come last

Why: validating the JSON header of a point batch with pydantic cost more than everything else on
a message's path, raw Zenoh included. Every check pydantic makes on these field kinds is a range or
membership test, so a plan compiled from the model's own field definitions makes the same checks
after one struct unpack, then builds the instances without validating a second time (what
`model_construct` does, minus its generic machinery). tests/platform/test_packed.py holds the two
decoders to the same verdicts. A model with any other kind of field, or with validators or
serializers of its own, has no plan and keeps the JSON-header frame (codec.py).

The name and version travel in every frame, so a frame of another schema or version is refused as
wrong_schema or wrong_version before anything else is read; the fingerprint refuses a peer whose
model differs under the same version (someone changed a field and forgot VERSION) instead of
misreading its struct.
"""
from __future__ import annotations

import math
import struct
import typing
import zlib
from dataclasses import dataclass
from typing import Any, Callable

from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel

from pipescan.errors import RejectedMessage

from .base import Message, PackedTable, _layout_index

MAGIC_PACKED = b"PSB\x02"
_PREFIX_TAIL = struct.Struct("<HI")  # version, fingerprint


class _NoPlan(Exception):
    """The model has a field this compiler does not cover: it keeps the JSON-header frame."""


@dataclass(frozen=True)
class PackedPlan:
    model: type[Message]
    prefix: bytes                       # magic, name, version, fingerprint
    body: struct.Struct                 # the fields after the prefix
    body_names: tuple[str, ...]         # what each of body's values is ("points.rows", "sensor_origin_m.0")
    fixed_size: int                     # prefix + struct: where the table's bytes start
    description: str                    # what the fingerprint is taken of
    source: str                         # the generated encoder and decoder (for reading, debugging)
    encode: Callable[..., bytes]        # (message, seq=None); raises _Unpackable for values the struct cannot hold
    decode: Callable[[Any, int], Message]  # (buffer, its length) after the prefix matched


class _Unpackable(Exception):
    """These values do not fit the struct (an int past i8, a model built without validation):
    the message is sent in the JSON-header frame instead, whose receiver validates it in full."""


_BOUND_OPS = ((Ge, "ge", "<", "greater than or equal to"), (Gt, "gt", "<=", "greater than"),
              (Le, "le", ">", "less than or equal to"), (Lt, "lt", ">=", "less than"))


def _bounds(field: Any) -> list[tuple[str, str, object]]:
    """(failing comparison, words, limit) for each bound of a field; _NoPlan for other metadata."""
    out = []
    for item in field.metadata:
        for kind, attr, fails, words in _BOUND_OPS:
            if isinstance(item, kind):
                out.append((fails, words, getattr(item, attr)))
                break
        else:
            raise _NoPlan(f"metadata {item!r}")
    return out


def _no_decorators(cls: type) -> None:
    d = cls.__pydantic_decorators__
    if any((d.validators, d.field_validators, d.root_validators, d.field_serializers,
            d.model_serializers, d.model_validators, d.computed_fields)):
        raise _NoPlan(f"{cls.__name__} has validators or serializers of its own")


def _literal_values(annotation: Any) -> tuple | None:
    return typing.get_args(annotation) if typing.get_origin(annotation) is typing.Literal else None


def compile_plan(model: type[Message]) -> PackedPlan | None:
    """The packed plan of `model`, or None if it cannot have one."""
    try:
        return _compile(model)
    except _NoPlan:
        return None


def _compile(model: type[Message]) -> PackedPlan:
    _no_decorators(model)
    if model.model_config.get("extra") != "forbid" or not model.SCHEMA:
        raise _NoPlan("not a concrete message")
    name = model.SCHEMA.encode("ascii")
    if len(name) > 255:
        raise _NoPlan("schema name too long")
    finite = not model.model_config.get("allow_inf_nan", True)

    fmt = ["<"]
    desc: list[str] = [f"{model.SCHEMA}/{model.VERSION}"]
    consts: dict[str, Any] = {}
    unpacked: list[str] = []      # names of the struct's values, in order
    body_names: list[str] = []    # the same, as field paths
    checks: list[str] = []        # the slow path's lines, in field order, each raising on a bad value
    fast: list[str] = []          # the fast path's conditions: any true sends the frame to the slow path
    finite_terms: list[str] = []  # floats that must be finite: a sum of value * 0.0 is 0.0 only if all are
    built: list[str] = []         # the model's __dict__ items (a Literal or bool index past its
                                  # values raises IndexError there, which also takes the slow path)
    packed: list[str] = []        # encoder expressions, in struct order
    table = None
    table_build = ("", "")        # the table's class and its __dict__, as expressions

    def fail(loc: str, msg: str, value: str) -> str:
        return f"_invalid({loc!r}, {msg!r}, {value})"

    for i, (fname, field) in enumerate(model.model_fields.items()):
        ann = field.annotation
        values = _literal_values(ann)
        if fname in ("schema_name", "schema_version"):
            expected = model.SCHEMA if fname == "schema_name" else model.VERSION
            if values != (expected,) or field.metadata:
                raise _NoPlan(f"{fname} must be Literal[{expected!r}]")
            consts[f"K{i}"] = expected
            built.append(f"{fname!r}: K{i}")
            packed_check = f"d[{fname!r}] != K{i}"
            checks_enc = consts.setdefault("_enc_checks", [])
            checks_enc.append(packed_check)
            continue
        v = f"v{i}"
        if values is not None:
            if field.metadata or not values or len(values) > 255 or len({type(x) for x in values}) != 1 \
                    or type(values[0]) not in (str, int):
                raise _NoPlan(f"{fname}: Literal of {values!r}")
            fmt.append("B")
            unpacked.append(v)
            body_names.append(fname)
            consts[f"V{i}"] = values
            consts[f"I{i}"] = {x: k for k, x in enumerate(values)}
            shown = " or ".join(repr(x) for x in values)
            checks.append(f"if {v} >= {len(values)}: {fail(fname, 'Input should be ' + shown, v)}")
            built.append(f"{fname!r}: V{i}[{v}]")
            packed.append(f"I{i}[d[{fname!r}]]")
            desc.append(f"{fname}:literal{values!r}")
        elif ann is bool:
            if field.metadata:
                raise _NoPlan(f"{fname}: constrained bool")
            fmt.append("B")
            unpacked.append(v)
            body_names.append(fname)
            checks.append(f"if {v} > 1: {fail(fname, 'Input should be a valid boolean (0 or 1)', v)}")
            built.append(f"{fname!r}: _BOOL[{v}]")
            packed.append(f"d[{fname!r}]")  # struct's B takes True/False as 1/0
            desc.append(f"{fname}:bool")
        elif ann is int or ann is float:
            fmt.append("q" if ann is int else "d")
            unpacked.append(v)
            body_names.append(fname)
            if ann is float and finite:
                checks.append(f"if not -_INF < {v} < _INF: {fail(fname, 'Input should be a finite number', v)}")
                finite_terms.append(v)
            for k, (fails, words, limit) in enumerate(_bounds(field)):
                if not isinstance(limit, (int, float)) or isinstance(limit, bool):
                    raise _NoPlan(f"{fname}: bound {limit!r}")
                consts[f"B{i}_{k}"] = limit
                checks.append(f"if {v} {fails} B{i}_{k}: {fail(fname, f'Input should be {words} {limit}', v)}")
                fast.append(f"{v} {fails} B{i}_{k}")
            built.append(f"{fname!r}: {v}")
            # a publisher stamps the sequence number as it encodes (no stamped copy of the model);
            # the bound check stays the struct's and the decoder's
            packed.append("(d['seq'] if seq is None else seq)" if fname == "seq" else f"d[{fname!r}]")
            desc.append(f"{fname}:{ann.__name__}{_bounds(field)!r}")
        elif typing.get_origin(ann) is tuple and typing.get_args(ann) \
                and all(a is float for a in typing.get_args(ann)):
            if field.metadata:
                raise _NoPlan(f"{fname}: constrained tuple")
            n = len(typing.get_args(ann))
            names = [f"{v}_{k}" for k in range(n)]
            fmt.append("d" * n)
            unpacked.extend(names)
            body_names.extend(f"{fname}.{k}" for k in range(n))
            if finite:
                for k, nm in enumerate(names):
                    checks.append(f"if not -_INF < {nm} < _INF: "
                                  f"{fail(f'{fname}.{k}', 'Input should be a finite number', nm)}")
                finite_terms.extend(names)
            built.append(f"{fname!r}: ({', '.join(names)},)")
            packed.append(f"*d[{fname!r}]")  # a tuple of another length: struct.error, not packed
            desc.append(f"{fname}:float[{n}]")
        elif isinstance(ann, type) and issubclass(ann, PackedTable):
            if table is not None:
                raise _NoPlan("more than one table")
            layouts = _literal_values(ann.model_fields["layout"].annotation)
            if not layouts or len(layouts) > 255 or set(ann.model_fields) != {"layout", "rows", "data"}:
                raise _NoPlan(f"{fname}: a table without a Literal layout")
            _no_decorators(ann)
            table = fname
            fmt.append("BI")
            unpacked.extend([f"{v}_layout", f"{v}_rows"])
            body_names.extend([f"{fname}.layout", f"{fname}.rows"])
            consts[f"T{i}"] = ann
            consts[f"L{i}"] = layouts
            consts[f"LI{i}"] = {x: k for k, x in enumerate(layouts)}
            consts[f"R{i}"] = tuple(_layout_index(x).row_bytes for x in layouts)
            shown = " or ".join(repr(x) for x in layouts)
            checks.append(f"if {v}_layout >= {len(layouts)}: "
                          f"{fail(fname + '.layout', 'Input should be ' + shown, f'{v}_layout')}")
            size_check = f"size != FIXED + {v}_rows * R{i}[{v}_layout]"
            checks.append(f"if {size_check}: _bad_size(size, FIXED, {v}_rows, R{i}[{v}_layout])")
            fast.append(f"{v}_layout >= {len(layouts)} or {size_check}")
            # an immutable frame (bytes) lends the table a read-only view of itself, no copy; a
            # mutable buffer (bytearray, memoryview) is copied, so no one can change a message
            table_build = (f"T{i}", f"{{'layout': L{i}[{v}_layout], 'rows': {v}_rows, 'data': "
                           f"_view(data)[FIXED:] if type(data) is bytes else bytes(data[FIXED:])}}")
            built.append(f"{fname!r}: table")
            packed.append(f"LI{i}[t['layout']]")
            packed.append("t['rows']")
            consts["_table_name"] = fname
            consts["_table_class"] = ann
            desc.append(f"{fname}:table{layouts!r}")
        else:
            raise _NoPlan(f"{fname}: {ann!r}")
    if table is None:
        raise _NoPlan("no table")

    body = struct.Struct("".join(fmt))
    description = ";".join(desc) + f";struct{body.format}"
    fingerprint = zlib.crc32(description.encode())
    prefix = MAGIC_PACKED + bytes([len(name)]) + name + _PREFIX_TAIL.pack(model.VERSION, fingerprint)
    fixed = len(prefix) + body.size
    enc_checks = consts.pop("_enc_checks")
    table_name = consts.pop("_table_name")
    table_class = consts.pop("_table_class")

    if finite_terms:
        fast.append(" + ".join(f"{t} * 0.0" for t in finite_terms) + " != 0.0")  # inf * 0 and nan are nan
    values = ", ".join(unpacked)
    lines = [
        "def refuse(data, size, " + values + "):",
        "    # the slow path: the first failing check in field order, with what pydantic would say",
        *[f"    {line}" for line in checks],
        "    raise AssertionError('refuse() found nothing to refuse')",
        "",
        "def decode(data, size):",
        "    try:",
        f"        ({values},) = _unpack(data, {len(prefix)})",
        "    except _struct_error:",
        f"        raise RejectedMessage('bad_frame', f'packed {model.__name__} of {{size}} bytes is truncated') from None",
        f"    if {' or '.join(fast)}:",
        f"        refuse(data, size, {values})",
        "    try:",
        # the two instances built in place (new_instance, inlined: this runs for every message
        # received); a frame carries every field, so all are set, as the JSON decoder sees them
        f"        table = _new({table_build[0]})",
        f"        _set_dict(table, {table_build[1]})",
        "        _set_fields_set(table, set(_TABLE_FIELDS))",
        "        _set_extra(table, None)",
        "        _set_private(table, None)",
        "        m = _new(MODEL)",
        f"        _set_dict(m, {{{', '.join(built)}}})",
        "        _set_fields_set(m, set(ALL_FIELDS))",
        "        _set_extra(m, None)",
        "        _set_private(m, None)",
        "        return m",
        "    except IndexError:",
        f"        refuse(data, size, {values})",
        "",
        "def encode(m, seq=None):",
        "    # seq: the sequence number to send instead of the message's own (a publisher's next)",
        "    d = m.__dict__",
        f"    table = d[{table_name!r}]",
        f"    if type(table) is not TABLE or {' or '.join(enc_checks)}:",
        "        raise _Unpackable",
        "    t = table.__dict__",
        "    try:",
        f"        return b''.join((PREFIX, _pack({', '.join(packed)}), t['data']))",
        "    except (_struct_error, KeyError, TypeError):",
        "        raise _Unpackable from None",
    ]
    source = "\n".join(lines) + "\n"
    namespace: dict[str, Any] = dict(
        consts, _BOOL=(False, True), _unpack=body.unpack_from, _pack=body.pack, _struct_error=struct.error, _INF=math.inf,
        _view=memoryview, RejectedMessage=RejectedMessage, _invalid=_invalid, _bad_size=_bad_size,
        _new=_new, _set_dict=_set_dict, _set_fields_set=_set_fields_set, _set_extra=_set_extra,
        _set_private=_set_private, _TABLE_FIELDS=_TABLE_FIELDS, ALL_FIELDS=frozenset(model.model_fields),
        _Unpackable=_Unpackable, MODEL=model, TABLE=table_class,
        PREFIX=prefix, FIXED=fixed)
    exec(compile(source, f"<packed plan of {model.__name__}>", "exec"), namespace)
    return PackedPlan(model, prefix, body, tuple(body_names), fixed, description, source, namespace["encode"], namespace["decode"])


def _invalid(loc: str, msg: str, value: Any) -> typing.NoReturn:
    raise RejectedMessage("invalid", f"{loc}: {msg}, got {value!r}")


def _bad_size(size: int, fixed: int, rows: int, row_bytes: int) -> typing.NoReturn:
    raise RejectedMessage("bad_frame", f"packed message of {size} bytes: a table of {rows} rows of "
                                       f"{row_bytes} bytes after {fixed} bytes of fields needs {fixed + rows * row_bytes}")


# Building a validated model without validating again: what BaseModel.model_construct does, minus
# its generic machinery, written out in each plan's decoder (twice for every packed message
# received) and in codec.with_seq. The slots are set through their descriptors, a third faster
# than object.__setattr__.
_new = object.__new__
_set_dict = BaseModel.__dict__["__dict__"].__set__
_set_fields_set = BaseModel.__dict__["__pydantic_fields_set__"].__set__
_set_extra = BaseModel.__dict__["__pydantic_extra__"].__set__
_set_private = BaseModel.__dict__["__pydantic_private__"].__set__
_TABLE_FIELDS = frozenset(("layout", "rows", "data"))


def diagnose_prefix(data: Any, model: type[Message], plan: PackedPlan | None) -> RejectedMessage:
    """Why a packed frame's prefix is not `plan`'s (or why `model`, with no plan, cannot read it):
    the reason a receiver counts."""
    size = len(data)
    if size < 5:
        return RejectedMessage("bad_frame", "packed message truncated")
    n = data[4]
    name = bytes(data[5:5 + n])
    if len(name) != n or size < 5 + n + _PREFIX_TAIL.size:
        return RejectedMessage("bad_frame", "packed message truncated")
    if name != model.SCHEMA.encode("ascii"):
        return RejectedMessage("wrong_schema", f"schema_name: expected {model.SCHEMA!r}, "
                                               f"got {name.decode('ascii', 'replace')!r}")
    version, fingerprint = _PREFIX_TAIL.unpack_from(data, 5 + n)
    if version != model.VERSION:
        return RejectedMessage("wrong_version", f"schema_version: expected {model.VERSION}, got {version}")
    if plan is None:
        return RejectedMessage("wrong_version", f"{model.SCHEMA}/{model.VERSION} packed, but this model has "
                                                f"no packed plan: its fields differ from the sender's")
    return RejectedMessage("wrong_version", f"{model.SCHEMA}/{model.VERSION} packed with fields other than "
                                            f"this model's (fingerprint {fingerprint:08x}, here "
                                            f"{zlib.crc32(plan.description.encode()):08x}): a field changed "
                                            f"without a new VERSION")


_PLANS: dict[type, PackedPlan | None] = {}


def plan_for(model: type[Message]) -> PackedPlan | None:
    """The packed plan of a model, compiled on first use (None: the model has none)."""
    try:
        return _PLANS[model]
    except KeyError:
        plan = _PLANS[model] = compile_plan(model)
        return plan


__all__ = ["MAGIC_PACKED", "PackedPlan", "compile_plan", "plan_for", "diagnose_prefix"]
