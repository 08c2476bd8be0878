"""The plant link: the autopilot's hardware interface to a (simulated) vehicle, over eclipse-zenoh.

This module is the single definition of the wire protocol between the autopilot and any plant
(``sitl`` or another simulator). The full specification, with byte tables, units, frames, lockstep
and paced semantics and the version policy, is ``docs/plant-link.md``; the constants and
``struct`` formats below are normative and the document mirrors them.

Summary
-------
Keys (``prefix`` = ``link.key_prefix``, default ``quad``; ``I`` = vehicle instance):

=========================  =========  ==========================================
key                        direction  message
=========================  =========  ==========================================
``<prefix>/<I>/sensors``   plant ->   :data:`MSG_SENSORS` (one per frame)
``<prefix>/<I>/command``   -> plant   :data:`MSG_COMMAND` (answers a frame)
``<prefix>/<I>/truth``     plant ->   :data:`MSG_TRUTH` (one per frame, optional)
``<prefix>/<I>/clock``     plant ->   :data:`MSG_CLOCK` (at start, 1 Hz, on change)
=========================  =========  ==========================================

Every message is ``HEADER`` (16 bytes) followed by a fixed-size body; all fields little-endian,
floats IEEE-754 binary64, times integer microseconds of simulated time. A decoder checks magic,
version, message type, total size, (optionally) the instance, and that every float is finite,
before it builds anything: a message is either decoded completely or rejected with a subclass
of :class:`MalformedMessage` (never half-decoded).

The header's ``epoch`` is the sender's session id: a random non-zero 32-bit number drawn when
the sending process (or plant reset) starts. A change of the plant epoch in sensor frames tells
the autopilot the plant restarted (frame counter back at 0); a command carries the plant epoch
it answers, so commands from before a plant restart are recognised as stale.
"""

from __future__ import annotations

import enum
import json
import logging
import math
import queue
import secrets
import struct
import threading
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from autopilot.samples import (
    BaroSample,
    HeadingSample,
    ImuSample,
    PositionSample,
    RotorCommand,
    SensorFrame,
    TruthState,
)

log = logging.getLogger(__name__)

# ------------------------------------------------------------------------------------------------
# Constants
# ------------------------------------------------------------------------------------------------

MAGIC = b"QPLK"
"""First four bytes of every message (ASCII "QPLK": quadrotor plant link)."""

VERSION = 2
"""Protocol version. Any change to a layout or to the meaning of a field increments it.

2: CLOCK ``speedup`` is the requested speed-up in both modes (0 = unpaced lockstep; lockstep can
be paced), the former reserved u32 at offset 52 carries ``achieved_speedup`` (f32), mode 1 is
called free-running."""

MSG_SENSORS = 1
MSG_COMMAND = 2
MSG_TRUTH = 3
MSG_CLOCK = 4

MESSAGE_NAMES = {MSG_SENSORS: "sensors", MSG_COMMAND: "command", MSG_TRUTH: "truth", MSG_CLOCK: "clock"}

# Header: magic[4], version u8, msg_type u8, instance u16, size u16 (whole message), reserved u16,
# epoch u32 (sender's session id).
HEADER = struct.Struct("<4sBBHHHI")

# Sensor frame body.
#   frame u64, t_us i64, present u32 (bit0 position, bit1 heading, bit2 baro), reserved u32,
#   imu:      t_us i64, gyro_rad_s[3] f64 (body FLU), accel_m_s2[3] f64 (specific force, body FLU)
#   position: t_us i64, pos_m[3] f64 (world ENU)
#   heading:  t_us i64, psi_rad f64
#   baro:     t_us i64, alt_m f64
SENSORS_BODY = struct.Struct("<QqII" "q3d3d" "q3d" "qd" "qd")

# Rotor command body.
#   plant_epoch u32 (epoch of the sensor frame answered), flags u32, frame u64 (answered),
#   t_us i64 (t_us of the frame answered), omega_rad_s[4] f64
COMMAND_BODY = struct.Struct("<IIQq4d")

# Truth body.
#   frame u64, t_us i64, flags u32 (bit0 on_ground), reserved u32,
#   pos_m[3], vel_m_s[3] (world ENU), quat_wxyz[4] (body->world), euler_rad[3] (phi, theta, psi),
#   body_rates_rad_s[3] (p, q, r), euler_rates_rad_s[3], omega_rad_s[4] (actual rotor speeds),
#   wind_m_s[3] (world ENU), aero_force_n[3] (world ENU)
TRUTH_BODY = struct.Struct("<QqII" "3d3d4d3d3d3d4d3d3d")

# Clock / status body.
#   frame u64, t_us i64, frame_period_us u32, mode u8 (Mode), state u8, reserved u16,
#   speedup f64 (requested speed-up, simulated / wall time; 0 = unpaced lockstep),
#   peer_epoch u32 (autopilot epoch last accepted, 0 none),
#   achieved_speedup f32 (simulated / wall time over the last 1 s clock interval, 0 before the first),
#   then u64 counters: commands_accepted, commands_ignored (duplicate/stale/future/wrong epoch),
#   malformed, resends, motor_cuts, restarts, plant_rejected_commands
CLOCK_BODY = struct.Struct("<QqIBBHdIf7Q")

# Command flags.
FLAG_HELLO = 0x1
"""The autopilot (re)started or lost track: the plant re-publishes its current sensor frame at
once. ``frame``/``plant_epoch`` are not checked and the rotor speeds are not applied."""
FLAG_RESET = 0x2
"""Ask the plant to restart its scenario: state back to the initial state, frame 0, a new plant
epoch. The rotor speeds are not applied."""
COMMAND_FLAGS = FLAG_HELLO | FLAG_RESET

# Sensor presence bits.
HAS_POSITION = 0x1
HAS_HEADING = 0x2
HAS_BARO = 0x4

TRUTH_ON_GROUND = 0x1


class Mode(enum.IntEnum):
    """How the plant advances simulated time (CLOCK ``mode``).

    - ``LOCKSTEP`` (0): one frame per accepted answer, never a frame skipped; optionally paced so
      simulated time runs at most ``speedup`` x wall clock (``speedup`` 0: as fast as answered).
      The default of ``sitl`` and ``sim-vehicle`` (at 1x).
    - ``FREE_RUNNING`` (1, alias ``PACED``, its name in protocol version 1): the plant advances at
      ``speedup`` x wall clock without waiting, holds the last command and cuts the motors after
      ``link.command_timeout_s`` without one (``sitl --free-running``).
    """

    LOCKSTEP = 0
    FREE_RUNNING = 1
    PACED = 1  # alias of FREE_RUNNING (protocol version 1 name)


class PlantState(enum.IntEnum):
    STARTING = 0   # session open, no command accepted yet
    RUNNING = 1    # commands flowing
    STOPPING = 2   # last clock message before the plant closes its session


SIZES = {
    MSG_SENSORS: HEADER.size + SENSORS_BODY.size,
    MSG_COMMAND: HEADER.size + COMMAND_BODY.size,
    MSG_TRUTH: HEADER.size + TRUTH_BODY.size,
    MSG_CLOCK: HEADER.size + CLOCK_BODY.size,
}
"""Total size in bytes of each message type (header included)."""

# ------------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------------


class MalformedMessage(ValueError):
    """A received message is not a valid plant-link message; nothing of it was used."""


class BadMagic(MalformedMessage):
    pass


class UnsupportedVersion(MalformedMessage):
    pass


class WrongSize(MalformedMessage):
    pass


class WrongMessageType(MalformedMessage):
    pass


class WrongInstance(MalformedMessage):
    pass


class NonFiniteValue(MalformedMessage):
    pass


# ------------------------------------------------------------------------------------------------
# Decoded messages
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Header:
    version: int
    msg_type: int
    instance: int
    size: int
    epoch: int


@dataclass(frozen=True, slots=True)
class SensorMessage:
    """A decoded sensor frame and the plant epoch (session) it belongs to."""

    epoch: int
    instance: int
    frame: SensorFrame


@dataclass(frozen=True, slots=True)
class CommandMessage:
    """A decoded rotor command: ``epoch`` is the autopilot's session, ``plant_epoch`` the plant
    session of the frame it answers."""

    epoch: int
    instance: int
    plant_epoch: int
    flags: int
    command: RotorCommand


@dataclass(frozen=True, slots=True)
class TruthMessage:
    epoch: int
    instance: int
    frame: int
    truth: TruthState


@dataclass(frozen=True, slots=True)
class ClockStatus:
    """Plant clock and link counters (published at start, at 1 Hz and on state changes).

    ``speedup`` is the requested speed-up (also readable as :attr:`requested_speedup`): the
    factor simulated time may run faster than wall clock, 0 for unpaced lockstep.
    ``achieved_speedup`` is simulated time / wall time over the last clock interval (about 1 s;
    0 before the first interval completed); sent as f32, so it reads back to ~7 digits.
    """

    frame: int
    t_us: int
    frame_period_us: int
    mode: Mode
    state: PlantState
    speedup: float = 0.0
    peer_epoch: int = 0
    commands_accepted: int = 0
    commands_ignored: int = 0
    malformed: int = 0
    resends: int = 0
    motor_cuts: int = 0
    restarts: int = 0
    plant_rejected_commands: int = 0
    achieved_speedup: float = 0.0

    @property
    def requested_speedup(self) -> float:
        """The requested speed-up (simulated / wall time); 0 means unpaced (lockstep at max)."""
        return self.speedup


@dataclass(frozen=True, slots=True)
class ClockMessage:
    epoch: int
    instance: int
    status: ClockStatus


# ------------------------------------------------------------------------------------------------
# Helpers
# ------------------------------------------------------------------------------------------------


def new_epoch() -> int:
    """A random non-zero 32-bit session id (identity only, not a simulation random source)."""
    while True:
        e = secrets.randbits(32)
        if e:
            return e


def _floats(values: Iterable[float], n: int, what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ValueError(f"{what}: expected {n} values, got {len(out)}")
    return out


def _check_finite(values: Sequence, what: str) -> None:
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise NonFiniteValue(f"{what}: non-finite value {v!r}")


def _pack_header(msg_type: int, instance: int, epoch: int) -> bytes:
    if not 0 <= instance <= 0xFFFF:
        raise ValueError(f"instance {instance} out of range [0, 65535]")
    if not 0 <= epoch <= 0xFFFFFFFF:
        raise ValueError(f"epoch {epoch} out of range [0, 2^32)")
    return HEADER.pack(MAGIC, VERSION, msg_type, instance, SIZES[msg_type], 0, epoch)


def _as_bytes(data) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise TypeError(f"cannot decode a {type(data).__name__}")


def peek_header(data, expected_type: int | None = None, instance: int | None = None) -> Header:
    """Validate and return the header of ``data`` (magic, version, type, size, instance).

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


# ------------------------------------------------------------------------------------------------
# Sensor frames
# ------------------------------------------------------------------------------------------------


def encode_sensor_frame(frame: SensorFrame, *, instance: int, epoch: int) -> bytes:
    """Encode a :class:`SensorFrame` (plant epoch ``epoch``). Raises NonFiniteValue."""
    present = 0
    imu = frame.imu
    fields: list = [int(frame.frame), int(frame.t_us), 0, 0, int(imu.t_us)]
    fields += _floats(imu.gyro_rad_s, 3, "imu.gyro_rad_s") + _floats(imu.accel_m_s2, 3, "imu.accel_m_s2")
    if frame.position is not None:
        present |= HAS_POSITION
        fields += [int(frame.position.t_us), *_floats(frame.position.pos_m, 3, "position.pos_m")]
    else:
        fields += [0, 0.0, 0.0, 0.0]
    if frame.heading is not None:
        present |= HAS_HEADING
        fields += [int(frame.heading.t_us), float(frame.heading.psi_rad)]
    else:
        fields += [0, 0.0]
    if frame.baro is not None:
        present |= HAS_BARO
        fields += [int(frame.baro.t_us), float(frame.baro.alt_m)]
    else:
        fields += [0, 0.0]
    fields[2] = present
    _check_finite(fields, "sensor frame")
    return _pack_header(MSG_SENSORS, instance, epoch) + SENSORS_BODY.pack(*fields)


def decode_sensor_frame(data, *, instance: int | None = None) -> SensorMessage:
    """Decode a sensor message completely or raise :class:`MalformedMessage`."""
    data = _as_bytes(data)
    h = peek_header(data, MSG_SENSORS, instance)
    v = SENSORS_BODY.unpack_from(data, HEADER.size)
    _check_finite(v, "sensor frame")
    frame, t_us, present = v[0], v[1], v[2]
    imu = ImuSample(v[4], np.array(v[5:8]), np.array(v[8:11]))
    position = PositionSample(v[11], np.array(v[12:15])) if present & HAS_POSITION else None
    heading = HeadingSample(v[15], v[16]) if present & HAS_HEADING else None
    baro = BaroSample(v[17], v[18]) if present & HAS_BARO else None
    return SensorMessage(h.epoch, h.instance, SensorFrame(frame, t_us, imu, position, heading, baro))


# ------------------------------------------------------------------------------------------------
# Rotor commands
# ------------------------------------------------------------------------------------------------


def encode_rotor_command(
    command: RotorCommand, *, instance: int, epoch: int, plant_epoch: int, flags: int = 0
) -> bytes:
    """Encode a :class:`RotorCommand` answering frame ``command.frame`` of plant session
    ``plant_epoch``; ``epoch`` is the sender's (autopilot's) own session id."""
    if flags & ~COMMAND_FLAGS:
        raise ValueError(f"undefined command flags 0x{flags:x}")
    fields = [int(plant_epoch), int(flags), int(command.frame), int(command.t_us),
              *_floats(command.omega_rad_s, 4, "omega_rad_s")]
    _check_finite(fields, "rotor command")
    return _pack_header(MSG_COMMAND, instance, epoch) + COMMAND_BODY.pack(*fields)


def decode_rotor_command(data, *, instance: int | None = None) -> CommandMessage:
    """Decode a rotor command completely or raise :class:`MalformedMessage`."""
    data = _as_bytes(data)
    h = peek_header(data, MSG_COMMAND, instance)
    v = COMMAND_BODY.unpack_from(data, HEADER.size)
    _check_finite(v, "rotor command")
    plant_epoch, flags, frame, t_us = v[0], v[1], v[2], v[3]
    return CommandMessage(h.epoch, h.instance, plant_epoch, flags & COMMAND_FLAGS,
                          RotorCommand(frame, t_us, np.array(v[4:8])))


# ------------------------------------------------------------------------------------------------
# Truth
# ------------------------------------------------------------------------------------------------


def encode_truth(truth: TruthState, *, frame: int, instance: int, epoch: int) -> bytes:
    """Encode the plant's :class:`TruthState` after frame ``frame``."""
    fields: list = [int(frame), int(truth.t_us), TRUTH_ON_GROUND if truth.on_ground else 0, 0]
    fields += _floats(truth.pos_m, 3, "pos_m") + _floats(truth.vel_m_s, 3, "vel_m_s")
    fields += _floats(truth.quat_wxyz, 4, "quat_wxyz") + _floats(truth.euler_rad, 3, "euler_rad")
    fields += _floats(truth.body_rates_rad_s, 3, "body_rates_rad_s")
    fields += _floats(truth.euler_rates_rad_s, 3, "euler_rates_rad_s")
    fields += _floats(truth.omega_rad_s, 4, "omega_rad_s") + _floats(truth.wind_m_s, 3, "wind_m_s")
    fields += _floats(truth.aero_force_n, 3, "aero_force_n")
    _check_finite(fields, "truth")
    return _pack_header(MSG_TRUTH, instance, epoch) + TRUTH_BODY.pack(*fields)


_TRUTH_FRAME = struct.Struct("<Q")  # the first field of TRUTH_BODY


def decode_truth(data, *, instance: int | None = None) -> TruthMessage:
    data = _as_bytes(data)
    h = peek_header(data, MSG_TRUTH, instance)
    v = TRUTH_BODY.unpack_from(data, HEADER.size)
    _check_finite(v, "truth")
    a = np.array(v[4:], dtype=float)
    truth = TruthState(
        t_us=v[1], pos_m=a[0:3], vel_m_s=a[3:6], quat_wxyz=a[6:10], euler_rad=a[10:13],
        body_rates_rad_s=a[13:16], euler_rates_rad_s=a[16:19], omega_rad_s=a[19:23],
        wind_m_s=a[23:26], aero_force_n=a[26:29], on_ground=bool(v[2] & TRUTH_ON_GROUND),
    )
    return TruthMessage(h.epoch, h.instance, v[0], truth)


# ------------------------------------------------------------------------------------------------
# Clock / status
# ------------------------------------------------------------------------------------------------


def encode_clock(status: ClockStatus, *, instance: int, epoch: int) -> bytes:
    s = status
    fields = [int(s.frame), int(s.t_us), int(s.frame_period_us), int(s.mode), int(s.state), 0,
              float(s.speedup), int(s.peer_epoch), float(s.achieved_speedup), int(s.commands_accepted),
              int(s.commands_ignored),
              int(s.malformed), int(s.resends), int(s.motor_cuts), int(s.restarts),
              int(s.plant_rejected_commands)]
    _check_finite(fields, "clock")
    return _pack_header(MSG_CLOCK, instance, epoch) + CLOCK_BODY.pack(*fields)


def decode_clock(data, *, instance: int | None = None) -> ClockMessage:
    data = _as_bytes(data)
    h = peek_header(data, MSG_CLOCK, instance)
    v = CLOCK_BODY.unpack_from(data, HEADER.size)
    _check_finite(v, "clock")
    try:
        mode, state = Mode(v[3]), PlantState(v[4])
    except ValueError as exc:
        raise MalformedMessage(f"clock message: {exc}") from None
    status = ClockStatus(v[0], v[1], v[2], mode, state, v[6], v[7], *v[9:16], achieved_speedup=v[8])
    return ClockMessage(h.epoch, h.instance, status)


_DECODERS = {
    MSG_SENSORS: decode_sensor_frame,
    MSG_COMMAND: decode_rotor_command,
    MSG_TRUTH: decode_truth,
    MSG_CLOCK: decode_clock,
}


def decode(data, *, instance: int | None = None):
    """Decode any plant-link message by its header type."""
    data = _as_bytes(data)
    h = peek_header(data, None, instance)
    return _DECODERS[h.msg_type](data, instance=instance)


# ------------------------------------------------------------------------------------------------
# Keys and zenoh configuration
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkKeys:
    sensors: str
    command: str
    truth: str
    clock: str


def link_keys(prefix: str = "quad", instance: int = 0) -> LinkKeys:
    """Key names of one vehicle instance: ``<prefix>/<instance>/sensors|command|truth|clock``."""
    base = f"{prefix}/{int(instance)}"
    return LinkKeys(f"{base}/sensors", f"{base}/command", f"{base}/truth", f"{base}/clock")


def plant_endpoint(host: str = "127.0.0.1", base_port: int = 7447, instance: int = 0) -> str:
    """The default endpoint the plant of ``instance`` listens on: ``tcp/<host>:<base_port+instance>``."""
    return f"tcp/{host}:{base_port + int(instance)}"


def _zenoh_config_dict(listen: Sequence[str], connect: Sequence[str],
                       connect_timeout_s: float | None, low_latency: bool = True) -> dict:
    cfg: dict = {
        "mode": "peer",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
    }
    if low_latency:
        # zenoh's low-latency unicast transport (no batching, no QoS lanes): lockstep round trips
        # median ~180 us instead of ~260 us, p99 halved, on this machine (docs/plant-link.md).
        # Both ends (and any router between them) must use the same setting.
        cfg["transport"] = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
    if connect and connect_timeout_s is not None:
        cfg["connect"]["timeout_ms"] = max(1, int(round(connect_timeout_s * 1000)))
        cfg["connect"]["exit_on_failure"] = True
    return cfg


def plant_zenoh_config(listen: Sequence[str] = ("tcp/127.0.0.1:7447",), connect: Sequence[str] = (),
                       low_latency: bool = True):
    """zenoh config of the plant: a peer listening on ``listen`` (loopback by default), optionally
    also connecting to ``connect`` (e.g. a router), multicast scouting off, the low-latency
    transport unless ``low_latency`` is false (``link.low_latency``)."""
    import zenoh

    return zenoh.Config.from_json5(json.dumps(_zenoh_config_dict(listen, connect, None, low_latency)))


def autopilot_zenoh_config(connect: Sequence[str] = ("tcp/127.0.0.1:7447",), listen: Sequence[str] = (),
                           connect_timeout_s: float | None = None, low_latency: bool = True):
    """zenoh config of the autopilot side: a peer that connects to the plant (or a router) and,
    by default, listens nowhere; multicast scouting off.

    ``connect_timeout_s=None`` opens the session at once and keeps retrying in the background (the
    plant may start later); a number makes :func:`zenoh.open` wait that long for the connection
    and fail if no endpoint answers.
    """
    import zenoh

    return zenoh.Config.from_json5(json.dumps(_zenoh_config_dict(listen, connect, connect_timeout_s, low_latency)))


# ------------------------------------------------------------------------------------------------
# Autopilot-side client
# ------------------------------------------------------------------------------------------------


class PlantLinkClient:
    """The autopilot end of the link (also used by tests and tools).

    Opens a zenoh peer session, subscribes to the sensor frames (and optionally truth and clock)
    of one instance, and publishes rotor commands. Received sensor frames go to ``on_sensors``
    (called in a zenoh thread) if given, else into the bounded queue :attr:`sensors`
    (oldest dropped when full). Malformed messages are dropped, logged and counted in
    :attr:`malformed`.

    ``on_truth_raw`` (instead of ``on_truth``): called with ``(frame, payload bytes)`` of each
    truth message whose header is valid, without decoding the body; the receiver decodes only
    the samples it uses, with :meth:`decode_truth_payload` (the autopilot needs truth only for
    SIM_STATE telemetry unless it flies on truth, so this keeps ~30 us per frame of decoding
    off a thread that competes with the control loop).

    Example::

        with PlantLinkClient(instance=0, connect=["tcp/127.0.0.1:7447"]) as link:
            msg = link.sensors.get(timeout=1.0)
            link.send_command(msg, omega_rad_s)
    """

    def __init__(
        self,
        *,
        instance: int = 0,
        key_prefix: str = "quad",
        connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
        listen: Sequence[str] = (),
        connect_timeout_s: float | None = 5.0,
        on_sensors: Callable[[SensorMessage], None] | None = None,
        subscribe_truth: bool = False,
        on_truth: Callable[[TruthMessage], None] | None = None,
        on_truth_raw: Callable[[int, bytes], None] | None = None,
        subscribe_clock: bool = False,
        on_clock: Callable[[ClockMessage], None] | None = None,
        queue_size: int = 1024,
        epoch: int | None = None,
        low_latency: bool = True,
    ) -> None:
        self.instance = int(instance)
        self.keys = link_keys(key_prefix, instance)
        self.epoch = epoch if epoch is not None else new_epoch()
        self._connect = list(connect)
        self._listen = list(listen)
        self._connect_timeout_s = connect_timeout_s
        self._low_latency = bool(low_latency)
        self._on_sensors = on_sensors
        self._on_truth = on_truth
        self._on_truth_raw = on_truth_raw
        self._on_clock = on_clock
        self._subscribe_truth = subscribe_truth or on_truth is not None or on_truth_raw is not None
        self._subscribe_clock = subscribe_clock or on_clock is not None
        self.sensors: queue.Queue[SensorMessage] = queue.Queue(queue_size)
        self.truth: queue.Queue[TruthMessage] = queue.Queue(queue_size)
        self.clock: queue.Queue[ClockMessage] = queue.Queue(queue_size)
        self.malformed = 0
        self.plant_epoch: int | None = None
        self.plant_restarts = 0
        self._lock = threading.Lock()
        self._session = None
        self._publisher = None
        self._subs: list = []

    # -- lifetime -------------------------------------------------------------------------------
    def open(self) -> "PlantLinkClient":
        import zenoh

        self._session = zenoh.open(autopilot_zenoh_config(self._connect, self._listen, self._connect_timeout_s,
                                                          self._low_latency))
        self._publisher = self._session.declare_publisher(
            self.keys.command, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        self._subs.append(self._session.declare_subscriber(self.keys.sensors, self._sensor_cb))
        if self._subscribe_truth:
            self._subs.append(self._session.declare_subscriber(self.keys.truth, self._truth_cb))
        if self._subscribe_clock:
            self._subs.append(self._session.declare_subscriber(self.keys.clock, self._clock_cb))
        return self

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None
                self._publisher = None
                self._subs.clear()

    def __enter__(self) -> "PlantLinkClient":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def session(self):
        return self._session

    # -- receiving ------------------------------------------------------------------------------
    @staticmethod
    def _put(q: queue.Queue, item) -> None:
        while True:
            try:
                q.put_nowait(item)
                return
            except queue.Full:
                try:
                    q.get_nowait()
                except queue.Empty:
                    pass

    def _bad(self, what: str, exc: Exception) -> None:
        with self._lock:
            self.malformed += 1
        log.error("plant link: dropped malformed %s message: %s", what, exc)

    def _sensor_cb(self, sample) -> None:
        try:
            msg = decode_sensor_frame(sample.payload.to_bytes(), instance=self.instance)
        except MalformedMessage as exc:
            self._bad("sensors", exc)
            return
        if self.plant_epoch is not None and msg.epoch != self.plant_epoch:
            self.plant_restarts += 1
            log.warning("plant link: plant epoch changed %08x -> %08x (plant restarted)", self.plant_epoch, msg.epoch)
        self.plant_epoch = msg.epoch
        if self._on_sensors is not None:
            self._on_sensors(msg)
        else:
            self._put(self.sensors, msg)

    def _truth_cb(self, sample) -> None:
        if self._on_truth_raw is not None:
            data = sample.payload.to_bytes()
            try:
                peek_header(data, MSG_TRUTH, self.instance)
            except MalformedMessage as exc:
                self._bad("truth", exc)
                return
            self._on_truth_raw(_TRUTH_FRAME.unpack_from(data, HEADER.size)[0], data)
            return
        try:
            msg = decode_truth(sample.payload.to_bytes(), instance=self.instance)
        except MalformedMessage as exc:
            self._bad("truth", exc)
            return
        if self._on_truth is not None:
            self._on_truth(msg)
        else:
            self._put(self.truth, msg)

    def _clock_cb(self, sample) -> None:
        try:
            msg = decode_clock(sample.payload.to_bytes(), instance=self.instance)
        except MalformedMessage as exc:
            self._bad("clock", exc)
            return
        if self._on_clock is not None:
            self._on_clock(msg)
        else:
            self._put(self.clock, msg)

    def decode_truth_payload(self, data: bytes) -> TruthMessage | None:
        """Decode a payload given to ``on_truth_raw``; None (logged, counted) if malformed."""
        try:
            return decode_truth(data, instance=self.instance)
        except MalformedMessage as exc:
            self._bad("truth", exc)
            return None

    # -- sending --------------------------------------------------------------------------------
    def send_command(self, answering: SensorMessage, omega_rad_s: Sequence[float]) -> None:
        """Publish rotor speeds (rad/s) answering the received sensor frame ``answering``."""
        cmd = RotorCommand(answering.frame.frame, answering.frame.t_us, np.asarray(omega_rad_s, dtype=float))
        self.publish_raw(encode_rotor_command(cmd, instance=self.instance, epoch=self.epoch,
                                              plant_epoch=answering.epoch))

    def send_hello(self) -> None:
        """Ask the plant to re-publish its current sensor frame now (after an autopilot restart)."""
        self._send_flags(FLAG_HELLO)

    def send_reset(self) -> None:
        """Ask the plant to restart its scenario (new plant epoch, frame 0)."""
        self._send_flags(FLAG_RESET)

    def _send_flags(self, flags: int) -> None:
        cmd = RotorCommand(0, 0, np.zeros(4))
        self.publish_raw(encode_rotor_command(cmd, instance=self.instance, epoch=self.epoch,
                                              plant_epoch=self.plant_epoch or 0, flags=flags))

    def publish_raw(self, payload: bytes) -> None:
        """Publish bytes on the command key as they are (tests use this for malformed messages)."""
        if self._publisher is None:
            raise RuntimeError("PlantLinkClient is not open")
        self._publisher.put(payload)


__all__ = [
    "BadMagic", "COMMAND_BODY", "COMMAND_FLAGS", "CLOCK_BODY", "ClockMessage", "ClockStatus",
    "CommandMessage", "FLAG_HELLO", "FLAG_RESET", "HEADER", "Header", "LinkKeys", "MAGIC",
    "MSG_CLOCK", "MSG_COMMAND", "MSG_SENSORS", "MSG_TRUTH", "MalformedMessage", "Mode",
    "NonFiniteValue", "PlantLinkClient", "PlantState", "SENSORS_BODY", "SIZES", "SensorMessage",
    "TRUTH_BODY", "TruthMessage", "UnsupportedVersion", "VERSION", "WrongInstance",
    "WrongMessageType", "WrongSize", "autopilot_zenoh_config", "decode", "decode_clock",
    "decode_rotor_command", "decode_sensor_frame", "decode_truth", "encode_clock",
    "encode_rotor_command", "encode_sensor_frame", "encode_truth", "link_keys", "new_epoch",
    "peek_header", "plant_endpoint", "plant_zenoh_config",
]
