"""Code generation: each message's field table (:class:`~autopilot.plant_link.schema.Layout`) as
straight-line Python source, one ``struct.pack`` / ``struct.unpack`` of the whole message and no
loop or dict per call, compiled the way :mod:`dataclasses` generates ``__init__``
(:func:`make_encoder`, :func:`make_flat_encoder`, :func:`make_decoder`). The generated code
calls the checks of :mod:`autopilot.plant_link.validation` off its fast path; the codec
(:mod:`autopilot.plant_link.codec`) is what this module generates from the schema's tables."""

from __future__ import annotations

import linecache
import math
import struct
from dataclasses import fields as dataclass_fields
from typing import Callable, Sequence

import numpy as np

from autopilot.plant_link import validation as check
from autopilot.plant_link.schema import HEADER_FIELDS, HEADER_ITEMS, MAGIC, VERSION, Layout

#: The generated functions are the codec's (their ``__module__``).
CODEC_MODULE = "autopilot.plant_link.codec"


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
        "_isfinite": math.isfinite, "_array": np.array, "_ndarray": np.ndarray, "_vec": check.as_float_list,
        "_bad_lengths": check.bad_lengths, "_as_bytes": check.as_bytes,
        "_validate": check.validate, "_non_finite": check.non_finite, "_non_finite_flat": check.non_finite_flat,
        "_pack_error": check.pack_error, "_struct_error": struct.error,
        "_text": check.text_bytes, "_text_ok": check.text_ok, "_untext": check.untext,
    }
    names.update(extra or {})
    filename = f"<plant_link codec {fname}>"
    exec(compile(source, filename, "exec"), names)
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    fn = names[fname]
    fn.__source__ = source
    fn.__module__ = CODEC_MODULE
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
