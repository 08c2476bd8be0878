"""COMMAND_LONG / COMMAND_INT dispatcher: every command gets exactly one final COMMAND_ACK.

Commands are normalised into :class:`Command` (COMMAND_INT's lat/lon e7 become degrees) and
dispatched to a :class:`CommandTarget` (the vehicle glue in ``autopilot.mavlink.server``), which
returns an :class:`Outcome`.

Retransmissions (mavlink.io command protocol): a COMMAND_LONG resend carries a higher
``confirmation``. A command with confirmation > 0 that repeats the last command from the same
source (system, component, command id, same parameters) within ``DEDUPE_WINDOW_S`` is **not**
executed again: the cached ACK is re-sent. COMMAND_INT has no confirmation field: an identical
COMMAND_INT from the same source within ``INT_DEDUPE_WINDOW_S`` is treated as a resend.
A COMMAND_LONG with confirmation 0 is always a new command.

Long-running commands (MAV_CMD_PREFLIGHT_CALIBRATION: estimator re-alignment) answer
MAV_RESULT_IN_PROGRESS with a progress percentage about every ``PROGRESS_PERIOD_S`` and then the
final result; the same command arriving while it runs gets TEMPORARILY_REJECTED. Takeoff, land
and RTL are acknowledged at once (ACCEPTED), like PX4 and ArduPilot, because pymavlink scripts
and MAVSDK wait for that.

This module is the command protocol only (normalising, acknowledging, retransmissions,
long-running commands); what a command does is the target's. MAV_CMD_INJECT_FAILURE's policy is
:class:`~autopilot.mavlink.failure_injection.FailureInjector`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

DEDUPE_WINDOW_S = 5.0
INT_DEDUPE_WINDOW_S = 1.0
PROGRESS_PERIOD_S = 0.5

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
CANCELLED = 6  # MAV_RESULT_CANCELLED

GLOBAL_INT_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})


@dataclass(frozen=True, slots=True)
class Command:
    """A command, whichever message carried it.

    ``x``, ``y``, ``z`` are param5..7: for COMMAND_INT in a global frame x, y are latitude and
    longitude in degrees (converted from deg * 1e7); a COMMAND_INT x = y = 0 means "not set"
    and is NaN here. ``mav_frame`` (COMMAND_INT's ``frame``) is MAV_FRAME_GLOBAL for
    COMMAND_LONG (MAVLink's convention: altitude AMSL unless the command says otherwise).
    """

    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mav_frame: int
    is_int: bool
    confirmation: int
    link_id: int
    source: tuple[int, int]

    @property
    def params(self) -> tuple[float, ...]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)

    @classmethod
    def from_message(cls, msg: Any, link_id: int) -> "Command":
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        if msg.get_type() == "COMMAND_INT":
            mav_frame = int(msg.frame)
            if mav_frame in GLOBAL_INT_FRAMES:
                if msg.x == 0 and msg.y == 0:
                    x = y = math.nan
                else:
                    x, y = msg.x / 1e7, msg.y / 1e7
            else:
                x, y = float(msg.x), float(msg.y)
            return cls(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3),
                       float(msg.param4), x, y, float(msg.z), mav_frame, True, 0, link_id, src)
        return cls(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3),
                   float(msg.param4), float(msg.param5), float(msg.param6), float(msg.param7),
                   mavlink.MAV_FRAME_GLOBAL, False, int(msg.confirmation), link_id, src)


class LongRunning(Protocol):
    """A command still executing: ``poll(now_s)`` -> (done, final result, progress 0..100)."""

    def poll(self, now_s: float) -> tuple[bool, int, int]: ...


@dataclass(frozen=True)
class Outcome:
    result: int
    text: str = ""  # STATUSTEXT to send (e.g. the failed arming check)
    severity: int = mavlink.MAV_SEVERITY_INFO
    result_param2: int = 0
    running: LongRunning | None = None  # set with result IN_PROGRESS


class CommandTarget(Protocol):
    """What the dispatcher needs from the vehicle (implemented by the server glue)."""

    def execute(self, cmd: Command, now_s: float) -> Outcome: ...


@dataclass
class _Cached:
    key: tuple[Any, ...]
    outcome_result: int
    result_param2: int
    when_s: float


@dataclass
class _Running:
    cmd: Command
    running: LongRunning
    last_progress_s: float
    progress: int = 0


@dataclass
class DispatcherStats:
    executed: int = 0
    deduplicated: int = 0
    busy_rejected: int = 0
    errors: int = 0
    by_result: dict[int, int] = field(default_factory=dict)


class CommandDispatcher:
    """Decodes, de-duplicates and acknowledges commands; the target executes them."""

    MESSAGE_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT"})

    def __init__(self, target: CommandTarget, send: Callable[[Any, int | None], None],
                 system_id: int = 1, component_id: int = 1,
                 statustext: Callable[[int, str], None] = lambda sev, text: None) -> None:
        self.target = target
        self._send = send
        self.statustext = statustext
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._last: dict[tuple[int, int, int], _Cached] = {}
        self._running: dict[int, _Running] = {}  # command id -> running
        self.stats = DispatcherStats()

    def _ack(self, cmd: Command, result: int, progress: int = 0, result_param2: int = 0) -> None:
        self.stats.by_result[result] = self.stats.by_result.get(result, 0) + 1
        self._send(self.mav.command_ack_encode(cmd.command, result, progress, result_param2,
                                               cmd.source[0], cmd.source[1]), cmd.link_id)

    def handle(self, msg: Any, link_id: int, now_s: float) -> bool:
        if msg.get_type() not in self.MESSAGE_TYPES:
            return False
        cmd = Command.from_message(msg, link_id)
        self.dispatch(cmd, now_s)
        return True

    def dispatch(self, cmd: Command, now_s: float) -> None:
        ckey = (cmd.source[0], cmd.source[1], cmd.command)
        key = (cmd.is_int, cmd.mav_frame, tuple(round(p, 6) if math.isfinite(p) else str(p) for p in cmd.params))
        cached = self._last.get(ckey)
        window = INT_DEDUPE_WINDOW_S if cmd.is_int else DEDUPE_WINDOW_S
        is_resend = cmd.is_int or cmd.confirmation > 0
        if is_resend and cached is not None and cached.key == key and now_s - cached.when_s <= window:
            self.stats.deduplicated += 1
            running = self._running.get(cmd.command)
            if running is not None and running.cmd.source == cmd.source:
                self._ack(cmd, IN_PROGRESS, running.progress)
            else:
                self._ack(cmd, cached.outcome_result, 0, cached.result_param2)
            return
        if cmd.command in self._running:
            self.stats.busy_rejected += 1
            self._ack(cmd, TEMPORARILY_REJECTED)
            return
        try:
            outcome = self.target.execute(cmd, now_s)
        except Exception as exc:  # the MAVLink boundary: a handler bug fails the command (ACK FAILED,
            # STATUSTEXT, stats.errors) instead of killing the link and the autopilot
            self.stats.errors += 1
            outcome = Outcome(FAILED, f"command {cmd.command} failed: {exc}"[:150], mavlink.MAV_SEVERITY_ERROR)
        self.stats.executed += 1
        if outcome.text:
            self.statustext(outcome.severity, outcome.text)
        self._last[ckey] = _Cached(key, outcome.result, outcome.result_param2, now_s)
        if outcome.result == IN_PROGRESS and outcome.running is not None:
            self._running[cmd.command] = _Running(cmd, outcome.running, now_s)
            self._ack(cmd, IN_PROGRESS, 0)
            return
        self._ack(cmd, outcome.result, 0, outcome.result_param2)

    def tick(self, now_s: float) -> None:
        """Progress reports and final ACKs of long-running commands."""
        for cid, run in list(self._running.items()):
            try:
                done, result, progress = run.running.poll(now_s)
            except Exception as exc:  # as in dispatch: the command fails, reported, the link lives
                self.stats.errors += 1
                self.statustext(mavlink.MAV_SEVERITY_ERROR, f"command {run.cmd.command} failed: {exc}"[:150])
                done, result, progress = True, FAILED, 0
            run.progress = int(max(0, min(100, progress)))
            if done:
                del self._running[cid]
                ckey = (run.cmd.source[0], run.cmd.source[1], run.cmd.command)
                if ckey in self._last:
                    self._last[ckey].outcome_result = result
                self._ack(run.cmd, result)
            elif now_s - run.last_progress_s >= PROGRESS_PERIOD_S:
                run.last_progress_s = now_s
                self._ack(run.cmd, IN_PROGRESS, run.progress)
