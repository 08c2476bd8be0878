"""The table-driven codec, checked field by field from the tables themselves.

For every message type a value is built with a distinct number in every field of its table;
the encoded bytes are read back at each field's table offset with an independent one-field
``struct`` (so the encoder is checked against the table, not against the decoder), then decoded
and compared. Every float field, element by element, is then made non-finite on both sides.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from autopilot import plant_link as pl
from autopilot.plant_link import codec, codegen
from autopilot.samples import RotorCommand

LAYOUTS = list(pl.LAYOUTS.values())
IDS = [lay.name for lay in LAYOUTS]
INSTANCE, EPOCH = 3, 0xC0FFEE01


def _field_value(f: pl.Field, k: int):
    """A distinct value for field number ``k`` (a list for a vector)."""
    if f.enum is not None:
        return f.enum(1)
    if f.is_text:
        return f"F{k}_TEXT"
    if f.is_float:
        vals = [k + 0.5 + i / 8 for i in range(f.count)]  # exact in f32 and f64
    else:
        vals = [1000 * k + i + 1 for i in range(f.count)]
    return vals if f.count > 1 else vals[0]


def _python_value(f: pl.Field, value):
    return np.array(value, dtype=float) if f.count > 1 else value


def _build(lay: pl.Layout, override: dict | None = None):
    """(root object, encoder keyword args, expected wire value per field name)."""
    override = override or {}
    wire, root_kw, group_kw, args = {}, {}, {}, {}
    for k, f in enumerate(lay.fields):
        if f.role == "reserved":
            wire[f.name] = 0
            continue
        if f.role == "presence":
            continue
        if f.role == "bits":
            for attr, _bit in f.bits:
                root_kw[attr] = True
            wire[f.name] = sum(bit for _a, bit in f.bits)
            continue
        v = override.get(f.name, _field_value(f, k))
        if f.role == "arg":
            v = override.get(f.name, 1 if f.mask is not None else v)   # a defined flag
            args[f.name] = v
        elif f.group is None:
            root_kw[f.attr] = v if f.is_text else _python_value(f, v)
        else:
            group_kw.setdefault(f.group, {})[f.attr] = _python_value(f, v)
        wire[f.name] = v.encode("ascii").ljust(f.count, b"\0") if f.is_text else v
    present = 0
    for g in lay.groups:
        root_kw[g.name] = g.cls(**group_kw[g.name])
        present |= g.bit
    if lay.presence is not None:
        wire[lay.presence.name] = present
    return lay.root_cls(**root_kw), args, wire


def _encode(lay: pl.Layout, root, args) -> bytes:
    enc = {pl.MSG_SENSORS: pl.encode_sensor_frame, pl.MSG_COMMAND: pl.encode_rotor_command,
           pl.MSG_TRUTH: pl.encode_truth, pl.MSG_CLOCK: pl.encode_clock,
           pl.MSG_SIM: pl.encode_sim_setting}[lay.msg_type]
    return enc(root, instance=INSTANCE, epoch=EPOCH, **args)


def _decode(lay: pl.Layout, data: bytes):
    dec = {pl.MSG_SENSORS: pl.decode_sensor_frame, pl.MSG_COMMAND: pl.decode_rotor_command,
           pl.MSG_TRUTH: pl.decode_truth, pl.MSG_CLOCK: pl.decode_clock, pl.MSG_SIM: pl.decode_sim}[lay.msg_type]
    return dec(data, instance=INSTANCE)


def _attr(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("lay", LAYOUTS, ids=IDS)
def test_every_field_lands_at_its_table_offset_and_decodes_back(lay):
    root, args, wire = _build(lay)
    data = _encode(lay, root, args)
    assert len(data) == lay.size
    assert pl.HEADER.unpack_from(data) == (pl.MAGIC, pl.VERSION, lay.msg_type, INSTANCE, lay.size, 0, EPOCH)
    for f in lay.fields:
        got = struct.unpack_from("<" + f.code, data, lay.offsets[f.name])
        want = wire[f.name]
        assert list(got) == (list(want) if f.is_vector else [want]), f.name
    msg = _decode(lay, data)
    assert (msg.epoch, msg.instance) == (EPOCH, INSTANCE)
    decoded_root = getattr(msg, lay.root)
    for f in lay.fields:
        if f.role in ("reserved", "presence"):
            continue
        if f.role == "bits":
            for attr, _bit in f.bits:
                assert getattr(decoded_root, attr) is True, attr
            continue
        got = getattr(msg, f.name) if f.role == "arg" else _attr(decoded_root, f.name)
        if f.is_text:
            assert isinstance(got, str) and got.encode("ascii").ljust(f.count, b"\0") == wire[f.name], f.name
        elif f.count > 1:
            assert isinstance(got, np.ndarray) and got.tolist() == wire[f.name], f.name
        else:
            assert got == wire[f.name], f.name


@pytest.mark.parametrize("lay", LAYOUTS, ids=IDS)
def test_every_float_element_non_finite_is_refused_and_named_both_ways(lay):
    root, args, _wire = _build(lay)
    good = _encode(lay, root, args)
    for f in lay.floats:
        for i in range(f.count):
            where = f"{f.name}[{i}]" if f.count > 1 else f.name
            for bad in (math.nan, math.inf, -math.inf):
                value = _field_value(f, lay.fields.index(f))
                if f.count > 1:
                    value = list(value)
                    value[i] = bad
                else:
                    value = bad
                r, a, _ = _build(lay, {f.name: value})
                with pytest.raises(pl.NonFiniteValue, match=r"non-finite value .* in " + where.replace("[", r"\[")):
                    _encode(lay, r, a)
                data = bytearray(good)
                code = "<f" if f.type == "f32" else "<d"
                struct.pack_into(code, data, lay.offsets[f.name] + i * struct.calcsize(code), bad)
                with pytest.raises(pl.NonFiniteValue, match=where.replace("[", r"\[")):
                    _decode(lay, bytes(data))


def _f64(lay: pl.Layout) -> list[pl.Field]:
    return [f for f in lay.floats if f.type == "f64"]


@pytest.mark.parametrize("lay", [lay for lay in LAYOUTS if sum(f.count for f in _f64(lay)) >= 2],
                         ids=[lay.name for lay in LAYOUTS if sum(f.count for f in _f64(lay)) >= 2])
def test_finite_values_whose_sum_overflows_still_round_trip(lay):
    """The one-expression finiteness check sums the floats; a sum that overflows to infinity
    must not reject finite values (the fallback checks each one)."""
    floats = _f64(lay)
    big = {f.name: ([1e308] * f.count if f.count > 1 else 1e308) for f in floats}
    root, args, wire = _build(lay, big)
    data = _encode(lay, root, args)
    msg = _decode(lay, data)
    f = floats[0]
    got = getattr(msg, f.name) if f.role == "arg" else _attr(getattr(msg, lay.root), f.name)
    assert np.all(np.asarray(got) == 1e308)


def test_integers_out_of_range_are_refused_naming_the_field():
    cmd = RotorCommand(-1, 0, np.zeros(4))
    with pytest.raises(ValueError, match="frame = -1 does not fit u64"):
        pl.encode_rotor_command(cmd, instance=0, epoch=1, plant_epoch=1)
    with pytest.raises(ValueError, match="instance = 70000 does not fit u16"):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=70000, epoch=1, plant_epoch=1)
    with pytest.raises(ValueError, match="epoch = 4294967296 does not fit u32"):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=0, epoch=2**32, plant_epoch=1)
    st = pl.ClockStatus(0, 0, 4000, pl.Mode.LOCKSTEP, pl.PlantState.RUNNING, achieved_speedup=1e39)
    with pytest.raises(ValueError, match="achieved_speedup = 1e\\+39 does not fit f32"):
        pl.encode_clock(st, instance=0, epoch=1)


def test_vector_lengths_and_flags_are_checked_on_encode():
    with pytest.raises(ValueError, match="omega_rad_s: expected 4 values, got 3"):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(3)), instance=0, epoch=1, plant_epoch=1)
    with pytest.raises(ValueError, match="undefined flags 0x80"):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=0, epoch=1, plant_epoch=1, flags=0x80)
    with pytest.raises(ValueError, match="expected 29 float values, got 28"):
        pl.encode_truth_values((0.0,) * 28, frame=0, t_us=0, on_ground=False, instance=0, epoch=1)


def test_sequences_and_numpy_scalars_encode_like_arrays():
    a = RotorCommand(4, 16000, np.array([1.0, 2.0, 3.0, 4.0]))
    b = RotorCommand(np.int64(4), np.int64(16000), [1, 2.0, np.float64(3.0), np.float32(4.0)])
    kw = dict(instance=0, epoch=1, plant_epoch=2)
    assert pl.encode_rotor_command(a, **kw) == pl.encode_rotor_command(b, **kw)


def test_undefined_command_flag_bits_are_dropped_on_decode():
    data = bytearray(pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=0, epoch=1, plant_epoch=1))
    struct.pack_into("<I", data, pl.COMMAND_LAYOUT.offsets["flags"], 0xF0 | pl.FLAG_RESET)
    assert pl.decode_rotor_command(bytes(data)).flags == pl.FLAG_RESET


@pytest.mark.parametrize("name,bad", [("mode", 2), ("state", 3), ("mode", 255)])
def test_clock_enum_values_outside_the_page_are_malformed(name, bad):
    data = bytearray(pl.encode_clock(pl.ClockStatus(0, 0, 4000, pl.Mode.LOCKSTEP, pl.PlantState.STARTING),
                                     instance=0, epoch=1))
    data[pl.CLOCK_LAYOUT.offsets[name]] = bad
    with pytest.raises(pl.MalformedMessage, match=f"{bad} is not a valid"):
        pl.decode_clock(bytes(data))


def test_reserved_and_undefined_bits_are_ignored_on_receipt():
    """docs/plant-link.md: a receiver must not reject a message for reserved fields or
    undefined presence/flag bits."""
    frame = pl.decode_sensor_frame(bytes.fromhex(
        "51504c4b02010000a000000001000000") + bytes(144)).frame  # an all-zero body
    assert frame.position is None
    data = bytearray(pl.encode_truth_values((0.0,) * 29, frame=1, t_us=4000, on_ground=False, instance=0, epoch=1))
    struct.pack_into("<H", data, 10, 0xFFFF)                                  # header reserved
    struct.pack_into("<II", data, pl.TRUTH_LAYOUT.offsets["flags"], 0xFFFFFFFE, 0xFFFFFFFF)
    t = pl.decode_truth(bytes(data))
    assert t.truth.on_ground is False and t.frame == 1


def test_truth_flat_encoder_equals_the_object_encoder():
    root, args, _ = _build(pl.TRUTH_LAYOUT)
    root = replace(root, on_ground=False)
    flat = np.concatenate([getattr(root, f.name) for f in pl.TRUTH_LAYOUT.floats]).tolist()
    assert pl.encode_truth_values(flat, frame=args["frame"], t_us=root.t_us, on_ground=False, instance=2,
                                  epoch=9) == pl.encode_truth(root, frame=args["frame"], instance=2, epoch=9)


def test_generated_code_has_no_per_call_loop_and_one_struct_call():
    for name, fn in codec.GENERATED.items():
        src = fn.__source__
        assert " for " not in src and "while" not in src, name
        assert src.count("_pack(") + src.count("_unpack(") == 1, name
        assert fn is getattr(pl, name)


def test_the_plant_uses_the_same_generated_codec():
    """sitl's per-frame codec is generated from the same tables (positional variants), so it
    is the link's codec byte for byte and rejection for rejection."""
    from sitl import server

    for fn, lay in ((server.encode_sensor_frame_fast, pl.SENSORS_LAYOUT), (server.encode_truth_fast, pl.TRUTH_LAYOUT),
                    (server.decode_command_fast, pl.COMMAND_LAYOUT)):
        assert fn.__globals__["_LAYOUT"] is lay and fn.__source__.startswith(f"def {fn.__name__}(")
    root, args, _ = _build(pl.SENSORS_LAYOUT)
    assert server.encode_sensor_frame_fast(root, INSTANCE, EPOCH) == _encode(pl.SENSORS_LAYOUT, root, args)
    cmd = pl.encode_rotor_command(RotorCommand(5, 20000, np.arange(4.0)), instance=1, epoch=2, plant_epoch=3)
    a, b = server.decode_command_fast(cmd, 1), pl.decode_rotor_command(cmd, instance=1)
    assert (a.epoch, a.plant_epoch, a.command.frame, a.command.omega_rad_s.tolist()) == \
        (b.epoch, b.plant_epoch, b.command.frame, b.command.omega_rad_s.tolist())
    with pytest.raises(pl.WrongInstance):
        server.decode_command_fast(cmd, 2)


def test_positional_variants_must_name_every_parameter():
    with pytest.raises(ValueError, match="permutation"):
        codegen.make_encoder(pl.SENSORS_LAYOUT, "enc", positional=("frame", "epoch"))
    with pytest.raises(ValueError, match="follows one with a default"):
        codegen.make_encoder(pl.COMMAND_LAYOUT, "enc",
                           positional=("command", "flags", "instance", "epoch", "plant_epoch"))


def test_layout_tables_are_checked_when_defined():
    f = pl.SENSORS_LAYOUT.fields
    with pytest.raises(ValueError, match="contiguous"):
        pl.Layout("x", "x", 9, pl.SensorMessage, "frame", pl.SENSORS_LAYOUT.root_cls,
                  fields=f[:5] + (f[7], f[5], f[6]) + f[8:], groups=pl.SENSORS_LAYOUT.groups)
    t = pl.TRUTH_LAYOUT
    with pytest.raises(ValueError, match="nothing on the wire feeds TruthState"):
        pl.Layout("x", "x", 9, pl.TruthMessage, "truth", t.root_cls,
                  fields=tuple(x for x in t.fields if x.name != "wind_m_s"))
    with pytest.raises(ValueError, match="unknown wire type"):
        pl.Field("x", "f16")


def test_a_declared_signature_must_match_the_generated_one():
    def declared(frame, *, instance: int) -> bytes:
        """wrong: the generated encoder also takes epoch"""

    with pytest.raises(TypeError, match="does not match"):
        codec._generated(pl.encode_sensor_frame)(declared)
