"""msgpack codec of the wire contract: validated encode/decode of one message kind (schemas: messages.py).

A message is a msgpack map {"v": schema version, "msg": kind, <fields>}; numpy arrays travel as
{"dtype": str, "shape": [...], "data": little-endian bytes}. Both directions validate, and every failure
is one `MessageError` naming the field, so the Bus can drop and count it and a bad publisher learns at once.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from enum import Enum
from typing import Any

import msgpack
import numpy as np

from comms.messages import (
    Array,
    Float,
    Int,
    JsonStr,
    Schema,
    Str,
    StrList,
    schema,
)

# Reserved top-level names; schemas cannot use them as fields.
VERSION_FIELD = "v"
KIND_FIELD = "msg"
MESSAGE = "<message>"  # the "field" of errors about the whole message

# dtype names accepted on the wire, per schema dtype. Always little-endian.
_ACCEPTED = {"float": ("float32", "float64"), "int": ("int32", "int64")}
_DEFAULT = {"float": np.float64, "int": np.int64}
_WIRE_DTYPES = {name: np.dtype(name).newbyteorder("<") for names in _ACCEPTED.values() for name in names}
# dtype -> accepted name, both byte orders (dtype.name is surprisingly slow on the hot path).
_NAME_OF = {
    np.dtype(name).newbyteorder(order): name
    for names in _ACCEPTED.values()
    for name in names
    for order in "<>"
}
_MAX_PAYLOAD = 64 * 1024 * 1024


class MessageError(ValueError):
    """A message does not match its schema. `field` names the bad field, `reason` says why.

    `code` is a short category (missing, unknown, type, dtype, shape, nonfinite, range, choice, version,
    format) used to count drops per reason.
    """

    def __init__(self, field: str, reason: str, code: str = "invalid", kind: str | None = None) -> None:
        self.field = field
        self.reason = reason
        self.code = code
        self.kind = kind
        where = f"{kind}.{field}" if kind else field
        super().__init__(f"{where}: {reason}")

    @property
    def counter_key(self) -> str:
        return f"{self.kind or '?'}.{self.field}:{self.code}"


def _type_name(value: Any) -> str:
    return type(value).__name__


# --- encode --------------------------------------------------------------------------------------------


def _encode_array(name: str, spec: Array, value: Any, dims: dict[str, int], sch: Schema) -> dict[str, Any]:
    if isinstance(value, np.ndarray):
        arr = value
        dtype_name = _NAME_OF.get(arr.dtype)
        if dtype_name not in _ACCEPTED[spec.dtype]:
            want = _ACCEPTED[spec.dtype]
            raise MessageError(name, f"dtype {arr.dtype} not accepted (want one of {want})", "dtype")
    else:
        # Plain Python sequences are a convenience for publishers; they take the default dtype, but only
        # from numbers of a compatible kind (no silent float -> int truncation).
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError, OverflowError):
            arr = None
        kinds = "iuf" if spec.dtype == "float" else "iu"
        if arr is None or not (arr.dtype.kind in kinds or (arr.size == 0 and arr.dtype.kind == "f")):
            raise MessageError(name, f"expected an array of {spec.dtype}, got {_type_name(value)}", "type")
        arr = arr.astype(_DEFAULT[spec.dtype])
        dtype_name = _NAME_OF[arr.dtype]
    _check_shape(name, spec, arr.shape, dims, sch)
    _check_values(name, spec, arr)
    data = np.ascontiguousarray(arr, dtype=_WIRE_DTYPES[dtype_name]).tobytes()
    return {"dtype": dtype_name, "shape": list(arr.shape), "data": data}


def _scalar(value: Any) -> Any:
    # msgpack cannot pack numpy scalars; publishers often hold them.
    return value.item() if isinstance(value, np.generic) else value


def encode(kind: str, payload: Mapping[str, Any]) -> bytes:
    """Validate `payload` against the schema of `kind` and pack it; MessageError on any mismatch."""
    sch = _schema(kind)
    if not isinstance(payload, Mapping):
        raise MessageError(MESSAGE, f"payload must be a mapping, got {_type_name(payload)}", "type", kind)
    out: dict[str, Any] = {VERSION_FIELD: sch.version, KIND_FIELD: kind}
    dims: dict[str, int] = {}
    try:
        _check_names(sch, payload.keys())
        for name, spec in sch.fields.items():
            value = payload[name]
            if isinstance(spec, Array):
                out[name] = _encode_array(name, spec, value, dims, sch)
            else:
                out[name] = _check_scalar(name, spec, _scalar(value), dims, sch)
    except MessageError as e:
        raise MessageError(e.field, e.reason, e.code, kind) from None
    return msgpack.packb(out, use_bin_type=True)


# --- decode --------------------------------------------------------------------------------------------


def _decode_array(name: str, spec: Array, value: Any, dims: dict[str, int], sch: Schema) -> np.ndarray:
    if not isinstance(value, dict):
        got = _type_name(value)
        raise MessageError(name, f"expected an array map {{dtype, shape, data}}, got {got}", "type")
    if set(value) != {"dtype", "shape", "data"}:
        got = sorted(map(str, value))
        raise MessageError(name, f"array map must have exactly dtype, shape, data; got {got}", "format")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if not isinstance(dtype, str) or dtype not in _ACCEPTED[spec.dtype]:
        want = _ACCEPTED[spec.dtype]
        raise MessageError(name, f"dtype {dtype!r} not accepted (want one of {want})", "dtype")
    if not isinstance(shape, list) or not all(type(d) is int and d >= 0 for d in shape):
        raise MessageError(name, f"shape must be a list of non-negative ints, got {shape!r}", "shape")
    if not isinstance(data, bytes):
        raise MessageError(name, f"data must be bytes, got {_type_name(data)}", "type")
    wire = _WIRE_DTYPES[dtype]
    expected = math.prod(shape) * wire.itemsize
    if len(data) != expected:
        reason = f"data has {len(data)} bytes, shape {shape} of {dtype} needs {expected}"
        raise MessageError(name, reason, "shape")
    # Check the declared shape before building the array so a huge claimed shape costs nothing.
    _check_shape(name, spec, tuple(shape), dims, sch)
    arr = np.frombuffer(data, dtype=wire).reshape(shape).astype(dtype, copy=True)  # native, writable
    _check_values(name, spec, arr)
    return arr


def decode(kind: str, data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """Unpack and validate one message of `kind`; arrays come back as numpy arrays. MessageError otherwise."""
    sch = _schema(kind)
    try:
        return _decode(sch, _unpack(data, kind))
    except MessageError as e:
        if e.kind is None:
            raise MessageError(e.field, e.reason, e.code, kind) from None
        raise


def decode_any(data: bytes | bytearray | memoryview) -> tuple[str, dict[str, Any]]:
    """Decode a message whose kind is read from its own "msg" field: (kind, message)."""
    raw = _unpack(data, None)
    kind = raw.get(KIND_FIELD)
    if not isinstance(kind, str):
        raise MessageError(KIND_FIELD, f"missing or not a string: {kind!r}", "missing")
    sch = _schema(kind)
    try:
        return kind, _decode(sch, raw)
    except MessageError as e:
        raise MessageError(e.field, e.reason, e.code, kind) from None


def _unpack(data: Any, kind: str | None) -> dict[str, Any]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(MESSAGE, f"expected bytes, got {_type_name(data)}", "type", kind)
    if len(data) > _MAX_PAYLOAD:
        reason = f"{len(data)} bytes exceeds the {_MAX_PAYLOAD}-byte limit"
        raise MessageError(MESSAGE, reason, "format", kind)
    try:
        raw = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as e:  # msgpack raises many types (ExtraData, FormatError, ValueError, ...)
        reason = f"not a msgpack message ({type(e).__name__}: {e})"
        raise MessageError(MESSAGE, reason, "format", kind) from None
    if not isinstance(raw, dict):
        raise MessageError(MESSAGE, f"expected a msgpack map, got {_type_name(raw)}", "format", kind)
    return raw


def _decode(sch: Schema, raw: dict[str, Any]) -> dict[str, Any]:
    version = raw.get(VERSION_FIELD)
    if type(version) is not int:
        raise MessageError(VERSION_FIELD, f"schema version missing or not an int: {version!r}", "version")
    if version > sch.version:
        reason = f"schema version {version} is newer than this build reads ({sch.version})"
        raise MessageError(VERSION_FIELD, reason, "version")
    if version < 1:
        raise MessageError(VERSION_FIELD, f"schema version {version} is not valid", "version")
    got_kind = raw.get(KIND_FIELD)
    if got_kind != sch.kind:
        raise MessageError(KIND_FIELD, f"message is a {got_kind!r}, expected {sch.kind!r}", "kind")
    _check_names(sch, (k for k in raw if k not in (VERSION_FIELD, KIND_FIELD)))
    out: dict[str, Any] = {}
    dims: dict[str, int] = {}
    for name, spec in sch.fields.items():
        value = raw[name]
        if isinstance(spec, Array):
            out[name] = _decode_array(name, spec, value, dims, sch)
        else:
            out[name] = _check_scalar(name, spec, value, dims, sch)
    return out


# --- shared checks -------------------------------------------------------------------------------------


def _schema(kind: str) -> Schema:
    try:
        return schema(kind)
    except KeyError as e:
        raise MessageError(KIND_FIELD, str(e.args[0]), "kind", None) from None


def _check_names(sch: Schema, names: Any) -> None:
    names = list(names)
    for name in names:
        if name not in sch.fields:
            raise MessageError(
                str(name), f"unknown field (fields of {sch.kind}: {', '.join(sch.fields)})", "unknown"
            )
    for name in sch.fields:
        if name not in names:
            raise MessageError(name, "required field missing", "missing")


def _bind_dim(name: str, dim: str, size: int, dims: dict[str, int], sch: Schema) -> None:
    lo, hi = sch.dims.get(dim, (0, None))
    if size < lo or (hi is not None and size > hi):
        raise MessageError(name, f"dimension {dim}={size} outside [{lo}, {hi}]", "shape")
    if dims.setdefault(dim, size) != size:
        reason = f"dimension {dim}={size} disagrees with {dim}={dims[dim]} of another field"
        raise MessageError(name, reason, "shape")


def _check_shape(name: str, spec: Array, shape: tuple[int, ...], dims: dict[str, int], sch: Schema) -> None:
    if spec.fixed:  # the common case, kept cheap: one tuple comparison
        if shape != spec.shape:
            raise MessageError(name, f"shape {list(shape)} does not match {list(spec.shape)}", "shape")
        return
    if len(shape) != len(spec.shape) or any(
        isinstance(want, int) and got != want for want, got in zip(spec.shape, shape, strict=False)
    ):
        raise MessageError(name, f"shape {list(shape)} does not match {list(spec.shape)}", "shape")
    for want, got in zip(spec.shape, shape, strict=True):
        if isinstance(want, str):
            _bind_dim(name, want, got, dims, sch)


def _check_values(name: str, spec: Array, arr: np.ndarray) -> None:
    if spec.dtype == "float":
        # For a handful of numbers plain Python beats a numpy ufunc call several times over.
        finite = all(map(math.isfinite, arr.ravel().tolist())) if arr.size <= 32 else np.isfinite(arr).all()
        if not finite:
            raise MessageError(name, "contains NaN or inf", "nonfinite")
    elif spec.values is not None and arr.size and not np.isin(arr, list(spec.values)).all():
        raise MessageError(name, f"values outside {sorted(spec.values)}", "choice")


def _check_str(name: str, value: Any, choices: frozenset[str] | None, max_len: int) -> str:
    if not isinstance(value, str):
        raise MessageError(name, f"expected str, got {_type_name(value)}", "type")
    if isinstance(value, Enum):  # a str-valued enum member travels as its value
        value = value.value
    if len(value) > max_len:
        raise MessageError(name, f"string of {len(value)} chars exceeds {max_len}", "range")
    if choices is not None and value not in choices:
        raise MessageError(name, f"{value!r} not one of {sorted(choices)}", "choice")
    return value


def _check_scalar(name: str, spec: Any, value: Any, dims: dict[str, int], sch: Schema) -> Any:
    if isinstance(spec, Int):
        # bool is an int subclass; a True tick is a bug, not tick 1.
        if type(value) is not int:
            raise MessageError(name, f"expected int, got {_type_name(value)}", "type")
        if (spec.min is not None and value < spec.min) or (spec.max is not None and value > spec.max):
            raise MessageError(name, f"{value} outside [{spec.min}, {spec.max}]", "range")
        return value
    if isinstance(spec, Float):
        if type(value) not in (float, int):
            raise MessageError(name, f"expected float, got {_type_name(value)}", "type")
        value = float(value)
        if not math.isfinite(value):
            raise MessageError(name, f"{value} is not finite", "nonfinite")
        if (spec.gt is not None and not value > spec.gt) or (spec.ge is not None and not value >= spec.ge):
            bound = f"> {spec.gt}" if spec.gt is not None else f">= {spec.ge}"
            raise MessageError(name, f"{value} must be {bound}", "range")
        return value
    if isinstance(spec, Str):
        return _check_str(name, value, spec.choices, spec.max_len)
    if isinstance(spec, StrList):
        if not isinstance(value, list | tuple):
            raise MessageError(name, f"expected a list of str, got {_type_name(value)}", "type")
        _bind_dim(name, spec.length, len(value), dims, sch)
        for i, item in enumerate(value):
            _check_str(f"{name}[{i}]", item, spec.choices, spec.max_len)
        return list(value)
    if isinstance(spec, JsonStr):
        _check_str(name, value, None, spec.max_len)
        try:
            doc = json.loads(value)
        except ValueError as e:
            raise MessageError(name, f"not valid JSON ({e})", "format") from None
        if not isinstance(doc, dict):
            raise MessageError(name, f"JSON document must be an object, got {_type_name(doc)}", "format")
        return value
    raise TypeError(f"schema {sch.kind}: field {name} has an unknown spec {spec!r}")  # a bug in messages.py
