"""The vehicle's MAVLink server: endpoint + telemetry + mission/parameter/command protocols,
wired to the :class:`~autopilot.commander.Commander`.

The process calls :meth:`MavlinkServer.service` from its control loop (same thread as the
commander, so no locks), with the simulated time, the wall clock and a fresh
:class:`VehicleSnapshot`. One call handles at most ``max_messages`` (``MAX_MESSAGES_PER_SERVICE``)
received messages (a flood cannot stall the loop; the rest waits in the endpoint's bounded
per-link queues, which drop the oldest), runs protocol timers, forwards the commander's events
(STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT) and then sends the telemetry that is due.

Send priority: protocol replies (COMMAND_ACK, MISSION_*, PARAM_VALUE, STATUSTEXT, MESSAGE_INTERVAL,
...) are sent at once, are charged to the link's :class:`~autopilot.mavlink.stream_scheduler.SendBudget`
and are never refused; streams come last in the call and get what the budget leaves (the rest
is skipped and counted per link: :meth:`MavlinkServer.telemetry_dropped`).

Messages handled besides the protocols: HEARTBEAT (GCS tracking), SET_MODE (id 11; ArduCopter
custom_mode), REQUEST_DATA_STREAM, SET_POSITION_TARGET_LOCAL_NED (frames LOCAL_NED and
LOCAL_OFFSET_NED, position targets) and SET_POSITION_TARGET_GLOBAL_INT (GLOBAL_INT,
GLOBAL_RELATIVE_ALT_INT) in GUIDED. Everything else is counted in ``ignored`` and dropped.

Commands (COMMAND_LONG / COMMAND_INT) go through the command protocol
(:class:`~autopilot.mavlink.commands.CommandDispatcher`) to the handlers of
:class:`~autopilot.mavlink.command_handlers.CommandHandlers` (the server's base class: one method
per MAV_CMD, ``COMMAND_HANDLERS``); the server posts their replies after the ACK.
MAV_CMD_INJECT_FAILURE goes to :class:`~autopilot.mavlink.failure_injection.FailureInjector` (its SIM_
settings are set through the parameter protocol, :meth:`ParamProtocol.set_values`; the
MAVLink-signal failure mutes the endpoint's receive side, :meth:`MavlinkEndpoint.mute_rx`).

MAVLink 2 signing (``autopilot/mavlink/signing.py``): the endpoint's ``signing`` checks and
signs the frames; the server handles SETUP_SIGNING (refused while armed, and unsigned while a
key is active; answered by a STATUSTEXT that never contains the key), saves the signing
timestamp periodically and on :meth:`close`, and reports dropped frames (a rate-limited
STATUSTEXT WARNING, also in the process log).
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot import frames  # noqa: E402
from autopilot.commander import Commander, Result  # noqa: E402
from autopilot.mavlink.command_handlers import CommandHandlers  # noqa: E402
from autopilot.mavlink.commands import CommandDispatcher  # noqa: E402
from autopilot.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from autopilot.mavlink.failure_injection import FailureInjector  # noqa: E402
from autopilot.mavlink.mission_protocol import MissionProtocol  # noqa: E402
from autopilot.mavlink.params import ParamProtocol  # noqa: E402
from autopilot.mavlink.signature import SIGNATURE_BLOCK_LEN  # noqa: E402
from autopilot.mavlink.stream_scheduler import (  # noqa: E402
    STREAM_FRAME_BYTES,
    STREAM_MSGS_PER_CALL,
    STREAMABLE,
    SendBudget,
    StreamScheduler,
    WALL_CLOCK_MESSAGES,
    frame_bytes,
)
from autopilot.mavlink.telemetry import TelemetryBuilder, VehicleSnapshot, statustext_messages  # noqa: E402
from autopilot.modes import decode_arducopter, FlightMode  # noqa: E402
from autopilot.geodesy import LocalFrame  # noqa: E402
from autopilot.navigation.mission import MissionStore  # noqa: E402
from autopilot.parameters import ParameterRegistry  # noqa: E402

if TYPE_CHECKING:
    from autopilot.control.plan import ControllerPlan

log = logging.getLogger("autopilot.mavlink")

_SEVERITY_NAMES = {v: k[len("MAV_SEVERITY_"):] for k, v in vars(mavlink).items() if k.startswith("MAV_SEVERITY_")}

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 official (FIRMWARE_VERSION_TYPE_OFFICIAL)
#: Received messages handled per service call (was 200: a flood of commands that each need a
#: reply cost >10 ms of a 4 ms frame). 20 per 4 ms frame is 5,000 messages/s, far above what a
#: ground station sends (a mission upload is one item per round trip).
MAX_MESSAGES_PER_SERVICE = 20
#: Streams never skipped for the send budget (link liveness; 1 Hz on the wall clock).
BUDGET_EXEMPT = frozenset({"HEARTBEAT"})
#: The other wall-clock status messages (SYS_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME,
#: MISSION_CURRENT) are never refused once per ``STATUS_FLOOR_S`` per link (charged, like a
#: reply), at whatever rate they were requested: a 1 Hz message due while fast sim-time streams
#: keep the budget empty was otherwise dropped at every due time, and MAVSDK's health
#: (SYS_STATUS) or a ground station's landed state went stale for a minute at --speedup 10.
STATUS_FLOOR = frozenset(WALL_CLOCK_MESSAGES) - BUDGET_EXEMPT
STATUS_FLOOR_S = 1.0

_POS_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
               | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)


@dataclass
class ServerCounters:
    handled: int = 0
    ignored: int = 0
    position_targets: int = 0
    position_targets_refused: int = 0
    handler_errors: int = 0
    telemetry_dropped: int = 0  # stream messages skipped for a link's send budget (all links)


class MavlinkServer(CommandHandlers):
    """One vehicle's MAVLink surface (see the module docstring).

    Args:
        endpoint: started or not; :meth:`start` starts it.
        commander: the vehicle state machine.
        mission_store: the navigation mission store (shared with the commander).
        registry: parameters. The server subscribes itself (``home``) and ``mission_store``
            (``navigation``, ``home``) to it; other consumers subscribe themselves.
        local_frame: home geodesy (replaced when the home parameters change).
        on_param_changed: ``callback(spec)`` after a PARAM_SET took effect (every subscriber has
            applied it by then).
        on_param_same_value: ``callback(spec, value)`` after an accepted PARAM_SET of the value
            already in force (no subscriber was notified): settings whose every set is an event.
        on_calibrate: starts an estimator re-alignment (None: calibration unsupported).
        wall_clock / unix_clock: injectable clocks (MAVLink timeouts use the wall clock).
    """

    def __init__(self, endpoint: MavlinkEndpoint, commander: Commander, mission_store: MissionStore,
                 registry: ParameterRegistry, local_frame: LocalFrame, *,
                 on_param_changed: Callable[[Any], None] = lambda spec: None,
                 on_param_same_value: Callable[[Any, float], None] = lambda spec, value: None,
                 on_calibrate: Callable[[], None] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.endpoint = endpoint
        self.signing = getattr(endpoint, "signing", None)  # VehicleSigning or None (a fake endpoint)
        self.commander = commander
        self.store = mission_store
        self.registry = registry
        self.frame = local_frame
        self.wall_clock = wall_clock
        self.unix_clock = unix_clock
        self.on_calibrate = on_calibrate
        sysid, compid = endpoint.system_id, endpoint.component_id
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.scheduler = StreamScheduler()
        self.budget = SendBudget()
        self._rr = 0  # rotates the stream order so that budget drops are shared out
        self._wall = wall_clock()
        self.builder = TelemetryBuilder(local_frame, self.mav)
        self.missions = MissionProtocol(
            mission_store, self._send, sysid, compid,
            flying_mission=lambda: commander.mission_flying,
            on_changed=commander.mission_changed,
            on_set_current=lambda seq: commander.set_mission_current(seq),
            statustext=self.statustext,
            mission_current=lambda: self.mav.mission_current_encode(*self._mc_fields()),
        )
        self.params = ParamProtocol(registry, self._send, sysid, compid, flying=lambda: commander.flying,
                                    on_changed=on_param_changed, on_same_value=on_param_same_value,
                                    statustext=self.statustext)
        self.failures = FailureInjector(
            lambda: registry.section("failure"), registry.get, self.params.set_values,
            mute=getattr(endpoint, "mute_rx", None), unmute=getattr(endpoint, "unmute_rx", lambda: None),
            muted=getattr(endpoint, "rx_muted", lambda: False), statustext=self.statustext,
            wall_clock=wall_clock)
        # the server and the mission store it serves own their parameter sections (home,
        # navigation): a change re-homes / re-validates both or is refused
        mission_store.subscribe(registry, mission_flying=lambda: commander.mission_flying,
                                on_plan_changed=commander.mission_changed)
        self.subscribe_parameters(registry)
        self.commands = CommandDispatcher(self, self._send, sysid, compid, statustext=self.statustext)
        self.counters = ServerCounters()
        # cheap rejection in the I/O thread: only the types some handler takes are queued
        endpoint.accept_types = frozenset(
            {n[4:].upper() for n in dir(type(self)) if n.startswith("_on_")}
            | MissionProtocol.MESSAGE_TYPES | ParamProtocol.MESSAGE_TYPES | CommandDispatcher.MESSAGE_TYPES)
        self._text_id = 0
        self._snapshot: VehicleSnapshot | None = None
        self._snapshot_fn: Callable[[], VehicleSnapshot] | None = None
        self._after_ack: list[tuple[Any, int | None]] = []
        self._known_links: set[int] = set()
        self._status_sent: dict[tuple[int, str], float] = {}  # (link, status message) -> wall s
        self._last_refusal_wall = -math.inf
        self._last_error_wall = -math.inf
        self._rx_signed = False  # the message being handled arrived with a good signature

    # ---- home ---------------------------------------------------------------------------
    def set_local_frame(self, frame: LocalFrame) -> None:
        """Re-home the MAVLink boundary: global position targets and commands are converted, and
        GLOBAL_POSITION_INT, HOME_POSITION, SIM_STATE etc. are reported, around ``frame`` from now
        on (the telemetry builder shares it). HOME_POSITION is sent at once on every link, as
        ArduPilot does when home changes, so ground stations move their home marker."""
        self.frame = frame
        self.builder.frame = frame
        snapshot = self.current_snapshot()
        if snapshot is not None:
            msg = self.builder.build("HOME_POSITION", snapshot, self.unix_clock())
            if msg is not None:
                self._send(msg, None)

    def check_home(self, home: Any) -> str | None:
        """None if the ``home`` section (lat_deg, lon_deg, alt_m) may be applied now, else why not:
        home is the origin of the local frame the vehicle flies in, so it never moves while armed."""
        if self.commander.armed:
            return "home cannot change while armed"
        try:
            LocalFrame.from_config(home)
        except ValueError as exc:
            return str(exc)
        return None

    def subscribe_parameters(self, registry: ParameterRegistry) -> None:
        """Own the ``home`` section: refused while armed (:meth:`check_home`), else re-homed."""
        registry.subscribe("home", lambda home: self.set_local_frame(LocalFrame.from_config(home)),
                           check=self.check_home, owner="MAVLink server")

    # ---- lifecycle ----------------------------------------------------------------------
    def start(self) -> "MavlinkServer":
        if self.endpoint._thread is None:
            self.endpoint.start()
        return self

    def close(self) -> None:
        self.endpoint.close()
        if self.signing is not None:
            self.signing.close()  # the timestamp survives the restart

    # ---- sending ------------------------------------------------------------------------
    def _send(self, msg: Any, link_id: int | None) -> None:
        """A protocol reply or event: sent now, charged to the budget, never refused."""
        n = frame_bytes(msg) + self._signature_bytes()
        if link_id is None:
            for ch in self.endpoint.channels():
                self.budget.charge(ch.link_id, n, self._wall)
        else:
            self.budget.charge(link_id, n, self._wall)
        self.endpoint.send(msg, link_id)

    def _signature_bytes(self) -> int:
        """Bytes a signature adds to every frame sent now (the send budget counts them)."""
        sg = self.signing
        return SIGNATURE_BLOCK_LEN if sg is not None and sg.active else 0

    def telemetry_dropped(self, link_id: int) -> int:
        """Stream messages skipped on ``link_id`` because its send budget was spent."""
        return self.budget.dropped.get(link_id, 0)

    def statustext(self, severity: int, text: str) -> None:
        # the same text in the process log (WARNING and worse as warnings), for post-mortems
        log.log(logging.WARNING if int(severity) <= mavlink.MAV_SEVERITY_WARNING else logging.INFO,
                "STATUSTEXT %s: %s", _SEVERITY_NAMES.get(int(severity), str(severity)), text)
        self._text_id = (self._text_id + 1) & 0xFFFF
        for m in statustext_messages(self.mav, int(severity), text, self._text_id):
            self._send(m, None)

    # ---- the service call -----------------------------------------------------------------
    def service(self, snapshot: VehicleSnapshot | Callable[[], VehicleSnapshot], sim_s: float | None = None,
                wall_s: float | None = None, max_messages: int = MAX_MESSAGES_PER_SERVICE) -> None:
        """Handle received messages, timers, commander events and due telemetry.

        ``snapshot`` may be a zero-argument callable returning the snapshot: it is then built
        only when something needs it (a message arrived or telemetry is due), at most once per
        call and before any received message is handled (the same state an eagerly built
        snapshot would carry). Most control-loop frames need none.
        """
        wall = self.wall_clock() if wall_s is None else wall_s
        self._wall = wall
        if callable(snapshot):
            self._snapshot = None
            self._snapshot_fn = snapshot
        else:
            self._snapshot = snapshot
            self._snapshot_fn = None
        sim = self.current_snapshot().t_us * 1e-6 if sim_s is None else sim_s
        received = self.endpoint.poll(max_messages)
        if received:
            self.current_snapshot()
        for rx in received:
            self._rx_signed = rx.signed
            try:
                self._handle(rx.msg, rx.link_id, wall)
            except Exception as exc:  # nothing a client sends may break the loop
                self.counters.ignored += 1
                self.counters.handler_errors += 1
                if wall - self._last_error_wall > 5.0:
                    self._last_error_wall = wall
                    self.statustext(mavlink.MAV_SEVERITY_ERROR,
                                    f"MAVLink {rx.msg.get_type()} handler error: {type(exc).__name__}")
        self.missions.tick(wall)
        self.commands.tick(wall)
        self.failures.tick()
        if self.signing is not None:
            text = self.signing.service(wall)
            if text is not None:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, text)
        self.params.service()
        self.forward_events()
        self._send_telemetry(sim, wall)

    def current_snapshot(self) -> VehicleSnapshot | None:
        """The snapshot of the current (or last) service call, built on first use."""
        if self._snapshot is None and self._snapshot_fn is not None:
            self._snapshot = self._snapshot_fn()
            self._snapshot_fn = None
        return self._snapshot

    def forward_events(self) -> None:
        for ev in self.commander.drain_events():
            if ev.kind == "statustext":
                self.statustext(int(ev.severity), ev.text)
            elif ev.kind == "item_reached":
                self._send(self.mav.mission_item_reached_encode(ev.seq & 0xFFFF), None)
            elif ev.kind in ("mission_current", "mission_complete"):
                self._send(self._mission_current_msg(), None)

    def _mission_current_msg(self) -> Any:
        seq, total, state = self.commander.mission_progress()
        in_auto = 1 if self.commander.mode == FlightMode.AUTO else 0
        return self.mav.mission_current_encode(seq, total, int(state), in_auto)

    def _send_telemetry(self, sim: float, wall: float) -> None:
        links = [c.link_id for c in self.endpoint.channels()]
        if len(links) != len(self._known_links) or not self._known_links.issuperset(links):
            gone = self._known_links - set(links)
            for link in gone:
                for key in [k for k in self._status_sent if k[0] == link]:
                    del self._status_sent[key]
                self.scheduler.forget(link)
                self.params.forget(link)
                self.budget.forget(link)
            self._known_links = set(links)
        due = self.scheduler.due(links, sim, wall, max_per_link=STREAM_MSGS_PER_CALL)
        if not due:
            return
        unix = self.unix_clock()
        s = None
        names = list(due)
        if len(names) > 1:  # HEARTBEAT first, the others in a rotating order (fair budget drops)
            self._rr = (self._rr + 1) % len(names)
            names = names[self._rr:] + names[:self._rr]
            if "HEARTBEAT" in due:
                names.remove("HEARTBEAT")
                names.insert(0, "HEARTBEAT")
        budget = self.budget
        sig = self._signature_bytes()
        for name in names:
            n = STREAM_FRAME_BYTES[name] + sig
            targets = due[name]
            if name not in BUDGET_EXEMPT:
                floor = name in STATUS_FLOOR
                last = self._status_sent
                fits = [link for link in targets if budget.allows(link, n, wall)
                        or (floor and wall - last.get((link, name), -math.inf) >= STATUS_FLOOR_S)]
                if len(fits) < len(targets):
                    for link in targets:
                        if link not in fits:
                            budget.drop(link)
                            self.counters.telemetry_dropped += 1
                    if not fits:
                        continue  # not even built
                    targets = fits
            if name == "MISSION_CURRENT":
                msg = self._mission_current_msg()
            else:
                if s is None:
                    s = self.current_snapshot()
                msg = self.builder.build(name, s, unix)
            if msg is None:
                continue
            for link in targets:
                budget.charge(link, n, wall)
                self.endpoint.send(msg, link)
                if name in STATUS_FLOOR:
                    self._status_sent[(link, name)] = wall

    # ---- message dispatch -------------------------------------------------------------------
    def _handle(self, msg: Any, link_id: int, wall: float) -> None:
        mtype = msg.get_type()
        if self.missions.handle(msg, link_id, wall):
            self.counters.handled += 1
            return
        if self.params.handle(msg, link_id, wall):
            self.counters.handled += 1
            return
        if mtype in CommandDispatcher.MESSAGE_TYPES:
            self.counters.handled += 1
            self._after_ack = []
            self.commands.handle(msg, link_id, wall)
            for m, link in self._after_ack:
                self._send(m, link)
            self._after_ack = []
            return
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None:
            self.counters.ignored += 1
            return
        self.counters.handled += 1
        handler(msg, link_id, wall)

    def _on_heartbeat(self, msg: Any, link_id: int, wall: float) -> None:
        pass  # GCS tracking is done by the endpoint

    def _on_setup_signing(self, msg: Any, link_id: int, wall: float) -> None:
        """SETUP_SIGNING: install or remove the key (rules: ``signing.setup_signing_decision``).
        Never logged with its content and never forwarded."""
        if self.signing is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Signing setup refused: signing not supported here")
            return
        d = self.signing.handle_setup_signing(msg, armed=self.commander.armed, frame_signed=self._rx_signed)
        sev = mavlink.MAV_SEVERITY_WARNING if d.action == "refuse" else mavlink.MAV_SEVERITY_NOTICE
        self.statustext(sev, d.text)

    def _on_set_mode(self, msg: Any, link_id: int, wall: float) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "SET_MODE without CUSTOM_MODE_ENABLED not supported")
            return
        self.commander.set_mode(decode_arducopter(msg.custom_mode))

    def _on_request_data_stream(self, msg: Any, link_id: int, wall: float) -> None:
        self.scheduler.request_data_stream(link_id, int(msg.req_stream_id), float(msg.req_message_rate),
                                           bool(msg.start_stop))

    def _refuse_target(self, why: str, wall: float) -> None:
        self.counters.position_targets_refused += 1
        if wall - self._last_refusal_wall > 2.0:
            self._last_refusal_wall = wall
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Position target ignored: {why}")

    def _target_yaw(self, msg: Any) -> float | None:
        if msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(msg.yaw):
            return None
        return frames.wrap_pi(math.pi / 2 - float(msg.yaw))

    def _on_set_position_target_local_ned(self, msg: Any, link_id: int, wall: float) -> None:
        self.counters.position_targets += 1
        if msg.type_mask & _POS_IGNORE:
            self._refuse_target("only position targets are supported", wall)
            return
        ned = np.array([msg.x, msg.y, msg.z], float)
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            target = frames.ned_to_enu(ned)
        elif msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            target = self.commander.pos_m + frames.ned_to_enu(ned)
        else:
            self._refuse_target(f"frame {msg.coordinate_frame} not supported", wall)
            return
        d = self.commander.guided_target(target, self._target_yaw(msg))
        if not d.ok:
            self._refuse_target(d.reason, wall)

    def _on_set_position_target_global_int(self, msg: Any, link_id: int, wall: float) -> None:
        self.counters.position_targets += 1
        if msg.type_mask & _POS_IGNORE:
            self._refuse_target("only position targets are supported", wall)
            return
        if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
            rel = False
        elif msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            rel = True
        else:
            self._refuse_target(f"frame {msg.coordinate_frame} not supported", wall)
            return
        if abs(msg.lat_int) > 900_000_000 or abs(msg.lon_int) > 1_800_000_000 or not math.isfinite(msg.alt):
            self._refuse_target("lat/lon/alt out of range", wall)
            return
        target = self.frame.global_int_to_enu(int(msg.lat_int), int(msg.lon_int), float(msg.alt), rel)
        d = self.commander.guided_target(target, self._target_yaw(msg))
        if not d.ok:
            self._refuse_target(d.reason, wall)

    # ---- commands (CommandTarget) -----------------------------------------------------------
    def _post(self, msg: Any, link: int | None) -> None:
        self._after_ack.append((msg, link))

    def autopilot_version_msg(self) -> Any:
        uid = 0x5349544C00000000 | self.endpoint.system_id  # "SITL" + system id
        return self.mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid,
        )

    def _message_by_id(self, msg_id: int) -> Any | None:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version_msg()
        if msg_id == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            seq, total, state = self.commander.mission_progress()
            return self.mav.mission_current_encode(seq, total, int(state),
                                                   1 if self.commander.mode == FlightMode.AUTO else 0)
        name = STREAMABLE.get(msg_id)
        snapshot = self.current_snapshot()
        if name is None or snapshot is None:
            return None
        return self.builder.build(name, snapshot, self.unix_clock())

    def _mc_fields(self) -> tuple[int, int, int, int]:
        seq, total, state = self.commander.mission_progress()
        return seq, total, int(state), 1 if self.commander.mode == FlightMode.AUTO else 0


def make_snapshot(commander: Commander, t_us: int, *, truth: Any = None, target: Any = None,
                  position_fix_m: Any = None, max_thrust_n: float = 125.0, load_fraction: float = 0.0,
                  comm_errors: int = 0, baro_present: bool = False, plan: "ControllerPlan | None" = None,
                  rotor_speeds_rad_s: "np.ndarray | None" = None) -> VehicleSnapshot:
    """The telemetry snapshot of the commander's view of the vehicle at ``t_us``."""
    from autopilot.mavlink.telemetry import HealthFlags, MissionProgress

    c = commander
    nav = c.nav
    seq, total, state = c.mission_progress()
    health = HealthFlags(
        plant_link_ok=c.plant_ok, imu_ok=c.sensors.imu_ok, position_ok=c.sensors.position_ok,
        heading_ok=c.sensors.heading_ok, baro_present=baro_present, baro_ok=c.sensors.baro_ok,
        estimator_ok=nav is not None and nav.healthy, estimator_converged=nav is not None and nav.converged,
        control_loop_ok=c.loop_ok,
        prearm_ok=c.arming_check() is None, motors_ok=c.plant_ok and c.motors_ok,
        fence_enabled=bool(c.fs.fence_enabled), fence_ok=c.fence_ok,
    )
    return VehicleSnapshot(
        t_us=int(t_us), armed=c.armed, mode=c.mode, system_status=int(c.system_state),
        landed_state=int(c.landed_state), nav=nav, truth=truth, target=target, health=health,
        mission=MissionProgress(seq, total, int(state), c.mode == FlightMode.AUTO),
        position_fix_m=position_fix_m, max_thrust_n=max_thrust_n, load_fraction=load_fraction,
        comm_errors=comm_errors, plan=plan, rotor_speeds_rad_s=rotor_speeds_rad_s,
    )


__all__ = ["MavlinkServer", "Result", "make_snapshot"]
