"""Message envelope and packed binary arrays shared by every stream.

Every message is a pydantic v2 model. schemas/codec.py gives it two encodings of the same content:
the archive form (compact JSON, binary fields as standard base64, which is what Foxglove and other
MCAP tools expect for `contentEncoding: base64` strings) and the bus form (the same JSON with each
binary field replaced by a reference, followed by the raw bytes), so point arrays cross the bus
packed, without base64 or JSON string costs.
"""
from __future__ import annotations

import binascii
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import pybase64
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    SerializationInfo,
    ValidationInfo,
    WithJsonSchema,
)


BLOB_REF_PREFIX = "@blob:"


def _blob(ref: str, blobs: list) -> bytes:
    """The bytes that a bus-form reference "@blob:<i>" names (a copy: the message outlives the frame)."""
    index = ref[len(BLOB_REF_PREFIX):]
    if not (index.isascii() and index.isdigit() and int(index) < len(blobs)):
        raise ValueError(f"blob reference {ref!r} does not name one of {len(blobs)} blobs")
    return bytes(blobs[int(index)])


def _decode_b64(value: Any, info: ValidationInfo) -> bytes:
    if isinstance(value, str):
        # Bus form: the codec moved the bytes out of the JSON header; "@blob:<i>" names them.
        if value.startswith(BLOB_REF_PREFIX) and info.context and "blobs" in info.context:
            data = _blob(value, info.context["blobs"])
        else:
            try:
                data = pybase64.b64decode(value, validate=True)
            except (binascii.Error, ValueError) as exc:
                raise ValueError(f"not standard base64: {exc}") from exc
    elif isinstance(value, (bytes, bytearray, memoryview)):
        data = bytes(value)
    else:
        raise ValueError("expected bytes or a base64 string")
    # dtype and shape precede data, so they are validated already; checking the size here saves a
    # second Python call per array (this runs for every array of every message).
    dtype, shape = info.data.get("dtype"), info.data.get("shape")
    if dtype is not None and shape is not None:
        expected = math.prod(shape) * _ITEMSIZE[dtype]
        if len(data) != expected:
            raise ValueError(f"packed array of dtype {dtype} and shape {tuple(shape)} needs {expected} bytes, "
                             f"got {len(data)}")
    return data


def _encode_b64(value: bytes, info: SerializationInfo) -> str:
    if info.context and "blobs" in info.context:
        blobs = info.context["blobs"]
        blobs.append(value)
        return f"{BLOB_REF_PREFIX}{len(blobs) - 1}"
    return pybase64.b64encode(value).decode("ascii")


B64Bytes = Annotated[
    bytes,
    BeforeValidator(_decode_b64),
    PlainSerializer(_encode_b64, return_type=str, when_used="json"),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]

# Little-endian only, so that a recording reads the same on any machine.
DTypeName = Literal["f8", "f4", "i8", "i4", "i2", "u1", "u2", "u4", "b1"]
_NUMPY_DTYPES: dict[str, np.dtype] = {name: np.dtype(name).newbyteorder("<") for name in
                                      ("f8", "f4", "i8", "i4", "i2", "u1", "u2", "u4")}
_NUMPY_DTYPES["b1"] = np.dtype("?")
_ITEMSIZE = {name: dt.itemsize for name, dt in _NUMPY_DTYPES.items()}


class PackedArray(BaseModel):
    """An n-dimensional numpy array packed as little-endian bytes (base64 in JSON)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    dtype: DTypeName
    shape: tuple[Annotated[int, Field(ge=0)], ...]
    data: B64Bytes

    @classmethod
    def from_numpy(cls, array: np.ndarray, dtype: DTypeName | None = None) -> "PackedArray":
        name = dtype or _dtype_name(array.dtype)
        packed = np.ascontiguousarray(array, dtype=_NUMPY_DTYPES[name])
        return cls.model_construct(dtype=name, shape=tuple(int(s) for s in packed.shape),
                                   data=packed.tobytes())

    def to_numpy(self) -> np.ndarray:
        """A read-only view on the packed bytes (no copy)."""
        return np.frombuffer(self.data, dtype=_NUMPY_DTYPES[self.dtype]).reshape(self.shape)

    def __len__(self) -> int:
        return self.shape[0] if self.shape else 1


LAYOUT_PATTERN = r"^[a-z_][a-z0-9_]*:(f8|f4|i8|i4|i2|u1|u2|u4|b1)(\[[1-9][0-9]*(,[1-9][0-9]*)*\])?(,[a-z_][a-z0-9_]*:(f8|f4|i8|i4|i2|u1|u2|u4|b1)(\[[1-9][0-9]*(,[1-9][0-9]*)*\])?)*$"


@dataclass(frozen=True)
class ColumnSpec:
    name: str
    dtype: str
    shape: tuple[int, ...]
    row_bytes: int


@lru_cache(maxsize=256)
def parse_layout(layout: str) -> tuple[ColumnSpec, ...]:
    """'xyz_m:f8[3],flags:u1' -> column specs; cached, since a stream uses one layout."""
    specs = []
    for item in layout.split(","):
        name, _, kind = item.partition(":")
        dtype, _, dims = kind.partition("[")
        shape = tuple(int(d) for d in dims.rstrip("]").split(",")) if dims else ()
        specs.append(ColumnSpec(name, dtype, shape, math.prod(shape) * _ITEMSIZE[dtype]))
    if len({s.name for s in specs}) != len(specs):
        raise ValueError(f"layout {layout!r} repeats a column name")
    return tuple(specs)


def make_layout(columns: dict[str, tuple[str, tuple[int, ...]]]) -> str:
    return ",".join(f"{name}:{dtype}" + (f"[{','.join(map(str, shape))}]" if shape else "")
                    for name, (dtype, shape) in columns.items())


def _check_table(value: Any, info: ValidationInfo) -> bytes:
    # On every point batch's path: a bus-form blob reference is resolved inline (no second call
    # through _decode_b64's per-array size check, which has nothing to check for a table).
    if isinstance(value, str) and value.startswith(BLOB_REF_PREFIX) and info.context and "blobs" in info.context:
        data = _blob(value, info.context["blobs"])
    else:
        data = _decode_b64(value, info)
    fields = info.data
    layout, rows = fields.get("layout"), fields.get("rows")
    if layout is not None and rows is not None:
        expected = rows * _layout_index(layout).row_bytes
        if len(data) != expected:
            raise ValueError(f"table of {rows} rows of layout {layout!r} needs {expected} bytes, got {len(data)}")
    return data


@dataclass(frozen=True)
class _LayoutIndex:
    """Where each column of a layout starts, per row of the table (offset = rows * row_offset)."""

    row_bytes: int
    columns: dict[str, tuple[np.dtype, tuple[int, ...], int, int]]  # name -> dtype, row shape, items/row, row offset


@lru_cache(maxsize=256)
def _layout_index(layout: str) -> _LayoutIndex:
    columns, offset = {}, 0
    for c in parse_layout(layout):
        columns[c.name] = (_NUMPY_DTYPES[c.dtype], c.shape, math.prod(c.shape), offset)
        offset += c.row_bytes
    return _LayoutIndex(offset, columns)


TableBytes = Annotated[
    bytes,
    BeforeValidator(_check_table),
    PlainSerializer(_encode_b64, return_type=str, when_used="json"),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]


class PackedTable(BaseModel):
    """Named columns of equal length packed into one little-endian blob, column after column.

    `layout` names the columns in order, `name:dtype[row shape]`, e.g.
    "xyz_m:f8[3],stamp_ns:i8". One blob a message keeps validation to one check however many
    columns there are, and each column reads back as a zero-copy numpy view:
    `table["xyz_m"]` -> (rows, 3) float64. Streams pin their layout with a Literal subclass.
    `data` is bytes, or, in a table decoded from a packed bus frame, a read-only memoryview of
    that (immutable) frame: equal to and hashing as the same bytes, and copied by bytes(data).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    layout: Annotated[str, Field(pattern=LAYOUT_PATTERN)]
    rows: Annotated[int, Field(ge=0)]
    data: TableBytes

    @classmethod
    def from_columns(cls, **arrays: np.ndarray) -> "PackedTable":
        """Pack these columns (in this order); a Literal-layout subclass checks names and dtypes."""
        if not arrays:
            raise ValueError("a table needs at least one column")
        rows = None
        spec: dict[str, tuple[str, tuple[int, ...]]] = {}
        parts = []
        for name, array in arrays.items():
            arr = np.asarray(array)
            if arr.ndim == 0:
                raise ValueError(f"column {name!r} is a scalar")
            if rows is None:
                rows = int(arr.shape[0])
            if arr.shape[0] != rows:
                raise ValueError(f"column {name!r} has {arr.shape[0]} rows, expected {rows}")
            dname = _dtype_name(arr.dtype)
            spec[name] = (dname, tuple(int(s) for s in arr.shape[1:]))
            parts.append(np.ascontiguousarray(arr, dtype=_NUMPY_DTYPES[dname]).tobytes())
        layout = make_layout(spec)
        expected = cls.model_fields["layout"].annotation
        if getattr(expected, "__args__", None) and layout not in expected.__args__:
            raise ValueError(f"{cls.__name__} needs layout {expected.__args__[0]!r}, got {layout!r}")
        return cls.model_construct(layout=layout, rows=rows, data=b"".join(parts))

    def __getitem__(self, name: str) -> np.ndarray:
        """A read-only view of one column."""
        try:
            dtype, shape, _items, row_offset = _layout_index(self.layout).columns[name]
        except KeyError:
            raise KeyError(f"no column {name!r}; columns: {self.names}") from None
        rows = self.rows
        # the ndarray constructor makes the view in one call (a third of frombuffer + reshape's
        # cost, on every column read of every message); bytes give a read-only view
        return np.ndarray((rows,) + shape, dtype, self.data, rows * row_offset)

    def __contains__(self, name: str) -> bool:
        return name in _layout_index(self.layout).columns

    def __len__(self) -> int:
        return self.rows

    @property
    def names(self) -> list[str]:
        return [c.name for c in parse_layout(self.layout)]


def _dtype_name(dtype: np.dtype) -> DTypeName:
    if dtype == np.bool_:
        return "b1"
    name = f"{dtype.kind}{dtype.itemsize}"
    if name not in _NUMPY_DTYPES:
        raise TypeError(f"dtype {dtype} cannot travel packed; use one of {sorted(_NUMPY_DTYPES)}")
    return name  # type: ignore[return-value]


Vec3 = tuple[float, float, float]


class Record(BaseModel):
    """A plain value object inside messages and reports (no envelope)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Message(BaseModel):
    """Envelope of every stream message.

    `stamp_ns` is sensor time (the TVS board's clock, unwrapped, in nanoseconds since it booted):
    no service ever reads the wall clock for data, so a replay reproduces every output.
    `seq` counts the messages of one stream from one publisher; the runtime assigns it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 0

    schema_name: str
    schema_version: int
    stamp_ns: Annotated[int, Field(ge=0, description="sensor time, ns")]
    seq: Annotated[int, Field(ge=0, description="per-stream sequence number")] = 0

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # Every concrete message pins its name and version as Literal fields; checked here so a
        # model that forgets them fails at import, not at the first decode.
        annotations = cls.__dict__.get("__annotations__", {})
        if cls.SCHEMA and ("schema_name" not in annotations or "schema_version" not in annotations):
            raise TypeError(f"{cls.__name__} must declare schema_name and schema_version Literals")
