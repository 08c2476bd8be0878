"""What each MAV_CMD does to the vehicle: the command handlers of the MAVLink server, one method
per command, and their table (:attr:`CommandHandlers.COMMAND_HANDLERS`, MAV_CMD id -> handler).

The command protocol around them (normalising COMMAND_LONG / COMMAND_INT, one COMMAND_ACK per
command, retransmissions, long-running commands) is :mod:`autopilot.mavlink.commands`; it calls
:meth:`CommandHandlers.execute`. A command without a handler is answered UNSUPPORTED. The list
of supported commands in ``docs/mavlink.md`` ("Commands") is checked against the table by
``tests/unit/test_command_table.py``.

:class:`CommandHandlers` is a part of :class:`~autopilot.mavlink.server.MavlinkServer` (its
base class): the handlers act through the server's commander, local frame, mission and stream
protocols and failure injector, and post replies that must follow the ACK with ``_post``.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, Any, Callable, ClassVar

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot import frames  # noqa: E402
from autopilot.mavlink.commands import ACCEPTED, DENIED, FAILED, IN_PROGRESS, UNSUPPORTED, Command, Outcome  # noqa: E402
from autopilot.mavlink.stream_scheduler import MIN_INTERVAL_US  # noqa: E402
from autopilot.modes import FlightMode, decode_do_set_mode  # noqa: E402

if TYPE_CHECKING:
    from autopilot.commander import Commander, Decision
    from autopilot.mavlink.failure_injection import FailureInjector
    from autopilot.mavlink.mission_protocol import MissionProtocol
    from autopilot.mavlink.stream_scheduler import StreamScheduler
    from autopilot.geodesy import HomeGeodesy

#: COMPONENT_ARM_DISARM param2 that forces arming or disarming (ArduPilot and PX4).
FORCE_MAGIC = 21196


def _int(v: float, default: int = -1) -> int:
    """A command parameter as an int; ``default`` for NaN, infinities and absurd sizes."""
    if not math.isfinite(v) or abs(v) > 2**31:
        return default
    return int(v)


class _Calibration:
    """MAV_CMD_PREFLIGHT_CALIBRATION as a long-running command: the estimator re-aligns."""

    def __init__(self, converged: Callable[[], bool], started_s: float, expected_s: float = 2.0,
                 timeout_s: float = 30.0) -> None:
        self.converged = converged
        self.t0 = started_s
        self.expected_s = expected_s
        self.timeout_s = timeout_s

    def poll(self, now_s: float) -> tuple[bool, int, int]:
        dt = now_s - self.t0
        if dt > 0.2 and self.converged():
            return True, ACCEPTED, 100
        if dt > self.timeout_s:
            return True, FAILED, 0
        return False, IN_PROGRESS, int(min(95, 100 * dt / self.expected_s))


class CommandHandlers:
    """The MAV_CMD handlers of :class:`~autopilot.mavlink.server.MavlinkServer` (its base class).

    They use these parts of the server: ``commander``, ``geodesy`` (home geodesy), ``missions``
    (the mission protocol), ``scheduler`` (the stream scheduler), ``mav`` (the encoder),
    ``failures`` (the failure injector), ``on_calibrate``, and its methods ``_post`` (a reply
    sent after the ACK), ``_message_by_id``, ``autopilot_version_msg`` and ``_mc_fields``.
    """

    commander: Commander
    geodesy: HomeGeodesy
    missions: MissionProtocol
    scheduler: StreamScheduler
    mav: Any
    failures: FailureInjector
    on_calibrate: Callable[[], None] | None

    def _decision(self, d: Decision) -> Outcome:
        return Outcome(int(d.result))

    def execute(self, cmd: Command, now_s: float) -> Outcome:
        """Run one command (:class:`~autopilot.mavlink.commands.CommandTarget`): its handler in
        :attr:`COMMAND_HANDLERS`; a command without one is UNSUPPORTED."""
        handler = self.COMMAND_HANDLERS.get(cmd.command)
        if handler is None:
            return Outcome(UNSUPPORTED)
        return handler(self, cmd, now_s)

    def _cmd_component_arm_disarm(self, cmd: Command, now_s: float) -> Outcome:
        c = self.commander
        force = _int(round(cmd.param2) if math.isfinite(cmd.param2) else cmd.param2) == FORCE_MAGIC
        if cmd.param1 == 1.0:
            return self._decision(c.arm(force))
        if cmd.param1 == 0.0:
            return self._decision(c.disarm(force))
        return Outcome(mavlink.MAV_RESULT_DENIED, "ARM_DISARM param1 must be 0 or 1")

    def _cmd_nav_takeoff(self, cmd: Command, now_s: float) -> Outcome:
        c = self.commander
        alt = cmd.z
        if cmd.is_int and cmd.mav_frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt = cmd.z - self.geodesy.home.alt_amsl_m  # COMMAND_INT in an AMSL frame
        return self._decision(c.takeoff(alt))

    def _cmd_nav_land(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.land())

    def _cmd_nav_return_to_launch(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.rtl())

    def _cmd_nav_loiter_unlim(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.set_mode(FlightMode.LOITER))

    def _cmd_mission_start(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.mission_start(max(0, _int(cmd.param1, 0))))

    def _cmd_do_set_mode(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.set_mode(decode_do_set_mode(cmd.param1, cmd.param2, cmd.param3)))

    def _cmd_do_pause_continue(self, cmd: Command, now_s: float) -> Outcome:
        return self._decision(self.commander.set_mode(FlightMode.AUTO if cmd.param1 == 1.0 else FlightMode.LOITER))

    def _cmd_do_change_speed(self, cmd: Command, now_s: float) -> Outcome:
        c = self.commander
        kind = {0: "cruise", 1: "cruise", 2: "climb", 3: "descent"}.get(_int(cmd.param1))
        if kind is None:
            return Outcome(DENIED, f"DO_CHANGE_SPEED speed type {cmd.param1:g} not supported")
        return self._decision(c.change_speed(kind, cmd.param2))

    def _cmd_do_set_mission_current(self, cmd: Command, now_s: float) -> Outcome:
        seq = _int(cmd.param1)
        if seq < 0:
            return Outcome(DENIED, "DO_SET_MISSION_CURRENT: bad seq")
        if not self.missions.set_current(seq):
            return Outcome(DENIED, f"no mission item {seq}")
        self._post(self.mav.mission_current_encode(*self._mc_fields()), None)
        return Outcome(ACCEPTED)

    def _cmd_do_reposition(self, cmd: Command, now_s: float) -> Outcome:
        c = self.commander
        if not (math.isfinite(cmd.x) and math.isfinite(cmd.y) and abs(cmd.x) <= 90.0 and abs(cmd.y) <= 180.0):
            return Outcome(DENIED, "DO_REPOSITION needs a valid lat/lon")
        rel = cmd.is_int and cmd.mav_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        alt = cmd.z if math.isfinite(cmd.z) else float(c.pos_m[2]) + (0 if rel else self.geodesy.home.alt_amsl_m)
        target = (self.geodesy.global_rel_to_enu(cmd.x, cmd.y, alt) if rel else self.geodesy.global_to_enu(cmd.x, cmd.y, alt))
        if c.mode != FlightMode.GUIDED and c.flying:
            c.set_mode(FlightMode.GUIDED)
        yaw = None if not math.isfinite(cmd.param4) else frames.wrap_pi(math.pi / 2 - math.radians(cmd.param4))
        return self._decision(c.guided_target(target, yaw))

    def _cmd_set_message_interval(self, cmd: Command, now_s: float) -> Outcome:
        mid = _int(cmd.param1)
        ok = math.isfinite(cmd.param2) and self.scheduler.set_interval_us(cmd.link_id, mid, cmd.param2)
        if ok and 0 < cmd.param2 < MIN_INTERVAL_US:
            # capped at MAX_RATE_HZ: accepted, and the interval in effect follows the ACK
            self._post(self.mav.message_interval_encode(mid, self.scheduler.interval_us(cmd.link_id, mid)),
                       cmd.link_id)
        return Outcome(ACCEPTED if ok else UNSUPPORTED)

    def _cmd_get_message_interval(self, cmd: Command, now_s: float) -> Outcome:
        mid = _int(cmd.param1)
        self._post(self.mav.message_interval_encode(mid, self.scheduler.interval_us(cmd.link_id, mid)), cmd.link_id)
        return Outcome(ACCEPTED)

    def _cmd_request_message(self, cmd: Command, now_s: float) -> Outcome:
        m = self._message_by_id(_int(cmd.param1))
        if m is None:
            return Outcome(UNSUPPORTED)
        self._post(m, cmd.link_id)
        return Outcome(ACCEPTED)

    def _cmd_request_autopilot_capabilities(self, cmd: Command, now_s: float) -> Outcome:
        self._post(self.autopilot_version_msg(), cmd.link_id)
        return Outcome(ACCEPTED)

    def _cmd_get_home_position(self, cmd: Command, now_s: float) -> Outcome:
        m = self._message_by_id(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if m is not None:
            self._post(m, cmd.link_id)
        return Outcome(ACCEPTED)

    def _cmd_do_set_home(self, cmd: Command, now_s: float) -> Outcome:
        # home is the origin of the local frame: it moves only by parameter, disarmed
        return Outcome(DENIED, "DO_SET_HOME not supported: set HOME_LAT, HOME_LON, HOME_ALT (disarmed)",
                       mavlink.MAV_SEVERITY_WARNING)

    def _cmd_inject_failure(self, cmd: Command, now_s: float) -> Outcome:
        return self.failures.execute(cmd)

    def _cmd_preflight_calibration(self, cmd: Command, now_s: float) -> Outcome:
        c = self.commander
        if self.on_calibrate is None:
            return Outcome(UNSUPPORTED)
        if c.armed:
            return Outcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Calibration refused: armed")
        self.on_calibrate()
        nav_ok = lambda: c.nav is not None and c.nav.converged and c.nav.healthy  # noqa: E731
        return Outcome(IN_PROGRESS, "Estimator re-alignment started", running=_Calibration(nav_ok, now_s))

    #: MAV_CMD id -> handler: every command the vehicle executes (any other is UNSUPPORTED).
    COMMAND_HANDLERS: ClassVar[dict[int, Callable[["MavlinkServer", Command, float], Outcome]]] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_component_arm_disarm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_nav_takeoff,
        mavlink.MAV_CMD_NAV_LAND: _cmd_nav_land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_nav_return_to_launch,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM: _cmd_nav_loiter_unlim,
        mavlink.MAV_CMD_MISSION_START: _cmd_mission_start,
        mavlink.MAV_CMD_DO_SET_MODE: _cmd_do_set_mode,
        mavlink.MAV_CMD_DO_PAUSE_CONTINUE: _cmd_do_pause_continue,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_do_change_speed,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_do_set_mission_current,
        mavlink.MAV_CMD_DO_REPOSITION: _cmd_do_reposition,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_autopilot_capabilities,
        mavlink.MAV_CMD_GET_HOME_POSITION: _cmd_get_home_position,
        mavlink.MAV_CMD_DO_SET_HOME: _cmd_do_set_home,
        mavlink.MAV_CMD_INJECT_FAILURE: _cmd_inject_failure,
        mavlink.MAV_CMD_PREFLIGHT_CALIBRATION: _cmd_preflight_calibration,
    }
