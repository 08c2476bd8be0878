"""The command dispatch table of the MAVLink server (``COMMAND_HANDLERS``, ``command_handlers.py``): every
MAV_CMD ``docs/mavlink.md`` lists as supported has a handler and every handler is documented;
a command without one is answered UNSUPPORTED, through the whole command path (COMMAND_ACK)."""

from __future__ import annotations

import os
import re
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from param_rig import Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.commands import Command
from autopilot.mavlink.server import MavlinkServer

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _documented_commands() -> set[int]:
    """The MAV_CMD ids named in the "Supported:" sentence of docs/mavlink.md's Commands section."""
    text = (DOCS / "mavlink.md").read_text()
    section = text[text.index("## Commands"):]
    supported = section[section.index("Supported:"):section.index("GUIDED targets")]
    names = set(re.findall(r"\b[A-Z][A-Z0-9_]+[A-Z0-9]\b", supported))
    return {getattr(mavlink, "MAV_CMD_" + n) for n in names if hasattr(mavlink, "MAV_CMD_" + n)}


def test_every_documented_command_has_a_handler_and_every_handler_is_documented() -> None:
    table = set(MavlinkServer.COMMAND_HANDLERS)
    documented = _documented_commands()
    names = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_CMD_")}
    assert documented == table, {names.get(n, n) for n in documented ^ table}
    assert len(table) == 19


def test_every_handler_is_a_server_method() -> None:
    for cmd_id, handler in MavlinkServer.COMMAND_HANDLERS.items():
        assert getattr(MavlinkServer, handler.__name__) is handler, cmd_id


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig()


@pytest.mark.parametrize("cmd_id", [mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 31000, 65000])
def test_a_command_without_handler_is_unsupported(rig: Rig, cmd_id: int) -> None:
    assert cmd_id not in MavlinkServer.COMMAND_HANDLERS
    out = rig.proc.server.execute(Command(cmd_id, 0, 0, 0, 0, 0, 0, 0, 0, False, 0, 0, (255, 190)), 0.0)
    assert out.result == mavlink.MAV_RESULT_UNSUPPORTED
    n_sent = len(rig.ep.sent)
    rig.command(cmd_id, 1.0)
    acks = [m for _, m in rig.ep.sent[n_sent:] if m.get_type() == "COMMAND_ACK" and m.command == cmd_id]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_UNSUPPORTED]
