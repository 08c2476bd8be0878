"""The plant link's wire format as data: message types, constants, field tables, keys.

``docs/plant-link.md`` is the normative specification; this module implements its byte tables.
Each message is described **once**, as a :class:`Layout`: an ordered table of :class:`Field`
rows (name as on the page, wire type, count, unit, role) plus the Python classes a decoder
builds. Everything else is derived from these tables: the ``struct`` formats and sizes below,
the encoders and decoders of :mod:`autopilot.plant_link.codec` (both directions generated from
the same table, so they cannot disagree), and the plant's per-frame codec in ``sitl/server.py``.
``tests/unit/test_plant_link_schema.py`` compares the tables with the page's byte tables
(offset, size, field name, type) and its ``struct`` format summary.

Field roles (:class:`Field` ``role``):

- ``value``: an attribute of the message's root object (dotted names reach into a group, e.g.
  ``imu.gyro_rad_s`` is ``frame.imu.gyro_rad_s`` of a :class:`~autopilot.samples.SensorFrame`);
- ``arg``: an encoder keyword argument and an attribute of the decoded message, not of the root
  object (TRUTH ``frame``, COMMAND ``plant_epoch`` and ``flags``);
- ``reserved``: written as 0, ignored on receipt;
- ``presence``: a bit mask of the optional groups present (SENSORS ``present``); an absent
  group's fields are written as zeros and decoded as ``None``;
- ``bits``: boolean attributes of the root object packed as bits (TRUTH ``flags``: on_ground).

Wire type ``char`` (count N): a text of 1..N visible ASCII characters (0x21..0x7E), NUL-padded
to N bytes (no NUL terminator needed when it is N long); the attribute is a ``str``. The encoder
rejects anything else, the decoder rejects a text with other bytes or bytes after the padding
(:class:`BadText`). SIM ``name`` is one.

Units and frames are those of the page (SI, world ENU, body FLU, times in integer microseconds
of simulated time); each row carries its unit.
"""

from __future__ import annotations

import enum
import secrets
import struct
from dataclasses import MISSING, dataclass, field
from dataclasses import fields as dataclass_fields

from autopilot.samples import (
    BaroSample,
    HeadingSample,
    ImuSample,
    PositionSample,
    RotorCommand,
    SensorFrame,
    TruthState,
)

# ------------------------------------------------------------------------------------------------
# Constants
# ------------------------------------------------------------------------------------------------

MAGIC = b"QPLK"
"""First four bytes of every message (ASCII "QPLK": quadrotor plant link)."""

VERSION = 2
"""Protocol version. Any change to a layout or to the meaning of a field increments it.

2: CLOCK ``speedup`` is the requested speed-up in both modes (0 = unpaced lockstep; lockstep can
be paced), the former reserved u32 at offset 52 carries ``achieved_speedup`` (f32), mode 1 is
called free-running. The SIM message (type 5) was added in version 2 without a version change:
it is a new message type on a new key (older receivers do not subscribe to it, and drop it as an
unknown type if they receive it); no existing layout or meaning changed."""

MSG_SENSORS = 1
MSG_COMMAND = 2
MSG_TRUTH = 3
MSG_CLOCK = 4
MSG_SIM = 5

MESSAGE_NAMES = {MSG_SENSORS: "sensors", MSG_COMMAND: "command", MSG_TRUTH: "truth", MSG_CLOCK: "clock",
                 MSG_SIM: "sim"}

# Command flags.
FLAG_HELLO = 0x1
"""The autopilot (re)started or lost track: the plant re-publishes its current sensor frame at
once. ``frame``/``plant_epoch`` are not checked and the rotor speeds are not applied."""
FLAG_RESET = 0x2
"""Ask the plant to restart its scenario: state back to the initial state, frame 0, a new plant
epoch. The rotor speeds are not applied."""
COMMAND_FLAGS = FLAG_HELLO | FLAG_RESET

# Sensor presence bits (SENSORS ``present``).
HAS_POSITION = 0x1
HAS_HEADING = 0x2
HAS_BARO = 0x4

TRUTH_ON_GROUND = 0x1
"""TRUTH ``flags`` bit0: the vehicle rests on the ground plane."""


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
    """CLOCK ``state``."""

    STARTING = 0   # session open, no command accepted yet
    RUNNING = 1    # commands flowing
    STOPPING = 2   # last clock message before the plant closes its session


# ------------------------------------------------------------------------------------------------
# Errors (docs/plant-link.md "Validation")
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


class BadText(MalformedMessage):
    """A ``char`` field (SIM ``name``) that is not 1..N visible ASCII characters, NUL-padded."""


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


@dataclass(frozen=True, slots=True)
class SimValue:
    """One SIM setting: ``name`` (ASCII, <= 16 characters, e.g. ``SIM_WIND_SPD``) and its value in
    the setting's unit (``autopilot.plant_link.sim_settings``; integer settings as whole
    numbers)."""

    name: str
    value: float


@dataclass(frozen=True, slots=True)
class SimMessage:
    """A decoded SIM message: ``epoch`` is the sender's (the autopilot's) session id."""

    epoch: int
    instance: int
    setting: SimValue


# ------------------------------------------------------------------------------------------------
# Field tables
# ------------------------------------------------------------------------------------------------

WIRE_TYPES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i64": "q", "f32": "f", "f64": "d", "bytes": "s",
              "char": "s"}
"""Wire type (as written on the page) -> ``struct`` code; all little-endian, no padding.
``char`` with count N is an ASCII text of at most N characters, NUL-padded (module docstring)."""

TEXT_TYPES = frozenset({"bytes", "char"})
"""Wire types ``struct`` packs as one byte string (one item whatever the count)."""

FLOAT_TYPES = frozenset({"f32", "f64"})
ROLES = frozenset({"value", "arg", "reserved", "presence", "bits"})


@dataclass(frozen=True)
class Field:
    """One row of a message's byte table.

    Args:
        name: the field name on the page; dotted for a field of a group (``imu.t_us``).
        type: wire type, one of :data:`WIRE_TYPES` (``bytes`` with ``count`` is one byte string,
            ``char`` with ``count`` one NUL-padded ASCII text, decoded as ``str``).
        count: number of elements (3 for a vector of 3 f64).
        unit: unit and frame (documentation; checked against nothing).
        doc: meaning, short.
        role: see the module docstring.
        bits: role ``bits``: ((root attribute, bit), ...).
        mask: role ``arg``: the defined bits; the encoder rejects others, the decoder drops them.
        enum: an :class:`enum.IntEnum` the value must belong to (decoding rejects other values).
        default: role ``arg``: the encoder keyword's default (``None``: required).
    """

    name: str
    type: str
    count: int = 1
    unit: str = ""
    doc: str = ""
    role: str = "value"
    bits: tuple[tuple[str, int], ...] = ()
    mask: int | None = None
    enum: type | None = None
    default: object = None

    def __post_init__(self) -> None:
        if self.type not in WIRE_TYPES:
            raise ValueError(f"field {self.name}: unknown wire type {self.type!r}")
        if self.role not in ROLES:
            raise ValueError(f"field {self.name}: unknown role {self.role!r}")
        if self.count < 1:
            raise ValueError(f"field {self.name}: count must be >= 1")

    @property
    def code(self) -> str:
        """The field's ``struct`` code (``3d`` for 3 x f64, ``4s`` for 4 bytes)."""
        c = WIRE_TYPES[self.type]
        return f"{self.count}{c}" if self.count > 1 else c

    @property
    def items(self) -> int:
        """How many items ``struct`` unpacks for this field (a byte string is one)."""
        return 1 if self.type in TEXT_TYPES else self.count

    @property
    def size(self) -> int:
        """Size on the wire, bytes."""
        return struct.calcsize("<" + self.code)

    @property
    def is_float(self) -> bool:
        return self.type in FLOAT_TYPES

    @property
    def is_text(self) -> bool:
        """A ``char`` field (an ASCII ``str`` attribute)."""
        return self.type == "char"

    @property
    def is_vector(self) -> bool:
        """A field of ``count`` numbers (an array attribute); byte strings and texts are not."""
        return self.count > 1 and self.type not in TEXT_TYPES

    @property
    def group(self) -> str | None:
        """The group (sub-object of the root) this field belongs to, or None."""
        return self.name.split(".", 1)[0] if "." in self.name else None

    @property
    def attr(self) -> str:
        """The attribute name of the field in its object (the last name component)."""
        return self.name.rsplit(".", 1)[-1]


@dataclass(frozen=True)
class Group:
    """A sub-object of a message's root object (SENSORS ``imu``, ``position``, ...).

    ``bit`` non-zero makes the group optional: present (attribute not None) iff the bit is set
    in the message's ``presence`` field.
    """

    name: str
    cls: type
    bit: int = 0


HEADER_FIELDS: tuple[Field, ...] = (
    Field("magic", "bytes", 4, doc="ASCII QPLK"),
    Field("version", "u8", doc="protocol version"),
    Field("msg_type", "u8", doc="1 SENSORS, 2 COMMAND, 3 TRUTH, 4 CLOCK, 5 SIM"),
    Field("instance", "u16", doc="vehicle instance (= <I> of the key)"),
    Field("size", "u16", unit="bytes", doc="total message size, header included"),
    Field("reserved", "u16", role="reserved"),
    Field("epoch", "u32", doc="the sender's session id (non-zero)"),
)
"""The 16-byte header every message starts with (its fields are filled by the codec)."""

HEADER = struct.Struct("<" + "".join(f.code for f in HEADER_FIELDS))
HEADER_ITEMS = {f.name: i for i, f in enumerate(HEADER_FIELDS)}
"""Index of each header field in the tuple ``struct`` unpacks (a message's body items follow)."""


@dataclass(frozen=True)
class Layout:
    """One message type: its byte table and the Python classes it is decoded into.

    Args:
        name: the message's key name (``sensors``); also :data:`MESSAGE_NAMES`.
        label: how error messages name it (``sensor frame``).
        msg_type: header ``msg_type``.
        cls: the decoded message class; built as ``cls(epoch, instance, <arg fields>, <root>=...)``.
        root: the attribute of ``cls`` (and the encoder's first argument) holding the root object.
        root_cls: the root object's class.
        fields: the body's byte table, in wire order.
        groups: the root's sub-objects that fields reach with dotted names.

    Derived: ``body`` (body ``struct.Struct``), ``struct`` (header + body), ``size`` (bytes),
    ``offsets`` (field name -> byte offset from the start of the message), ``index`` (field
    name -> index of its first item in ``struct.unpack`` of the whole message).
    """

    name: str
    label: str
    msg_type: int
    cls: type
    root: str
    root_cls: type
    fields: tuple[Field, ...]
    groups: tuple[Group, ...] = ()
    body: struct.Struct = field(init=False, repr=False, compare=False)
    struct: struct.Struct = field(init=False, repr=False, compare=False)
    size: int = field(init=False, compare=False)
    offsets: dict = field(init=False, repr=False, compare=False)
    index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        body = struct.Struct("<" + "".join(f.code for f in self.fields))
        whole = struct.Struct(HEADER.format + body.format[1:])
        offsets, index = {}, {}
        off, item = HEADER.size, len(HEADER_FIELDS)
        for f in self.fields:
            if f.name in offsets:
                raise ValueError(f"{self.name}: field {f.name} twice")
            offsets[f.name], index[f.name] = off, item
            off += f.size
            item += f.items
        if off != whole.size:  # "<" has no padding: the field sizes must add up
            raise ValueError(f"{self.name}: fields add up to {off} bytes, struct {whole.size}")
        object.__setattr__(self, "body", body)
        object.__setattr__(self, "struct", whole)
        object.__setattr__(self, "size", whole.size)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "index", index)
        self._check()

    def _check(self) -> None:
        """Table consistency, at import: every decoded class field is fed, groups contiguous."""
        groups = {g.name: g for g in self.groups}
        seen_groups: list[str] = []
        for f in self.fields:
            g = f.group
            if g is not None:
                if g not in groups:
                    raise ValueError(f"{self.name}: field {f.name} of unknown group {g}")
                if seen_groups and seen_groups[-1] != g and g in seen_groups:
                    raise ValueError(f"{self.name}: the fields of group {g} must be contiguous")
                if not seen_groups or seen_groups[-1] != g:
                    seen_groups.append(g)
            if f.role in ("arg", "presence", "bits", "reserved") and g is not None:
                raise ValueError(f"{self.name}: {f.role} field {f.name} cannot belong to a group")
            if f.is_float and f.role != "value" and f.role != "arg":
                raise ValueError(f"{self.name}: float field {f.name} must be a value")
            if f.is_text and f.role != "value":
                raise ValueError(f"{self.name}: char field {f.name} must be a value")
        if any(g.bit for g in self.groups) != any(f.role == "presence" for f in self.fields):
            raise ValueError(f"{self.name}: optional groups need exactly one presence field and vice versa")
        fed_root = {f.attr for f in self.fields if f.role == "value" and f.group is None}
        fed_root |= {a for f in self.fields if f.role == "bits" for a, _ in f.bits} | set(groups)
        _require_fed(self.root_cls, fed_root, self.name)
        for g in self.groups:
            _require_fed(g.cls, {f.attr for f in self.fields if f.group == g.name}, f"{self.name}.{g.name}")
        _require_fed(self.cls, {"epoch", "instance", self.root} | {f.name for f in self.fields if f.role == "arg"},
                     self.name)

    @property
    def floats(self) -> tuple[Field, ...]:
        """The float fields, in wire order (all of them are checked finite)."""
        return tuple(f for f in self.fields if f.is_float)

    @property
    def presence(self) -> Field | None:
        return next((f for f in self.fields if f.role == "presence"), None)


def _require_fed(cls: type, fed: set, where: str) -> None:
    names = {f.name for f in dataclass_fields(cls)}
    unknown = fed - names
    if unknown:
        raise ValueError(f"{where}: {cls.__name__} has no attribute(s) {sorted(unknown)}")
    missing = [f.name for f in dataclass_fields(cls)
               if f.name not in fed and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise ValueError(f"{where}: nothing on the wire feeds {cls.__name__}.{missing}")


SENSORS_LAYOUT = Layout(
    "sensors", "sensor frame", MSG_SENSORS, SensorMessage, "frame", SensorFrame,
    groups=(Group("imu", ImuSample), Group("position", PositionSample, HAS_POSITION),
            Group("heading", HeadingSample, HAS_HEADING), Group("baro", BaroSample, HAS_BARO)),
    fields=(
        Field("frame", "u64", doc="frame counter: 0 at plant start/reset, +1 per frame"),
        Field("t_us", "i64", unit="us", doc="simulated time at the end of the frame"),
        Field("present", "u32", role="presence", doc="bit0 position, bit1 heading, bit2 baro"),
        Field("reserved", "u32", role="reserved"),
        Field("imu.t_us", "i64", unit="us", doc="IMU sample time (= t_us)"),
        Field("imu.gyro_rad_s", "f64", 3, unit="rad/s, body FLU", doc="body rates (p, q, r)"),
        Field("imu.accel_m_s2", "f64", 3, unit="m/s^2, body FLU", doc="specific force (at rest (0, 0, +g))"),
        Field("position.t_us", "i64", unit="us", doc="time the fix was measured"),
        Field("position.pos_m", "f64", 3, unit="m, world ENU", doc="centre of mass position"),
        Field("heading.t_us", "i64", unit="us", doc="time of measurement"),
        Field("heading.psi_rad", "f64", unit="rad", doc="yaw psi (ZYX, 0 = east), (-pi, pi]"),
        Field("baro.t_us", "i64", unit="us", doc="time of measurement"),
        Field("baro.alt_m", "f64", unit="m, z up", doc="altitude above the start ground level"),
    ),
)

COMMAND_LAYOUT = Layout(
    "command", "rotor command", MSG_COMMAND, CommandMessage, "command", RotorCommand,
    fields=(
        Field("plant_epoch", "u32", role="arg", doc="epoch of the SENSORS message answered"),
        Field("flags", "u32", role="arg", mask=COMMAND_FLAGS, default=0, doc="bit0 HELLO, bit1 RESET"),
        Field("frame", "u64", doc="frame of the SENSORS message answered"),
        Field("t_us", "i64", unit="us", doc="t_us of the SENSORS message answered (echo)"),
        Field("omega_rad_s", "f64", 4, unit="rad/s", doc="rotor speed commands Omega_1..4"),
    ),
)

TRUTH_LAYOUT = Layout(
    "truth", "truth", MSG_TRUTH, TruthMessage, "truth", TruthState,
    fields=(
        Field("frame", "u64", role="arg", doc="the frame this state belongs to"),
        Field("t_us", "i64", unit="us", doc="= the SENSORS t_us of that frame"),
        Field("flags", "u32", role="bits", bits=(("on_ground", TRUTH_ON_GROUND),), doc="bit0 on_ground"),
        Field("reserved", "u32", role="reserved"),
        Field("pos_m", "f64", 3, unit="m, world ENU"),
        Field("vel_m_s", "f64", 3, unit="m/s, world ENU"),
        Field("quat_wxyz", "f64", 4, doc="body to world, unit"),
        Field("euler_rad", "f64", 3, unit="rad", doc="(phi, theta, psi), ZYX"),
        Field("body_rates_rad_s", "f64", 3, unit="rad/s, body FLU", doc="(p, q, r)"),
        Field("euler_rates_rad_s", "f64", 3, unit="rad/s", doc="d/dt (phi, theta, psi)"),
        Field("omega_rad_s", "f64", 4, unit="rad/s", doc="actual rotor speeds (after motor lag)"),
        Field("wind_m_s", "f64", 3, unit="m/s, world ENU", doc="air velocity at the vehicle"),
        Field("aero_force_n", "f64", 3, unit="N, world ENU", doc="total aerodynamic force"),
    ),
)

CLOCK_LAYOUT = Layout(
    "clock", "clock", MSG_CLOCK, ClockMessage, "status", ClockStatus,
    fields=(
        Field("frame", "u64", doc="current frame (the last one published)"),
        Field("t_us", "i64", unit="us", doc="its simulated time"),
        Field("frame_period_us", "u32", unit="us", doc="us per frame"),
        Field("mode", "u8", enum=Mode, doc="0 lockstep, 1 free-running"),
        Field("state", "u8", enum=PlantState, doc="0 starting, 1 running, 2 stopping"),
        Field("reserved", "u16", role="reserved"),
        Field("speedup", "f64", doc="requested speed-up, simulated / wall time (0 = unpaced lockstep)"),
        Field("peer_epoch", "u32", doc="epoch of the autopilot whose commands were last accepted"),
        Field("achieved_speedup", "f32", doc="simulated / wall time over the last 1 s clock interval"),
        Field("commands_accepted", "u64"),
        Field("commands_ignored", "u64", doc="duplicate + stale + future + wrong epoch"),
        Field("malformed", "u64"),
        Field("resends", "u64"),
        Field("motor_cuts", "u64"),
        Field("restarts", "u64"),
        Field("plant_rejected_commands", "u64"),
    ),
)

SIM_NAME_BYTES = 16
"""Size of SIM ``name`` (the MAVLink param_id length: SIM_ parameters are named alike)."""

SIM_LAYOUT = Layout(
    "sim", "sim setting", MSG_SIM, SimMessage, "setting", SimValue,
    fields=(
        Field("name", "char", SIM_NAME_BYTES, doc="setting name, ASCII, NUL-padded (e.g. SIM_WIND_SPD)"),
        Field("value", "f64", unit="the setting's unit", doc="new value (integer settings: a whole number)"),
    ),
)

LAYOUTS: dict[int, Layout] = {lay.msg_type: lay for lay in (SENSORS_LAYOUT, COMMAND_LAYOUT, TRUTH_LAYOUT, CLOCK_LAYOUT,
                                                            SIM_LAYOUT)}
"""Every message type's layout, by header ``msg_type``."""

SENSORS_BODY = SENSORS_LAYOUT.body
COMMAND_BODY = COMMAND_LAYOUT.body
TRUTH_BODY = TRUTH_LAYOUT.body
CLOCK_BODY = CLOCK_LAYOUT.body
SIM_BODY = SIM_LAYOUT.body

SIZES = {t: lay.size for t, lay in LAYOUTS.items()}
"""Total size in bytes of each message type (header included)."""

# ------------------------------------------------------------------------------------------------
# Keys and epochs
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkKeys:
    sensors: str
    command: str
    truth: str
    clock: str
    sim: str
    #: the plant's zenoh liveliness token (no samples: declared while the plant process lives,
    #: gone when its session ends; ``docs/plant-link.md`` "Plant liveliness")
    alive: str
    #: the autopilot's controller plan (``autopilot.control.plan_codec``; not part of the
    #: lockstep exchange: for tools on the zenoh side)
    plan: str


def link_keys(prefix: str = "quad", instance: int = 0) -> LinkKeys:
    """Key names of one vehicle instance: ``<prefix>/<instance>/sensors|command|truth|clock|sim``,
    the plant's liveliness token ``<prefix>/<instance>/alive`` and the autopilot's controller
    plan ``<prefix>/<instance>/plan``."""
    base = f"{prefix}/{int(instance)}"
    return LinkKeys(f"{base}/sensors", f"{base}/command", f"{base}/truth", f"{base}/clock", f"{base}/sim",
                    f"{base}/alive", f"{base}/plan")


def new_epoch() -> int:
    """A random non-zero 32-bit session id (identity only, not a simulation random source)."""
    while True:
        e = secrets.randbits(32)
        if e:
            return e
