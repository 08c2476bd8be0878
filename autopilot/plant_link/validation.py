"""The checks of docs/plant-link.md "Validation" and the per-field conversions the generated
encoders and decoders (:mod:`autopilot.plant_link.codegen`) call: the header, the whole-message
check that names the failing field, texts of ``char`` fields, vector lengths, non-finite floats and
values that do not fit their field. Off the fast path, except :func:`as_float_list` for vectors
that are not numpy arrays."""

from __future__ import annotations

import math
import struct
from typing import Sequence

from autopilot.plant_link.schema import (
    HEADER,
    HEADER_FIELDS,
    MAGIC,
    MESSAGE_NAMES,
    SIZES,
    VERSION,
    BadMagic,
    BadText,
    Header,
    Layout,
    MalformedMessage,
    NonFiniteValue,
    UnsupportedVersion,
    WrongInstance,
    WrongMessageType,
    WrongSize,
)


def as_bytes(data) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise TypeError(f"cannot decode a {type(data).__name__}")


def as_float_list(values) -> list:
    """``values`` (a sequence of numbers that is not a numpy array) as a list of floats."""
    try:
        return values.tolist()         # numpy scalars' containers, array subclasses
    except AttributeError:
        return [float(v) for v in values]


_VISIBLE = bytes(range(0x21, 0x7F))
"""The bytes a ``char`` field's text may hold (visible ASCII, no space)."""


def text_ok(raw: bytes) -> bool:
    """A ``char`` field's bytes are 1..N visible ASCII characters followed only by NULs."""
    text = raw.rstrip(b"\0")
    return bool(text) and not text.translate(None, _VISIBLE)


def untext(raw: bytes) -> str:
    """The text of a ``char`` field that passed :func:`text_ok`."""
    return raw.rstrip(b"\0").decode("ascii")


def text_bytes(value, n: int, where: str) -> bytes:
    """``value`` (a str of 1..n visible ASCII characters) as bytes (``struct`` NUL-pads them);
    raises BadText naming the field otherwise (``struct`` would silently truncate)."""
    try:
        raw = value.encode("ascii") if isinstance(value, str) else None
    except UnicodeEncodeError:
        raw = None
    if raw is None or not (1 <= len(raw) <= n) or raw.translate(None, _VISIBLE):
        raise BadText(f"{where}: {value!r} is not 1..{n} visible ASCII characters")
    return raw


def bad_text(lay: Layout, v: tuple) -> None:
    """Raise BadText naming the first ``char`` field of ``lay`` whose bytes in the unpacked
    items ``v`` are not a valid text."""
    for f in lay.fields:
        if f.is_text and not text_ok(v[lay.index[f.name]]):
            raise BadText(f"{lay.label}: {f.name} = {v[lay.index[f.name]]!r} is not 1..{f.count} visible "
                          "ASCII characters, NUL-padded")


def bad_lengths(lay: Layout, values: Sequence) -> None:
    """Raise ValueError naming the first vector field of ``lay`` whose value in ``values`` (one
    per vector field, wire order) has the wrong length."""
    for f, v in zip((f for f in lay.fields if f.is_vector and f.role == "value"), values):
        if len(v) != f.count:
            raise ValueError(f"{lay.label}: {f.name}: expected {f.count} values, got {len(v)}")


def non_finite(lay: Layout, values: Sequence) -> None:
    """Raise NonFiniteValue naming the first non-finite float; ``values`` holds one entry per
    float field of ``lay`` (a list for a vector). Returns if all are finite (a finite sum that
    overflowed)."""
    for f, v in zip(lay.floats, values):
        for i, x in enumerate(v if f.count > 1 else (v,)):
            if not math.isfinite(x):
                where = f"{f.name}[{i}]" if f.count > 1 else f.name
                raise NonFiniteValue(f"{lay.label}: non-finite value {x!r} in {where}")


def non_finite_flat(lay: Layout, values: Sequence[float]) -> None:
    """:func:`non_finite` for all float fields' elements in one flat sequence."""
    it = iter(values)
    non_finite(lay, [[next(it) for _ in range(f.count)] if f.count > 1 else next(it) for f in lay.floats])


def pack_error(lay: Layout, exc: Exception, items: Sequence) -> ValueError:
    """A ValueError naming the field whose value does not fit (``items``: the whole message's
    ``struct`` items, header first)."""
    pos = 0
    for f in (*HEADER_FIELDS, *lay.fields):
        one = struct.Struct("<" + f.code)
        vals = items[pos:pos + f.items]
        pos += f.items
        try:
            one.pack(*vals)
        except (struct.error, OverflowError, TypeError) as e:
            shown = vals[0] if f.items == 1 else list(vals)
            return ValueError(f"{lay.label}: {f.name} = {shown!r} does not fit {f.type}: {e}")
    return ValueError(f"{lay.label}: cannot encode: {exc}")


def peek_header(data, expected_type: int | None = None, instance: int | None = None) -> Header:
    """Validate and return the header of ``data`` (magic, version, type, size, instance), in the
    order of docs/plant-link.md "Validation".

    Raises:
        BadMagic, UnsupportedVersion, WrongMessageType, WrongSize, WrongInstance.
    """
    data = as_bytes(data)
    if len(data) < HEADER.size:
        raise WrongSize(f"message of {len(data)} bytes is shorter than the {HEADER.size}-byte header")
    magic, version, msg_type, inst, size, _reserved, epoch = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BadMagic(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise UnsupportedVersion(f"protocol version {version}, this side speaks version {VERSION}")
    if msg_type not in SIZES:
        raise WrongMessageType(f"unknown message type {msg_type}")
    if expected_type is not None and msg_type != expected_type:
        raise WrongMessageType(
            f"message type {msg_type} ({MESSAGE_NAMES[msg_type]}), expected {expected_type} "
            f"({MESSAGE_NAMES[expected_type]})"
        )
    want = SIZES[msg_type]
    if size != want or len(data) != want:
        raise WrongSize(
            f"{MESSAGE_NAMES[msg_type]} message: header size {size}, actual {len(data)} bytes, "
            f"version {VERSION} requires {want}"
        )
    if instance is not None and inst != instance:
        raise WrongInstance(f"message for instance {inst}, this link serves instance {instance}")
    return Header(version, msg_type, inst, size, epoch)


def validate(lay: Layout, data: bytes, instance: int | None) -> tuple:
    """All checks of docs/plant-link.md "Validation" on ``data`` as a ``lay`` message; returns
    the unpacked items (header first) or raises the first failing check's error."""
    peek_header(data, lay.msg_type, instance)
    v = lay.struct.unpack(data)
    ix = lay.index
    non_finite(lay, [v[ix[f.name]:ix[f.name] + f.count] if f.count > 1 else v[ix[f.name]] for f in lay.floats])
    for f in lay.fields:
        if f.enum is not None:
            x = v[lay.index[f.name]]
            if x not in f.enum._value2member_map_:
                raise MalformedMessage(f"{lay.name} message: {x} is not a valid {f.enum.__name__}")
    bad_text(lay, v)
    return v
