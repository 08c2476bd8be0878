"""Encoders and decoders of the plant-link messages, generated from the field tables.

Every message's byte table lives once, in :mod:`autopilot.plant_link.schema` (a :class:`Layout`
of :class:`Field` rows). At import this module has :mod:`autopilot.plant_link.codegen` turn each
table into straight-line Python source (one ``struct.pack`` / ``struct.unpack`` of the whole
message, no loop and no dict per call) and compile it: the encoder and the decoder of a message
are two views of the same table and cannot disagree, and the per-frame path is as fast as
hand-written code (the plant runs it 250 times per simulated second, in lockstep often thousands
of times per second). ``python -m autopilot.plant_link`` prints the generated source; it is also
on each function as ``__source__``.

Decoding ("never half-decoded", docs/plant-link.md "Validation"): a message either decodes
completely or raises a :class:`~autopilot.plant_link.schema.MalformedMessage` subclass. The
generated decoder checks the well-formed case in one expression (length, magic + version +
type prefix, size, instance, the sum of all floats finite, enum values); anything else goes to
:func:`autopilot.plant_link.validation.validate`, which applies the page's checks in the page's
order and raises the exact error, naming the field for a non-finite value.

Encoding refuses what a receiver would reject: a non-finite float raises
:class:`~autopilot.plant_link.schema.NonFiniteValue` naming the field, a text that is not 1..N
visible ASCII characters :class:`~autopilot.plant_link.schema.BadText`, a wrong vector length,
an undefined flag or an integer out of its field's range raises ``ValueError`` naming the field.
"""

from __future__ import annotations

import struct
from typing import Callable, Sequence

from autopilot.plant_link import sim_settings
from autopilot.plant_link.codegen import make_decoder, make_encoder, make_flat_encoder
from autopilot.plant_link.schema import (
    CLOCK_LAYOUT,
    COMMAND_LAYOUT,
    LAYOUTS,
    SENSORS_LAYOUT,
    SIM_LAYOUT,
    TRUTH_LAYOUT,
    ClockMessage,
    ClockStatus,
    CommandMessage,
    SensorMessage,
    SimMessage,
    SimValue,
    TruthMessage,
)
from autopilot.plant_link.validation import as_bytes, peek_header
from autopilot.samples import RotorCommand, SensorFrame, TruthState

__all__ = ["GENERATED", "decode", "decode_clock", "decode_rotor_command", "decode_sensor_frame", "decode_sim",
           "decode_truth", "encode_clock", "encode_rotor_command", "encode_sensor_frame", "encode_sim",
           "encode_sim_setting", "encode_truth", "encode_truth_values", "peek_header", "truth_frame"]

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
    data = as_bytes(data)
    h = peek_header(data, None, instance)
    return _DECODERS[h.msg_type](data, instance=instance)


GENERATED = {
    name: globals()[name] for name in ("encode_sensor_frame", "decode_sensor_frame", "encode_rotor_command",
                                       "decode_rotor_command", "encode_truth", "encode_truth_values",
                                       "decode_truth", "encode_clock", "decode_clock", "encode_sim_setting",
                                       "decode_sim")
}
"""The generated functions by name (each has its source in ``__source__``)."""


