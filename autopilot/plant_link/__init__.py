"""The plant link: the autopilot's hardware interface to a (simulated) vehicle, over eclipse-zenoh.

``docs/plant-link.md`` is the normative specification (byte tables, units, frames, lockstep and
free-running semantics, the version policy); this package implements it, and where the two
disagree the code is wrong. ``tests/unit/test_plant_link_schema.py`` checks the field tables
against the page's byte tables; ``tests/conformance/plant.py`` is an independent plant written
from the page alone that the real autopilot flies.

- :mod:`~autopilot.plant_link.schema`: constants, message types, the field table of every
  message (each layout described once), key names, epochs;
- :mod:`~autopilot.plant_link.codec`: encoders and decoders generated from those tables
  (validation "never half-decoded"); :mod:`~autopilot.plant_link.codegen` writes their source,
  :mod:`~autopilot.plant_link.validation` holds the checks they call;
- :mod:`~autopilot.plant_link.transport`: zenoh configurations and :class:`PlantLinkClient`;
- :mod:`~autopilot.plant_link.sim_settings`: the SIM settings (run-time failures and weather,
  ``docs/failures.md``): names, units, ranges, scenario starting values, validation.

Every name is re-exported here (``from autopilot import plant_link as pl``; ``pl.encode_truth``).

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
``<prefix>/<I>/sim``       -> plant   :data:`MSG_SIM` (one SIM setting, on change)
=========================  =========  ==========================================

Every message is ``HEADER`` (16 bytes) followed by a fixed-size body; all fields little-endian,
floats IEEE-754, times integer microseconds of simulated time. A decoder checks magic, version,
message type, total size, (optionally) the instance, that every float is finite and that enum
fields hold defined values, before it builds anything: a message is either decoded completely
or rejected with a subclass of :class:`MalformedMessage` (never half-decoded).

The header's ``epoch`` is the sender's session id: a random non-zero 32-bit number drawn when
the sending process (or plant reset) starts. A change of the plant epoch in sensor frames tells
the autopilot the plant restarted (frame counter back at 0); a command carries the plant epoch
it answers, so commands from before a plant restart are recognised as stale.
"""

from __future__ import annotations

from autopilot.plant_link.codec import (
    decode,
    decode_clock,
    decode_rotor_command,
    decode_sensor_frame,
    decode_sim,
    decode_truth,
    encode_clock,
    encode_rotor_command,
    encode_sensor_frame,
    encode_sim,
    encode_sim_setting,
    encode_truth,
    encode_truth_values,
    peek_header,
    truth_frame,
)
from autopilot.plant_link.schema import (
    CLOCK_BODY,
    CLOCK_LAYOUT,
    COMMAND_BODY,
    COMMAND_FLAGS,
    COMMAND_LAYOUT,
    FLAG_HELLO,
    FLAG_RESET,
    HAS_BARO,
    HAS_HEADING,
    HAS_POSITION,
    HEADER,
    HEADER_FIELDS,
    LAYOUTS,
    MAGIC,
    MESSAGE_NAMES,
    MSG_CLOCK,
    MSG_COMMAND,
    MSG_SENSORS,
    MSG_SIM,
    MSG_TRUTH,
    SENSORS_BODY,
    SENSORS_LAYOUT,
    SIM_BODY,
    SIM_LAYOUT,
    SIM_NAME_BYTES,
    SIZES,
    TRUTH_BODY,
    TRUTH_LAYOUT,
    TRUTH_ON_GROUND,
    VERSION,
    BadMagic,
    BadText,
    ClockMessage,
    ClockStatus,
    CommandMessage,
    Field,
    Group,
    Header,
    Layout,
    LinkKeys,
    MalformedMessage,
    Mode,
    NonFiniteValue,
    PlantState,
    SensorMessage,
    SimMessage,
    SimValue,
    TruthMessage,
    UnsupportedVersion,
    WrongInstance,
    WrongMessageType,
    WrongSize,
    link_keys,
    new_epoch,
)
from autopilot.plant_link.sim_settings import (
    SIM_BY_NAME,
    SIM_NAME_MAX,
    SIM_NAMES,
    SIM_SETTINGS,
    SimSetting,
    scenario_values,
    validate,
)
from autopilot.plant_link.transport import (
    PlantLinkClient,
    _zenoh_config_dict,  # noqa: F401  (tests inspect the configuration as a dict)
    autopilot_zenoh_config,
    plant_endpoint,
    plant_zenoh_config,
)

__all__ = [
    "BadMagic", "CLOCK_BODY", "CLOCK_LAYOUT", "COMMAND_BODY", "COMMAND_FLAGS", "COMMAND_LAYOUT", "ClockMessage",
    "ClockStatus", "CommandMessage", "FLAG_HELLO", "FLAG_RESET", "Field", "Group", "HAS_BARO", "HAS_HEADING",
    "HAS_POSITION", "HEADER", "HEADER_FIELDS", "Header", "LAYOUTS", "Layout", "LinkKeys", "MAGIC",
    "MESSAGE_NAMES", "MSG_CLOCK", "MSG_COMMAND", "MSG_SENSORS", "MSG_TRUTH", "MalformedMessage", "Mode",
    "NonFiniteValue", "PlantLinkClient", "PlantState", "SENSORS_BODY", "SENSORS_LAYOUT", "SIZES",
    "SensorMessage", "TRUTH_BODY", "TRUTH_LAYOUT", "TRUTH_ON_GROUND", "TruthMessage", "UnsupportedVersion",
    "VERSION", "WrongInstance", "WrongMessageType", "WrongSize", "autopilot_zenoh_config", "decode",
    "decode_clock", "decode_rotor_command", "decode_sensor_frame", "decode_truth", "encode_clock",
    "encode_rotor_command", "encode_sensor_frame", "encode_truth", "encode_truth_values", "link_keys",
    "new_epoch", "peek_header", "plant_endpoint", "plant_zenoh_config", "truth_frame",
    "BadText", "MSG_SIM", "SIM_BODY", "SIM_LAYOUT", "SIM_NAME_BYTES", "SimMessage", "SimValue", "decode_sim",
    "encode_sim", "encode_sim_setting", "SIM_BY_NAME", "SIM_NAMES", "SIM_NAME_MAX", "SIM_SETTINGS", "SimSetting",
    "scenario_values", "validate",
]
