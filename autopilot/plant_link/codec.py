"""Encoders and decoders of the plant-link messages, generated from the field tables.

Every message's byte table lives once, in :mod:`autopilot.plant_link.schema` (a :class:`Layout`
of :class:`Field` rows). At import this module turns each table into straight-line Python
source (one ``struct.pack`` / ``struct.unpack`` of the whole message, no loop and no dict per
call) and compiles it, the way :mod:`dataclasses` generates ``__init__``: the encoder and the
decoder of a message are two views of the same table and cannot disagree, and the per-frame
path is as fast as hand-written code (the plant runs it 250 times per simulated second, in
lockstep often thousands of times per second). ``python -m autopilot.plant_link`` prints the
generated source; it is also on each function as ``__source__``.

Decoding ("never half-decoded", docs/plant-link.md "Validation"): a message either decodes
completely or raises a :class:`~autopilot.plant_link.schema.MalformedMessage` subclass. The
generated decoder checks the well-formed case in one expression (length, magic + version +
type prefix, size, instance, the sum of all floats finite, enum values); anything else goes to
:func:`_validate`, which applies the page's checks in the page's order and raises the exact
error, naming the field for a non-finite value.

Encoding refuses what a receiver would reject: a non-finite float raises
:class:`~autopilot.plant_link.schema.NonFiniteValue` naming the field, a text that is not 1..N
visible ASCII characters :class:`~autopilot.plant_link.schema.BadText`, a wrong vector length,
an undefined flag or an integer out of its field's range raises ``ValueError`` naming the field.
"""

from __future__ import annotations

import linecache
import math
import struct
from dataclasses import fields as dataclass_fields
from typing import Callable, Sequence

import numpy as np

from autopilot.plant_link.schema import (
    CLOCK_LAYOUT,
    COMMAND_LAYOUT,
    HEADER,
    HEADER_FIELDS,
    HEADER_ITEMS,
    LAYOUTS,
    MAGIC,
    MESSAGE_NAMES,
    SENSORS_LAYOUT,
    SIM_LAYOUT,
    SIZES,
    TRUTH_LAYOUT,
    VERSION,
    BadMagic,
    BadText,
    ClockMessage,
    ClockStatus,
    CommandMessage,
    Header,
    Layout,
    MalformedMessage,
    NonFiniteValue,
    SensorMessage,
    SimMessage,
    SimValue,
    TruthMessage,
    UnsupportedVersion,
    WrongInstance,
    WrongMessageType,
    WrongSize,
)
from autopilot.plant_link import sim_settings
from autopilot.samples import RotorCommand, SensorFrame, TruthState

_isfinite = math.isfinite

# ------------------------------------------------------------------------------------------------
# Helpers the generated code calls (off the fast path, except _vec for non-array vectors)
# ------------------------------------------------------------------------------------------------


def _as_bytes(data) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise TypeError(f"cannot decode a {type(data).__name__}")


def _vec(values) -> list:
    """``values`` (a sequence of numbers that is not a numpy array) as a list of floats."""
    try:
        return values.tolist()         # numpy scalars' containers, array subclasses
    except AttributeError:
        return [float(v) for v in values]


_VISIBLE = bytes(range(0x21, 0x7F))
"""The bytes a ``char`` field's text may hold (visible ASCII, no space)."""


def _text_ok(raw: bytes) -> bool:
    """A ``char`` field's bytes are 1..N visible ASCII characters followed only by NULs."""
    text = raw.rstrip(b"\0")
    return bool(text) and not text.translate(None, _VISIBLE)


def _untext(raw: bytes) -> str:
    """The text of a ``char`` field that passed :func:`_text_ok`."""
    return raw.rstrip(b"\0").decode("ascii")


def _text(value, n: int, where: str) -> bytes:
    """``value`` (a str of 1..n visible ASCII characters) as bytes (``struct`` NUL-pads them);
    raises BadText naming the field otherwise (``struct`` would silently truncate)."""
    try:
        raw = value.encode("ascii") if isinstance(value, str) else None
    except UnicodeEncodeError:
        raw = None
    if raw is None or not (1 <= len(raw) <= n) or raw.translate(None, _VISIBLE):
        raise BadText(f"{where}: {value!r} is not 1..{n} visible ASCII characters")
    return raw


def _bad_text(lay: Layout, v: tuple) -> None:
    """Raise BadText naming the first ``char`` field of ``lay`` whose bytes in the unpacked
    items ``v`` are not a valid text."""
    for f in lay.fields:
        if f.is_text and not _text_ok(v[lay.index[f.name]]):
            raise BadText(f"{lay.label}: {f.name} = {v[lay.index[f.name]]!r} is not 1..{f.count} visible "
                          "ASCII characters, NUL-padded")


def _bad_lengths(lay: Layout, values: Sequence) -> None:
    """Raise ValueError naming the first vector field of ``lay`` whose value in ``values`` (one
    per vector field, wire order) has the wrong length."""
    for f, v in zip((f for f in lay.fields if f.is_vector and f.role == "value"), values):
        if len(v) != f.count:
            raise ValueError(f"{lay.label}: {f.name}: expected {f.count} values, got {len(v)}")


def _non_finite(lay: Layout, values: Sequence) -> None:
    """Raise NonFiniteValue naming the first non-finite float; ``values`` holds one entry per
    float field of ``lay`` (a list for a vector). Returns if all are finite (a finite sum that
    overflowed)."""
    for f, v in zip(lay.floats, values):
        for i, x in enumerate(v if f.count > 1 else (v,)):
            if not _isfinite(x):
                where = f"{f.name}[{i}]" if f.count > 1 else f.name
                raise NonFiniteValue(f"{lay.label}: non-finite value {x!r} in {where}")


def _non_finite_flat(lay: Layout, values: Sequence[float]) -> None:
    """:func:`_non_finite` for all float fields' elements in one flat sequence."""
    it = iter(values)
    _non_finite(lay, [[next(it) for _ in range(f.count)] if f.count > 1 else next(it) for f in lay.floats])


def _pack_error(lay: Layout, exc: Exception, items: Sequence) -> ValueError:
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
    data = _as_bytes(data)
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


def _validate(lay: Layout, data: bytes, instance: int | None) -> tuple:
    """All checks of docs/plant-link.md "Validation" on ``data`` as a ``lay`` message; returns
    the unpacked items (header first) or raises the first failing check's error."""
    peek_header(data, lay.msg_type, instance)
    v = lay.struct.unpack(data)
    ix = lay.index
    _non_finite(lay, [v[ix[f.name]:ix[f.name] + f.count] if f.count > 1 else v[ix[f.name]] for f in lay.floats])
    for f in lay.fields:
        if f.enum is not None:
            x = v[lay.index[f.name]]
            if x not in f.enum._value2member_map_:
                raise MalformedMessage(f"{lay.name} message: {x} is not a valid {f.enum.__name__}")
    _bad_text(lay, v)
    return v


# ------------------------------------------------------------------------------------------------
# Code generation
# ------------------------------------------------------------------------------------------------


def _var(f) -> str:
    return "f_" + f.name.replace(".", "_")


def _float_terms(lay: Layout) -> list[str]:
    """Expressions of every float element of ``lay``, from the encoder's local variables."""
    out = []
    for f in lay.floats:
        out += [f"{_var(f)}[{i}]" for i in range(f.count)] if f.count > 1 else [_var(f)]
    return out


def _header_items(lay: Layout) -> list[str]:
    """Pack expressions of the header fields (the encoder's ``instance`` and ``epoch``)."""
    source = {"magic": "_MAGIC", "version": "_VERSION", "msg_type": str(lay.msg_type), "instance": "instance",
              "size": str(lay.size), "epoch": "epoch"}
    return ["0" if f.role == "reserved" else source[f.name] for f in HEADER_FIELDS]


# The decoders' fast path compares the first six bytes with magic + version + msg_type.
if [(f.name, f.size) for f in HEADER_FIELDS[:3]] != [("magic", 4), ("version", 1), ("msg_type", 1)]:
    raise ImportError("plant link header: the decoders' prefix check needs magic, version, msg_type first")


def _pack_items(lay: Layout) -> list[str]:
    out = _header_items(lay)
    for f in lay.fields:
        if f.role == "reserved":
            out += ["0"] * f.items
        elif f.role == "presence":
            out.append("present")
        elif f.is_vector:
            out.append(f"*{_var(f)}")
        else:
            out.append(_var(f))
    return out


_REQUIRED = object()


def _signature(first: list[str], keywords: list[tuple[str, object]], positional: Sequence[str] | None) -> str:
    """The parameter list of a generated function: ``first`` positional, then the keyword-only
    ``keywords`` ((name, default or _REQUIRED), the public API: instance and epoch cannot be
    swapped by accident). With ``positional`` (a permutation of all the names) every parameter
    is positional, in that order (the plant's per-frame variants: no keyword passing)."""
    def one(name: str, default: object) -> str:
        return name if default is _REQUIRED else f"{name}={default!r}"

    if positional is None:
        return ", ".join(first + ["*"] + [one(n, d) for n, d in keywords])
    defaults = dict(keywords)
    names = first + list(defaults)
    if sorted(positional) != sorted(names):
        raise ValueError(f"positional parameters {list(positional)} must be a permutation of {names}")
    out, after_default = [], False
    for n in positional:
        d = defaults.get(n, _REQUIRED)
        if d is _REQUIRED and after_default:
            raise ValueError(f"parameter {n} without a default follows one with a default")
        after_default |= d is not _REQUIRED
        out.append(one(n, d))
    return ", ".join(out)


def _encoder_source(lay: Layout, fname: str, positional: Sequence[str] | None = None) -> str:
    """``def fname(<root>, *, instance, epoch, <args>) -> bytes`` for ``lay``."""
    args = [(f.name, _REQUIRED if f.default is None else f.default) for f in lay.fields if f.role == "arg"]
    params = _signature([lay.root], [("instance", _REQUIRED), ("epoch", _REQUIRED)] + args, positional)
    src = [f"def {fname}({params}):",
           f"    _r = {lay.root}"]
    groups = {g.name: g for g in lay.groups}
    if lay.presence is not None:
        src.append("    present = 0")
    current = None
    ind = "    "
    for f in lay.fields:
        g = f.group
        if g != current:             # entering a group (or leaving one for the root)
            ind = "    "
            if g is not None:
                grp = groups[g]
                src.append(f"    _o = _r.{g}")
                if grp.bit:
                    src.append("    if _o is None:")
                    for h in lay.fields:
                        if h.group == g:
                            zero = "0.0" if h.is_float else "0"
                            if h.count > 1:
                                zero = "(" + ", ".join([zero] * h.count) + ")"
                            src.append(f"        {_var(h)} = {zero}")
                    src.append("    else:")
                    src.append(f"        present |= {grp.bit}")
                    ind = "        "
            current = g
        obj = "_r" if g is None else "_o"
        v = _var(f)
        if f.role == "value":
            src.append(f"{ind}{v} = {obj}.{f.attr}")
            if f.is_vector:  # a numpy array in one C call, anything else through _vec
                src.append(f"{ind}{v} = {v}.tolist() if {v}.__class__ is _ndarray else _vec({v})")
            elif f.is_text:
                src.append(f"{ind}{v} = _text({v}, {f.count}, {lay.label + ': ' + f.name!r})")
        elif f.role == "arg":
            src.append(f"{ind}{v} = {f.name}")
            if f.mask is not None:
                src.append(f"{ind}if {v} & ~{f.mask}:")
                src.append(f"{ind}    raise ValueError(f'undefined {f.name} 0x{{{v}:x}} ({lay.label})')")
        elif f.role == "bits":
            terms = " | ".join(f"({bit} if _r.{a} else 0)" for a, bit in f.bits)
            src.append(f"{ind}{v} = {terms}")
    vectors = [f for f in lay.fields if f.is_vector and f.role == "value"]
    if vectors:
        src.append(f"    if {' or '.join(f'len({_var(f)}) != {f.count}' for f in vectors)}:")
        src.append(f"        _bad_lengths(_LAYOUT, ({', '.join(_var(f) for f in vectors)},))")
    terms = _float_terms(lay)
    if terms:
        src.append(f"    if not _isfinite({' + '.join(terms)}):")
        src.append(f"        _non_finite(_LAYOUT, ({', '.join(_var(f) for f in lay.floats)},))")
    items = ", ".join(_pack_items(lay))
    src += ["    try:",
            f"        return _pack({items})",
            "    except (_struct_error, OverflowError) as exc:",
            f"        raise _pack_error(_LAYOUT, exc, ({items})) from None"]
    return "\n".join(src) + "\n"


def _flat_encoder_source(lay: Layout, fname: str, positional: Sequence[str] | None = None) -> str:
    """``def fname(values, *, instance, epoch, <other fields>) -> bytes``: all float elements of
    ``lay`` in one flat sequence (wire order), the other fields as keywords (a ``bits`` field's
    attributes by name). For a producer that has its state as flat floats (sitl's truth)."""
    if lay.presence is not None:
        raise ValueError(f"{lay.name}: a flat encoder needs a layout without optional groups")
    kws, items = ["instance", "epoch"], _header_items(lay)
    pre = []
    n = sum(f.count for f in lay.floats)
    for f in lay.fields:
        if f.is_float:
            continue
        if f.role == "reserved":
            continue
        if f.role == "bits":
            kws += [a for a, _ in f.bits]
        else:
            kws.append(f.attr if f.role == "value" else f.name)
            if f.mask is not None:
                pre += [f"    if {f.name} & ~{f.mask}:",
                        f"        raise ValueError(f'undefined {f.name} 0x{{{f.name}:x}} ({lay.label})')"]
    # Pack items: the non-float fields in place, the floats as one run. The tables put a message's
    # floats after its integers except CLOCK; a flat encoder is only generated where they form one
    # run (checked here).
    first = next(i for i, f in enumerate(lay.fields) if f.is_float)
    if not all(f.is_float for f in lay.fields[first:first + len(lay.floats)]) or \
            any(f.is_float for f in lay.fields[first + len(lay.floats):]):
        raise ValueError(f"{lay.name}: a flat encoder needs the float fields in one run")
    for k, f in enumerate(lay.fields):
        if k == first:
            items.append("*values")
        if f.is_float:
            continue
        if f.role == "reserved":
            items += ["0"] * f.items
        elif f.role == "bits":
            items.append(" | ".join(f"({bit} if {a} else 0)" for a, bit in f.bits))
        else:
            items.append(f.attr if f.role == "value" else f.name)
    params = _signature(["values"], [(k, _REQUIRED) for k in kws], positional)
    src = [f"def {fname}({params}):",
           f"    if len(values) != {n}:",
           f"        raise ValueError(f'{lay.label}: expected {n} float values, got {{len(values)}}')",
           *pre,
           "    if not _isfinite(sum(values)):",
           "        _non_finite_flat(_LAYOUT, values)"]
    joined = ", ".join(items)
    src += ["    try:",
            f"        return _pack({joined})",
            "    except (_struct_error, OverflowError) as exc:",
            f"        raise _pack_error(_LAYOUT, exc, ({joined})) from None"]
    return "\n".join(src) + "\n"


def _ctor(cls: type, exprs: dict[str, str], name: str) -> str:
    """``cls(...)`` with ``exprs`` (attribute -> expression): positional in the dataclass's field
    order while there is no gap, keywords after (cheaper than all keywords)."""
    pos, kw, gap = [], [], False
    for f in dataclass_fields(cls):
        if f.name in exprs:
            if gap:
                kw.append(f"{f.name}={exprs[f.name]}")
            else:
                pos.append(exprs[f.name])
        else:
            gap = True
    return f"{name}({', '.join(pos + kw)})"


def _decoder_source(lay: Layout, fname: str, names: dict[str, object], positional: Sequence[str] | None = None) -> str:
    """``def fname(data, *, instance=None) -> <lay.cls>``; ``names`` collects the globals the
    source refers to (classes, enum maps)."""
    hi = HEADER_ITEMS
    ix = lay.index
    size = lay.size
    terms = []
    for f in lay.floats:
        terms += [f"v[{ix[f.name] + i}]" for i in range(f.count)]
    cond = [f"v[{hi['size']}] == {size}", f"(instance is None or v[{hi['instance']}] == instance)"]
    if terms:
        cond.append(f"_isfinite({' + '.join(terms)})")
    for f in lay.fields:
        if f.enum is not None:
            names[f"_E_{f.attr}"] = dict(f.enum._value2member_map_)
            cond.append(f"v[{ix[f.name]}] in _E_{f.attr}")
        if f.is_text:
            cond.append(f"_text_ok(v[{ix[f.name]}])")
    src = [f"def {fname}({_signature(['data'], [('instance', None)], positional)}):",
           "    if data.__class__ is not bytes:",
           "        data = _as_bytes(data)",
           f"    if len(data) == {size} and data.startswith(_PREFIX):",
           "        v = _unpack(data)",
           f"        if not ({' and '.join(cond)}):",
           "            v = _validate(_LAYOUT, data, instance)",
           "    else:",
           "        v = _validate(_LAYOUT, data, instance)"]

    def value(f) -> str:
        i = ix[f.name]
        if f.enum is not None:
            return f"_E_{f.attr}[v[{i}]]"
        if f.is_text:
            return f"_untext(v[{i}])"
        if f.count > 1:
            return f"_array(v[{i}:{i + f.count}])"
        return f"v[{i}]"

    def object_exprs(members) -> dict[str, str]:
        """Attribute expressions of one object; its contiguous float vectors share one array
        (one numpy allocation, views for the fields)."""
        exprs: dict[str, str] = {}
        vecs = [f for f in members if f.is_float and f.count > 1]
        shared = len(vecs) > 1 and all(ix[b.name] == ix[a.name] + a.count for a, b in zip(vecs, vecs[1:]))
        if shared:
            a0 = ix[vecs[0].name]
            n = sum(f.count for f in vecs)
            var = "_a_" + (members[0].group or "root")
            src.append(f"    {var} = _array(v[{a0}:{a0 + n}])")
            for f in vecs:
                o = ix[f.name] - a0
                exprs[f.attr] = f"{var}[{o}:{o + f.count}]"
        for f in members:
            if f.role == "value" and f.attr not in exprs:
                exprs[f.attr] = value(f)
            elif f.role == "bits":
                for a, bit in f.bits:
                    exprs[a] = f"(v[{ix[f.name]}] & {bit} != 0)"
        return exprs

    root_fields = [f for f in lay.fields if f.group is None]
    root = object_exprs(root_fields)
    for g in lay.groups:
        members = [f for f in lay.fields if f.group == g.name]
        names[g.cls.__name__] = g.cls
        ctor = _ctor(g.cls, object_exprs(members), g.cls.__name__)
        if g.bit:
            ctor = f"({ctor} if v[{ix[lay.presence.name]}] & {g.bit} else None)"
        root[g.name] = ctor
    names[lay.root_cls.__name__] = lay.root_cls
    names[lay.cls.__name__] = lay.cls
    outer = {"epoch": f"v[{hi['epoch']}]", "instance": f"v[{hi['instance']}]",
             lay.root: _ctor(lay.root_cls, root, lay.root_cls.__name__)}
    for f in lay.fields:
        if f.role == "arg":
            outer[f.name] = f"v[{ix[f.name]}]" if f.mask is None else f"(v[{ix[f.name]}] & {f.mask})"
    src.append(f"    return {_ctor(lay.cls, outer, lay.cls.__name__)}")
    return "\n".join(src) + "\n"


def _compile(lay: Layout, fname: str, source: str, extra: dict[str, object] | None = None) -> Callable:
    """Compile generated ``source`` defining ``fname``; its globals are the helpers and ``lay``'s
    precompiled structs. The source is registered with :mod:`linecache` so tracebacks show it."""
    names: dict[str, object] = {
        "_LAYOUT": lay, "_pack": lay.struct.pack, "_unpack": lay.struct.unpack,
        "_PREFIX": MAGIC + bytes((VERSION, lay.msg_type)), "_MAGIC": MAGIC, "_VERSION": VERSION,
        "_isfinite": _isfinite, "_array": np.array, "_ndarray": np.ndarray, "_vec": _vec,
        "_bad_lengths": _bad_lengths, "_as_bytes": _as_bytes,
        "_validate": _validate, "_non_finite": _non_finite, "_non_finite_flat": _non_finite_flat,
        "_pack_error": _pack_error, "_struct_error": struct.error,
        "_text": _text, "_text_ok": _text_ok, "_untext": _untext,
    }
    names.update(extra or {})
    filename = f"<plant_link codec {fname}>"
    exec(compile(source, filename, "exec"), names)
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    fn = names[fname]
    fn.__source__ = source
    fn.__module__ = __name__
    fn.__qualname__ = fname
    return fn


def make_encoder(lay: Layout, name: str, positional: Sequence[str] | None = None) -> Callable[..., bytes]:
    """An encoder of ``lay`` generated from its table: ``name(<root>, *, instance, epoch,
    <arg fields>)``, or with all parameters ``positional`` in the given order."""
    return _compile(lay, name, _encoder_source(lay, name, positional))


def make_flat_encoder(lay: Layout, name: str, positional: Sequence[str] | None = None) -> Callable[..., bytes]:
    """An encoder of ``lay`` taking all its float elements as one flat sequence ``values``
    (wire order) and the other fields by name (see :func:`encode_truth_values`)."""
    return _compile(lay, name, _flat_encoder_source(lay, name, positional))


def make_decoder(lay: Layout, name: str, positional: Sequence[str] | None = None) -> Callable:
    """A decoder of ``lay`` generated from its table: ``name(data, *, instance=None)``, or
    ``name(data, instance=None)`` with ``positional=("data", "instance")``."""
    names: dict[str, object] = {}
    source = _decoder_source(lay, name, names, positional)
    return _compile(lay, name, source, names)


# ------------------------------------------------------------------------------------------------
# The codec
# ------------------------------------------------------------------------------------------------

_encode_sensor_frame = make_encoder(SENSORS_LAYOUT, "encode_sensor_frame")
_encode_rotor_command = make_encoder(COMMAND_LAYOUT, "encode_rotor_command")
_encode_truth = make_encoder(TRUTH_LAYOUT, "encode_truth")
_encode_clock = make_encoder(CLOCK_LAYOUT, "encode_clock")
_encode_truth_values = make_flat_encoder(TRUTH_LAYOUT, "encode_truth_values")
_encode_sim_setting = make_encoder(SIM_LAYOUT, "encode_sim_setting")

_decode_sensor_frame = make_decoder(SENSORS_LAYOUT, "decode_sensor_frame")
_decode_rotor_command = make_decoder(COMMAND_LAYOUT, "decode_rotor_command")
_decode_truth = make_decoder(TRUTH_LAYOUT, "decode_truth")
_decode_clock = make_decoder(CLOCK_LAYOUT, "decode_clock")
_decode_sim = make_decoder(SIM_LAYOUT, "decode_sim")


def _generated(fn: Callable) -> Callable:
    """Decorator: the public function *is* the generated ``fn`` (no wrapper call on the
    per-frame path); the decorated definition only declares its signature, types and docstring.
    The two signatures must agree (checked here, at import)."""
    import inspect

    def use(declared: Callable) -> Callable:
        want = list(inspect.signature(declared).parameters.values())
        got = list(inspect.signature(fn).parameters.values())
        if [(p.name, p.kind, p.default) for p in want] != [(p.name, p.kind, p.default) for p in got]:
            raise TypeError(f"generated {fn.__name__}{inspect.signature(fn)} does not match the declared "
                            f"{declared.__name__}{inspect.signature(declared)}")
        fn.__doc__ = declared.__doc__
        fn.__annotations__ = dict(declared.__annotations__)
        return fn

    return use


@_generated(_encode_sensor_frame)
def encode_sensor_frame(frame: SensorFrame, *, instance: int, epoch: int) -> bytes:
    """Encode a :class:`SensorFrame` of plant session ``epoch`` (SENSORS, 160 bytes).

    Vectors are numpy arrays or sequences (gyro, accel, pos: 3 values); an absent slow sensor
    (``None``) is written as zeros with its ``present`` bit clear.

    Raises:
        NonFiniteValue: a NaN or infinity in any float (named); ValueError: a wrong vector length
        or an integer out of range (named).
    """


@_generated(_decode_sensor_frame)
def decode_sensor_frame(data: bytes, *, instance: int | None = None) -> SensorMessage:
    """Decode a SENSORS message completely or raise :class:`MalformedMessage` (``instance``:
    also check the header's instance)."""


@_generated(_encode_rotor_command)
def encode_rotor_command(command: RotorCommand, *, instance: int, epoch: int, plant_epoch: int,
                         flags: int = 0) -> bytes:
    """Encode a :class:`RotorCommand` (rad/s) answering frame ``command.frame`` of plant session
    ``plant_epoch``; ``epoch`` is the sender's (autopilot's) own session id (COMMAND, 72 bytes).

    Raises:
        NonFiniteValue; ValueError: 4 speeds required, undefined ``flags`` bits, ints out of range.
    """


@_generated(_decode_rotor_command)
def decode_rotor_command(data: bytes, *, instance: int | None = None) -> CommandMessage:
    """Decode a COMMAND message completely or raise :class:`MalformedMessage`; undefined flag
    bits are dropped."""


@_generated(_encode_truth)
def encode_truth(truth: TruthState, *, instance: int, epoch: int, frame: int) -> bytes:
    """Encode the plant's :class:`TruthState` after frame ``frame`` (TRUTH, 272 bytes)."""


@_generated(_encode_truth_values)
def encode_truth_values(values: Sequence[float], *, instance: int, epoch: int, frame: int, t_us: int,
                        on_ground: bool) -> bytes:
    """TRUTH from its 29 floats in wire order (pos_m, vel_m_s, quat_wxyz, euler_rad,
    body_rates_rad_s, euler_rates_rad_s, omega_rad_s, wind_m_s, aero_force_n; units as
    :class:`TruthState`), e.g. :meth:`sitl.plant.Plant.truth_values`: the same bytes as
    :func:`encode_truth` of the same state, without building arrays."""


@_generated(_decode_truth)
def decode_truth(data: bytes, *, instance: int | None = None) -> TruthMessage:
    """Decode a TRUTH message completely or raise :class:`MalformedMessage`."""


@_generated(_encode_clock)
def encode_clock(status: ClockStatus, *, instance: int, epoch: int) -> bytes:
    """Encode a :class:`ClockStatus` (CLOCK, 112 bytes; ``achieved_speedup`` as f32)."""


@_generated(_decode_clock)
def decode_clock(data: bytes, *, instance: int | None = None) -> ClockMessage:
    """Decode a CLOCK message completely or raise :class:`MalformedMessage` (also for a
    ``mode`` or ``state`` outside :class:`Mode` / :class:`PlantState`)."""


@_generated(_encode_sim_setting)
def encode_sim_setting(setting: SimValue, *, instance: int, epoch: int) -> bytes:
    """Encode one SIM setting of the autopilot session ``epoch`` (SIM, 40 bytes).

    Structural checks only (the receiving plant checks the name and range against
    :mod:`autopilot.plant_link.sim_settings`; :func:`encode_sim` checks them first).

    Raises:
        BadText: ``setting.name`` is not 1..16 visible ASCII characters; NonFiniteValue.
    """


def encode_sim(name: str, value: float, *, instance: int, epoch: int) -> bytes:
    """Encode the SIM message setting ``name`` to ``value`` (its unit), after checking both
    against :mod:`autopilot.plant_link.sim_settings` (what a plant would reject is not sent).

    Raises:
        ValueError: unknown name, value not finite, not whole for an integer setting, or out of
        range (the reason in the message).
    """
    reason = sim_settings.validate(name, value)
    if reason is not None:
        raise ValueError(reason)
    return _encode_sim_setting(SimValue(name, float(value)), instance=instance, epoch=epoch)


@_generated(_decode_sim)
def decode_sim(data: bytes, *, instance: int | None = None) -> SimMessage:
    """Decode a SIM message completely or raise :class:`MalformedMessage` (:class:`BadText` for
    a ``name`` that is not 1..16 visible ASCII characters, NUL-padded). Whether the name is a
    known setting and the value in its range is the receiver's check
    (:func:`autopilot.plant_link.sim_settings.validate`)."""


_TRUTH_FRAME = struct.Struct("<" + next(f.code for f in TRUTH_LAYOUT.fields if f.name == "frame"))
_TRUTH_FRAME_OFFSET = TRUTH_LAYOUT.offsets["frame"]


def truth_frame(data: bytes) -> int:
    """The ``frame`` field of a TRUTH payload whose header was validated (no body decoding)."""
    return _TRUTH_FRAME.unpack_from(data, _TRUTH_FRAME_OFFSET)[0]

_DECODERS = {
    SENSORS_LAYOUT.msg_type: _decode_sensor_frame,
    COMMAND_LAYOUT.msg_type: _decode_rotor_command,
    TRUTH_LAYOUT.msg_type: _decode_truth,
    CLOCK_LAYOUT.msg_type: _decode_clock,
    SIM_LAYOUT.msg_type: _decode_sim,
}
if set(_DECODERS) != set(LAYOUTS):
    raise ImportError("plant link: a message type without a decoder")


def decode(data, *, instance: int | None = None):
    """Decode any plant-link message by its header type (a :class:`SensorMessage`,
    :class:`CommandMessage`, :class:`TruthMessage`, :class:`ClockMessage` or :class:`SimMessage`)."""
    data = _as_bytes(data)
    h = peek_header(data, None, instance)
    return _DECODERS[h.msg_type](data, instance=instance)


GENERATED = {
    name: globals()[name] for name in ("encode_sensor_frame", "decode_sensor_frame", "encode_rotor_command",
                                       "decode_rotor_command", "encode_truth", "encode_truth_values",
                                       "decode_truth", "encode_clock", "decode_clock", "encode_sim_setting",
                                       "decode_sim")
}
"""The generated functions by name (each has its source in ``__source__``)."""

