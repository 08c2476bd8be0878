"""The autopilot process: plant link + EKF + flight core + commander + MAVLink server.

One loop, driven by the plant's sensor frames (``autopilot.plant_link``):

1. take the next sensor frame (wait at most ``LOOP_IDLE_S`` of wall time) and every frame that
   is already waiting behind it;
2. plant restarted (new epoch) -> re-initialise estimator and controllers, commander resets;
   a frame already answered (lockstep re-send) -> re-send the same answer;
   a backlog (a free-running plant while this loop was late): the older frames go to the
   estimator only, the newest is controlled (``autopilot.loop_timing``); the skipped frames are
   overruns, reported and, when sustained, a failsafe (``Commander``);
3. flight core step (EKF update, outer/inner MPC, mixer) on the commander's reference;
4. rotor command out (zeros while the motors are disabled): in lockstep the plant integrates
   the next frame from here on, while this loop finishes the pass;
5. commander step (modes, landing detection, failsafes) on the frame time; its decisions reach
   the rotors at the next frame;
6. MAVLink service (received messages, protocol timers, telemetry, events).

When no frame arrives, steps 5 and 6 still run on the wall clock, so heartbeats continue and the
plant-link failsafe runs: a lockstep plant's silence is reported as a pause and waited for
(``FS_PLANT_LSTEP``), a free-running plant's silence, a plant that announced its stop and a plant
whose liveliness token is gone are a loss (motors cut while flying, STATUSTEXT, SYS_STATUS health). The process
never reads the wall clock for control: only link-level timing (plant silence, GCS silence,
MAVLink timeouts, heartbeats) uses it.

Parameters (PARAM_SET, :mod:`autopilot.parameters`): each consumer owns its section and
subscribes to it in the registry; the registry does not dispatch by section name. A consumer may
refuse a change (the ground station gets the unchanged value back and a STATUSTEXT), so a
parameter takes effect everywhere it matters or nowhere:

- ``failsafe``: the commander (``commander.fs``, assigned) and the overrun monitor (thresholds)
  -- at once, also in flight;
- ``navigation``: the trajectory planner (at once) and the mission store (re-validates the stored
  mission: a limit it breaks is refused; subscribed by the MAVLink server);
- ``home``: refused while armed; otherwise the MAVLink server (HOME_POSITION, GLOBAL_POSITION_INT,
  global targets and commands) and the mission store re-home together. Mission items keep their
  lat/lon (PX4/ArduPilot), their local positions move; local-frame items keep their offset;
  a home under which the stored mission is invalid is refused. The plant's world and the
  estimator are local ENU and unaffected: the vehicle stays where it is, its lat/lon changes;
- ``controller``, ``estimator``, ``vehicle``: the flight core (estimator, outer/inner MPC,
  mixer). The new core is built when the change is proposed, so a value that cannot work is
  refused at once (also ``estimator.kind = truth`` while the plant publishes no truth); it is
  installed at once when disarmed, else at the next disarm (a STATUSTEXT says so);
- ``sim`` (the SIM_ group, ``docs/failures.md``): the plant, through :class:`SimForwarder` --
  each value is checked against the table (``plant_link.sim_settings.validate``) and every
  committed change is sent to the plant (plant link message SIM) at once; with no plant yet, and
  after a plant restart (a new plant epoch: the plant starts from the scenario again), every
  value that differs from the scenario's is sent at the first frame, so it survives;
- ``failure`` (``SYS_FAILURE_*``): read by the MAVLink server's failure injector when a
  MAV_CMD_INJECT_FAILURE arrives (nothing to apply).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, Sequence

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from autopilot.commander import Commander, LinkStatus, NavigationPlanner, SensorHealth, Severity  # noqa: E402
from autopilot.configuration import add_config_arguments, config_from_args  # noqa: E402
from autopilot.configuration.schema import Config  # noqa: E402
from autopilot.loop_timing import OverrunMonitor, SpeedupMonitor, plan_backlog  # noqa: E402
from autopilot.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from autopilot.ports import default_endpoints  # noqa: E402
from autopilot.mavlink.server import MavlinkServer, make_snapshot  # noqa: E402
from autopilot.mavlink.signing import VehicleSigning  # noqa: E402
from autopilot.mavlink.telemetry import TargetSnapshot  # noqa: E402
from autopilot.geodesy import LocalFrame  # noqa: E402
from autopilot.navigation.mission import MissionStore  # noqa: E402
from autopilot.navigation.reference import ReferenceWithState  # noqa: E402
from autopilot.plan_publisher import PlanPublisher  # noqa: E402
from autopilot.parameters import ParameterRegistry  # noqa: E402
from autopilot.sim_params import SimForwarder  # noqa: E402,F401  (re-exported: the process's SIM owner)

if TYPE_CHECKING:  # imported where used at run time (the flight core and the link load late)
    from autopilot.flight_core import FlightCore
    from autopilot.plant_link import ClockStatus, SensorMessage, TruthMessage

log = logging.getLogger("autopilot")

LOOP_IDLE_S = 0.02
SENSOR_STALE_S = 0.5  # a slow sensor silent this long (simulated time) is unhealthy


def build_estimator(config: Config, kind: str | None = None) -> Any:
    """The state estimator of ``kind`` (default ``config.estimator.kind``): every kind the schema
    allows ("ekf", "truth") is built by ``autopilot.estimation.make_estimator``."""
    from autopilot.estimation import make_estimator

    return make_estimator(config, kind or config.estimator.kind)


class _Answer(NamedTuple):
    """The rotor command last sent to the plant: a lockstep re-send of that frame gets it again."""

    epoch: int  # plant epoch it answered
    frame: int  # sensor frame number it answered
    omega: np.ndarray  # rotor speeds sent (rad/s)


class PlantLink(Protocol):
    """What the loop asks of its plant link (``autopilot.plant_link.PlantLinkClient``; the unit
    tests' in-process rig gives a fake one)."""

    @property
    def plant_gone(self) -> bool:
        """The plant's liveliness token went while its frames were arriving (gone, not paused)."""
        ...

    def send_command(self, answering: "SensorMessage", omega_rad_s: Sequence[float]) -> None: ...

    def decode_truth_payload(self, data: bytes) -> "TruthMessage | None": ...

    def publish_plan(self, payload: bytes) -> None:
        """Publish an encoded controller plan on ``<prefix>/<I>/plan`` (dropped when congested)."""
        ...


@dataclass
class LoopStats:
    frames: int = 0
    resends: int = 0
    plant_restarts: int = 0
    skipped: int = 0        # frames not controlled (a newer one was already waiting): overruns
    estimate_only: int = 0  # ... of which the estimator still saw
    step_s: list = field(default_factory=list)
    step_cpu_s: list = field(default_factory=list)  # the same steps in this thread's CPU time

    def summary(self, limit: int | None = 20000) -> str:
        """Counters and the step figures of the last ``limit`` steps (None: all kept)."""
        if not self.step_s:
            return "no frames"
        k = -limit if limit else 0
        a = np.array(self.step_s[k:]) * 1e3
        text = (f"frames {self.frames}, resends {self.resends}, plant restarts {self.plant_restarts}, "
                f"skipped {self.skipped} (estimated {self.estimate_only}), "
                f"loop step ms p50 {np.percentile(a, 50):.3f} p99 {np.percentile(a, 99):.3f} max {a.max():.3f}")
        if self.step_cpu_s:
            c = np.array(self.step_cpu_s[k:]) * 1e3
            text += f", cpu ms p50 {np.percentile(c, 50):.3f} p99 {np.percentile(c, 99):.3f}"
        return text


class AutopilotProcess:
    """Everything of one vehicle instance (see the module docstring)."""

    def __init__(self, config: Config, *, instance: int = 0, mavlink_urls: list[str] | None = None,
                 estimator: str | None = None, connect: list[str] | None = None, listen: list[str] | None = None,
                 log_dir: Path | None = None, endpoint: Any | None = None, state_dir: Path | None = None) -> None:
        """``estimator`` overrides ``config.estimator.kind`` (so the EKF_KIND parameter shows the
        kind in use); ``endpoint`` replaces the MAVLink endpoint built from ``mavlink_urls``
        (tests pass a fake one)."""
        from autopilot.plant_link.security import autopilot_endpoints

        self.instance = int(instance)
        if estimator is not None and estimator != config.estimator.kind:
            config = dataclasses.replace(config, estimator=dataclasses.replace(config.estimator, kind=estimator))
        self.registry = ParameterRegistry(config)
        nav_cfg = self.registry.section("navigation")
        self.store = MissionStore(LocalFrame.from_config(config.home), nav_cfg)
        self.planner = NavigationPlanner(nav_cfg)
        ini = config.scenario.initial
        self.commander = Commander(self.registry.section("failsafe"), self.planner, self.store,
                                   initial_pos_m=ini.position_m, initial_yaw_rad=ini.euler_rad[2])
        self._latest_truth_raw: bytes | None = None  # the plant's last truth payload (zenoh thread)
        self._install_core(self._new_core(config))
        if endpoint is None:
            urls = list(mavlink_urls) if mavlink_urls else default_endpoints(self.instance)
            # MAVLink 2 signing: key store in state_dir (default [mavlink.signing] state_dir / cwd)
            signing = VehicleSigning.from_config(config.mavlink.signing, self.instance, state_dir)
            log.info("%s", signing.describe())
            endpoint = MavlinkEndpoint(urls, system_id=1 + self.instance, component_id=1, signing=signing)
        self.endpoint = endpoint
        # the server subscribes itself and the mission store (home, navigation) to the registry
        self.sim = SimForwarder(self.registry)
        self.server = MavlinkServer(self.endpoint, self.commander, self.store, self.registry, self.store.frame,
                                    on_calibrate=self._calibrate, on_param_same_value=self.sim.set_again)
        link = config.link
        # direct link: the plant's default endpoint; routed (link.router): the router
        self.listen, self.connect = autopilot_endpoints(link, self.instance, connect, listen)
        self.log_dir = Path(log_dir) if log_dir else None
        self.stats = LoopStats()
        self.overruns = self._new_overrun_monitor()
        self._last_core_error_s = -math.inf
        self._subscribe_parameters()
        self._last_pass_s = 0.0
        self._last_gap_text_s = -math.inf
        self.speedup = SpeedupMonitor()
        self.plan_publisher = PlanPublisher(config.link.plan_rate_hz, instance)
        self._clock: ClockStatus | None = None  # the plant's last clock status (set in a zenoh thread)
        self._clock_seen: ClockStatus | None = None
        self._plant_stopping_said = False  # "Plant stopping" sent for the current stop
        self._frame_period_said: int | None = None  # the plant frame period last checked (us)
        self.load_fraction = 0.0  # SYS_STATUS.load: loop pass time over the frame's wall budget
        self._stop = threading.Event()
        self._mark_requested = False
        self._window_start = 0  # index into stats.step_s of the current measurement window
        self._candidate: tuple[Config, FlightCore] | None = None  # a flight core checked for a parameter change
        self._restoring = False  # registry.restore of sections the core already has
        self._last_answer: _Answer | None = None
        self._plant_epoch: int | None = None
        self._last_frame_wall: float | None = None
        self._last_t_us = 0
        self._last_pos_t_us: int | None = None
        self._last_head_t_us: int | None = None
        self._last_pos_fix: np.ndarray | None = None
        self._truth_raw: dict[int, bytes] = {}  # frame -> undecoded truth payload (zenoh thread)
        self._decoded: tuple[bytes | None, Any] = (None, None)  # (payload, TruthState) last decoded
        self._link: PlantLink | None = None
        self._was_armed = False
        self._csv = None

    # ---- components -----------------------------------------------------------------------
    @property
    def config(self) -> Config:
        """The configuration with every parameter change so far (the flight core may still run
        on an older one until the next disarm: :attr:`core_config`)."""
        return self.registry.config

    @property
    def frame_geo(self) -> LocalFrame:
        """The home geodesy in force (shared by the MAVLink server and the mission store)."""
        return self.server.frame

    def _new_core(self, config: Config) -> FlightCore:
        """A flight core (estimator, MPCs, mixer) for ``config``; raises if it cannot be built."""
        from autopilot.flight_core import FlightCore

        return FlightCore(config, build_estimator(config), self.commander.reference)

    def _install_core(self, core: FlightCore) -> None:
        self._rebuild_pending = False
        self.core: FlightCore = core
        self.core_config: Config = core.config
        self.estimator = core.estimator
        # the kind the running estimator was built for: truth is decoded for it (not the kind a
        # later, deferred parameter change asks for)
        self.estimator_kind: str = core.config.estimator.kind
        self._ekf_gaps_reported = self._ekf_gap_resets_reported = 0
        self.core.cut_motors()  # motors off until armed (the estimator sees the real thrust)

    def _build_core(self) -> None:
        """A fresh flight core on the current configuration (plant restart, deferred change)."""
        self._install_core(self._new_core(self.config))

    def _new_overrun_monitor(self) -> OverrunMonitor:
        fs = self.registry.section("failsafe")
        return OverrunMonitor(window_s=1.0, max_fraction=fs.overrun_max_frac, sustain_s=fs.overrun_timeout_s)

    # ---- parameter ownership ----------------------------------------------------------------
    def _subscribe_parameters(self) -> None:
        """Every consumer of a parameter section this process owns registers for it here (the
        MAVLink server has registered itself and the mission store for home and navigation)."""
        reg = self.registry
        # the commander reads its failsafe section from this attribute at every step
        reg.subscribe("failsafe", lambda fs: setattr(self.commander, "fs", fs), owner="commander")
        reg.subscribe("failsafe", self._apply_overrun_settings, owner="overrun monitor")
        reg.subscribe("navigation", lambda nav: setattr(self.planner, "cfg", nav), owner="navigation planner")
        for section in ("controller", "estimator", "vehicle"):
            reg.subscribe(section, self._apply_core_settings,
                          check=lambda new, section=section: self._check_core_settings(section, new),
                          owner="flight core")

    def _apply_overrun_settings(self, fs: Any) -> None:
        """Failsafe section -> the overrun monitor's thresholds (its window is kept)."""
        self.overruns.max_fraction = float(fs.overrun_max_frac)
        self.overruns.sustain_us = int(round(fs.overrun_timeout_s * 1e6))

    def _check_core_settings(self, section: str, new: Any) -> str | None:
        """Refusal text if the flight core cannot work with ``section`` = ``new``.

        On the ground the core is built with the proposed configuration (about 5 ms), so
        anything its constructors reject is refused now; the candidate is kept for
        :meth:`_apply_core_settings`. In flight (only in-flight-safe values get here: weights,
        limits, noise figures) nothing is built -- a parameter file of dozens of values would
        stall the loop for a fraction of a second -- and the deferred build at disarm reverts
        the change if it fails (:meth:`_rebuild_core`).
        """
        self._candidate = None
        config = dataclasses.replace(self.registry.config, **{section: new})
        if config.estimator.kind == "truth" and self._latest_truth_raw is None:
            return ("the plant publishes no ground truth (link.publish_truth) to fly on; "
                    "EKF_KIND stays ekf")
        if self.commander.flying:
            return None
        try:
            self._candidate = (config, self._new_core(config))
        except Exception as exc:  # any constructor error: refuse, never crash the loop
            log.warning("flight core rejects %s: %s", section, exc)
            return f"the flight core cannot be built with it ({type(exc).__name__}: {exc})"[:150]
        return None

    def _apply_core_settings(self, _new: Any) -> None:
        """Install the checked core now when disarmed; else at the next disarm."""
        candidate, self._candidate = getattr(self, "_candidate", None), None
        if self._restoring:
            return  # the core in use already has these values
        if self.commander.armed:
            if not self._rebuild_pending:
                self.server.statustext(Severity.NOTICE, "Controller/estimator change applies at the next disarm")
            self._rebuild_pending = True
            return
        if candidate is not None and candidate[0] == self.registry.config:
            self._install_core(candidate[1])
        else:
            self._build_core()

    def _rebuild_core(self) -> None:
        """A fresh flight core on the current configuration: at disarm with changes made while
        armed, and after a plant restart. If it cannot be built, the core in use stays and the
        changed sections go back to its values (broadcast as PARAM_VALUE, with a STATUSTEXT),
        so the parameters show what is in force."""
        pending = self._rebuild_pending
        try:
            self._build_core()
        except Exception as exc:
            log.warning("deferred controller/estimator change failed: %s", exc)
            self._rebuild_pending = False
            changed = [name for name in ("controller", "estimator", "vehicle")
                       if getattr(self.registry.config, name) != getattr(self.core_config, name)]
            self._restoring = True
            try:
                for name in changed:
                    self.registry.restore(name, getattr(self.core_config, name))
            finally:
                self._restoring = False
            self.server.params.broadcast(s.param_id for s in self.registry.specs if s.path[0] in changed)
            self.commander.say(f"Controller/estimator change not applied ({type(exc).__name__}): "
                               f"{', '.join(changed)} parameters restored"[:200], Severity.CRITICAL)
            self.core.reset()  # the old core, started afresh as a new one would be
            self.core.cut_motors()
            return
        if pending:
            self.commander.say("Controller/estimator parameters applied", Severity.INFO)

    def _calibrate(self) -> None:
        self.estimator.reset()

    def stop(self) -> None:
        self._stop.set()

    def mark_stats(self) -> None:
        """Ask the loop to log its step figures since the previous mark and start a new window."""
        self._mark_requested = True

    # ---- the loop ---------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> int:
        from autopilot.plant_link import PlantLinkClient

        def on_truth_raw(frame: int, data: bytes) -> None:
            # Truth arrives in a zenoh thread; it is decoded only when used (_decode_truth).
            self._latest_truth_raw = data
            raw = self._truth_raw
            raw[frame] = data
            if len(raw) > 64:
                for k in sorted(raw)[:-32]:
                    raw.pop(k, None)

        self.server.start()
        log.info("MAVLink endpoints: %s (system id %d)", ", ".join(self.endpoint.urls), self.endpoint.system_id)
        def on_clock(msg: Any) -> None:
            self._clock = msg.status  # one reference assignment: read by the loop thread

        link = PlantLinkClient(instance=self.instance, key_prefix=self.config.link.key_prefix, connect=self.connect,
                               listen=self.listen, connect_timeout_s=None, on_truth_raw=on_truth_raw,
                               on_clock=on_clock, low_latency=self.config.link.low_latency, link=self.config.link,
                               stop_requested=self._stop.is_set)
        self._link = link
        frames = link.sensors
        self._open_log()
        t_start = time.monotonic()
        try:
            try:
                link.open()
            except InterruptedError as exc:  # stopped while waiting for the router (routed link)
                log.info("%s", exc)
                return 0
            link.send_hello()
            while not self._stop.is_set():
                if duration_s is not None and time.monotonic() - t_start > duration_s:
                    break
                try:
                    msg = frames.get(timeout=LOOP_IDLE_S)
                except queue.Empty:
                    self._idle_step()
                    continue
                pending = [msg]
                while True:  # everything already waiting (a free-running plant while we were late)
                    try:
                        pending.append(frames.get_nowait())
                    except queue.Empty:
                        break
                self._serve(link, pending)
        finally:
            try:
                link.close()
            finally:
                self.server.close()
                if self._csv is not None:
                    self._csv.close()
        log.info("autopilot stopped: %s", self.stats.summary())
        return 0

    def _open_log(self) -> None:
        if self.log_dir is None:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._csv = open(self.log_dir / f"autopilot-{self.instance}.csv", "w", buffering=1)
        self._csv.write("t_s,mode,armed,landed,x,y,z,ref_x,ref_y,ref_z,vx,vy,vz,u1_n\n")

    def _link_status(self, wall: float) -> LinkStatus:
        plant_silence = math.inf if self._last_frame_wall is None else wall - self._last_frame_wall
        gcs = self.endpoint.gcs_seen()
        clock = self._clock
        from autopilot.plant_link import Mode, PlantState

        lockstep = clock is not None and clock.mode == Mode.LOCKSTEP and clock.state != PlantState.STOPPING
        link = self._link
        gone = link is not None and link.plant_gone
        return LinkStatus(plant_silence, None if gcs is None else wall - gcs, lockstep, gone)

    def _check_speedup(self) -> None:
        """The plant's CLOCK status, when a new one arrived: a STATUSTEXT when lockstep falls
        below 90 % of the requested speed-up (and back), when the plant announces it is
        stopping, and when its frame period is not the one this autopilot is configured for
        (``sensors.imu.rate_hz``: every filter and controller period would be wrong)."""
        status = self._clock
        if status is None or status is self._clock_seen:
            return
        self._clock_seen = status
        from autopilot.plant_link import Mode, PlantState

        text = self.speedup.update(status.mode == Mode.LOCKSTEP, status.speedup, status.achieved_speedup)
        if text is not None:
            log.warning(text)
            self.commander.say(text, Severity.WARNING if self.speedup.slow else Severity.NOTICE)
        stopping = status.state == PlantState.STOPPING
        if stopping and not self._plant_stopping_said:
            text = f"Plant stopping at t={status.t_us * 1e-6:.2f} s (simulator closing its link)"
            log.warning(text)
            self.commander.say(text, Severity.WARNING)
        self._plant_stopping_said = stopping
        expected_us = int(round(1e6 / self.core_config.sensors.imu.rate_hz))
        period = int(status.frame_period_us)
        if period != expected_us and period != self._frame_period_said:
            text = (f"Plant frame period {period} us, expected {expected_us} us "
                    "(sensors.imu.rate_hz differs between plant and autopilot)")
            log.error(text)
            self.commander.say(text, Severity.CRITICAL)
        self._frame_period_said = period

    def _idle_step(self) -> None:
        self._check_speedup()
        wall = time.monotonic()
        self.commander.step(self._last_t_us, None, self._link_status(wall))
        t_us = self._last_t_us
        self.server.service(lambda: self._snapshot(t_us), sim_s=t_us * 1e-6, wall_s=wall)

    def _sensor_health(self, t_us: int) -> SensorHealth:
        def fresh(last: int | None) -> bool:
            return last is not None and (t_us - last) * 1e-6 <= SENSOR_STALE_S

        return SensorHealth(imu_ok=True, position_ok=fresh(self._last_pos_t_us), heading_ok=fresh(self._last_head_t_us))

    def _serve(self, link: Any, pending: list) -> None:
        """One loop pass over the frames waiting now (oldest first)."""
        wall = time.monotonic()
        pass_t0 = time.perf_counter()
        self._last_frame_wall = wall
        fresh = []
        for msg in pending:
            if self._plant_epoch is not None and msg.epoch != self._plant_epoch:
                self.stats.plant_restarts += 1
                log.warning("plant restarted (epoch %08x -> %08x): re-initialising", self._plant_epoch, msg.epoch)
                self.commander.plant_restarted()
                self._rebuild_core()
                self._last_answer = None
                self._last_pos_t_us = self._last_head_t_us = None
                self.overruns.reset()
                fresh.clear()  # frames of the old session are void
            if msg.epoch != self._plant_epoch:  # the first plant, or a restarted one
                self._plant_epoch = msg.epoch
                self.sim.plant_connected(link)
            last = self._last_answer
            if last is not None and last.epoch == msg.epoch and msg.frame.frame <= last.frame:
                if msg.frame.frame == last.frame:
                    link.send_command(msg, last.omega)  # lockstep re-send: same answer
                self.stats.resends += 1
                continue
            if fresh and msg.frame.frame <= fresh[-1].frame.frame:
                continue  # a re-send of a frame already waiting
            fresh.append(msg)
        if not fresh:
            return
        plan = plan_backlog(fresh)
        last = self._last_answer
        # frames that never reached this loop (queue overflow, a lossy link) are overruns too
        lost = (fresh[0].frame.frame - last.frame - 1) if last is not None and last.epoch == fresh[0].epoch else 0
        skipped = plan.skipped + max(0, lost)
        if skipped:
            self.stats.skipped += skipped
            self.stats.estimate_only += len(plan.estimate_only)
            for msg in plan.estimate_only:
                self._note_sensors(msg.frame)
                truth = (self._decode_truth(self._truth_raw.get(msg.frame.frame))
                         if self.estimator_kind == "truth" else None)
                try:
                    self.core.observe(msg.frame, truth)
                except ValueError as exc:  # truth estimator without truth for that frame
                    log.debug("estimate-only frame skipped: %s", exc)
        self._frame_step(link, plan.control, skipped, wall, pass_t0)

    def _report_core_error(self, t_us: int, exc: Exception) -> None:
        """A flight-core step that could not run (the estimator had no input): logged and a
        STATUSTEXT at most every 5 s of simulated time (the vehicle cannot arm meanwhile: no
        estimate converges)."""
        t_s = t_us * 1e-6
        if t_s - self._last_core_error_s < 5.0 and self._last_core_error_s <= t_s:
            return
        self._last_core_error_s = t_s
        text = f"Flight core step skipped: {exc}"
        log.warning(text)
        self.commander.say(text[:200], Severity.WARNING)

    def _note_sensors(self, frame: Any) -> None:
        if frame.position is not None:
            self._last_pos_t_us = frame.t_us
            self._last_pos_fix = np.asarray(frame.position.pos_m, float)
        if frame.heading is not None:
            self._last_head_t_us = frame.t_us

    def _report_estimator_gaps(self) -> None:
        """STATUSTEXT when the estimator had to bridge an IMU gap (rate-limited)."""
        counts = self.estimator.imu_gap_counts()
        if counts is None:
            return
        gaps, resets = counts.bridged, counts.resets
        if resets > self._ekf_gap_resets_reported:
            self._ekf_gap_resets_reported = resets
            self.commander.say(f"EKF: IMU gap of {counts.last_gap_s:.2f} s, position and velocity "
                               f"re-initialised from the next fix", Severity.WARNING)
        if gaps > self._ekf_gaps_reported:
            t_s = self._last_t_us * 1e-6
            if t_s - self._last_gap_text_s >= 5.0:
                self._last_gap_text_s = t_s
                self.commander.say(f"EKF: {gaps - self._ekf_gaps_reported} IMU gap(s) bridged, last "
                                   f"{counts.last_gap_s * 1e3:.0f} ms: covariance inflated",
                                   Severity.NOTICE)
                self._ekf_gaps_reported = gaps

    def _frame_step(self, link: Any, msg: Any, skipped: int = 0, wall: float | None = None,
                    pass_t0: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        t0 = time.perf_counter()
        c0 = time.thread_time()
        frame = msg.frame
        self._last_t_us = frame.t_us
        self._note_sensors(frame)
        truth_raw = self._truth_raw.get(frame.frame, self._latest_truth_raw)
        truth = self._decode_truth(truth_raw) if self.estimator_kind == "truth" else None
        c = self.commander
        self.core.reference = c.reference
        self.core.set_status(c.vehicle_status)  # the commander decides, the core acts
        self.core.note_skipped_frames(skipped)
        try:
            self.core.step(frame, truth)
        except ValueError as exc:  # e.g. flying on truth and no truth for this frame
            self._report_core_error(frame.t_us, exc)
        # The answer goes out first: the commander, the reports and the MAVLink service below run
        # while the plant integrates the next frame (in lockstep they were on the critical path).
        # A commander decision of this frame (e.g. a disarm) so reaches the rotors one frame (one
        # inner period) later, as an asynchronous commander's does on a real autopilot.
        # motors disabled: the core held (zero command); zeros also when its step could not run
        omega = np.asarray(self.core.omega_rad_s, float) if c.motors_enabled else np.zeros(4)
        link.send_command(msg, omega)
        self._last_answer = _Answer(msg.epoch, frame.frame, omega)
        self.stats.frames += 1
        loop_status = self.overruns.record(frame.t_us, skipped, self._last_pass_s)
        sensors = self.core.sensor_health(self._sensor_health(frame.t_us))  # process view + EKF + limits
        c.step(frame.t_us, self.core.nav, self._link_status(wall), sensors,
               thrust_ratio=self.core.thrust_ratio, loop=loop_status)
        self._report_estimator_gaps()
        self._check_speedup()
        # (arming needs nothing here: the core restarts its controllers from the spool-up thrust
        # when the motors are released, FlightCore.restart_controllers)
        if not c.armed and self._was_armed and self._rebuild_pending:
            self._rebuild_core()
        self._was_armed = c.armed
        if not c.motors_enabled:
            self.core.cut_motors()  # what the estimator will see as commanded from the next frame on
        # the snapshot is built only if a message arrived or telemetry is due (most frames: not)
        self.server.service(lambda: self._snapshot(frame.t_us, truth if truth is not None else
                                                   self._decode_truth(truth_raw)),
                            sim_s=frame.t_us * 1e-6, wall_s=wall)
        self.plan_publisher.maybe_publish(frame.t_us, self.core.controller_plan, link)
        end = time.perf_counter()
        self._last_pass_s = end - (t0 if pass_t0 is None else pass_t0)
        budget_s = self.core.inner_period_us * 1e-6 / max(self.speedup.requested or 1.0, 1e-3)
        self.load_fraction += 0.01 * (min(self._last_pass_s / budget_s, 1.0) - self.load_fraction)
        self.stats.step_s.append(end - t0)
        self.stats.step_cpu_s.append(time.thread_time() - c0)
        if self._mark_requested:
            self._mark_requested = False
            w = LoopStats(self.stats.frames, self.stats.resends, self.stats.plant_restarts, self.stats.skipped,
                          self.stats.estimate_only, self.stats.step_s[self._window_start:],
                          self.stats.step_cpu_s[self._window_start:])
            log.info("loop window: %s", w.summary(limit=None))
            self._window_start = len(self.stats.step_s)
        if len(self.stats.step_s) > 100000:
            del self.stats.step_s[:50000]
            del self.stats.step_cpu_s[:50000]
            self._window_start = max(0, self._window_start - 50000)
        if self._csv is not None and frame.frame % 5 == 0 and self.core.nav is not None:
            n = self.core.nav
            r = self.core.reference_m
            self._csv.write(f"{frame.t_us * 1e-6:.4f},{c.mode.name},{int(c.armed)},{int(c.landed_state)},"
                            f"{n.pos_m[0]:.4f},{n.pos_m[1]:.4f},{n.pos_m[2]:.4f},{r[0]:.4f},{r[1]:.4f},{r[2]:.4f},"
                            f"{n.vel_m_s[0]:.4f},{n.vel_m_s[1]:.4f},{n.vel_m_s[2]:.4f},{self.core.u[0]:.4f}\n")

    def _decode_truth(self, data: bytes | None) -> Any:
        """The TruthState of a raw truth payload (None if absent or malformed); the last one is cached."""
        if data is None:
            return None
        last, truth = self._decoded
        if data is not last:
            msg = self._link.decode_truth_payload(data) if self._link is not None else None
            truth = None if msg is None else msg.truth
            self._decoded = (data, truth)
        return truth

    def _snapshot(self, t_us: int, truth: Any = None) -> Any:
        c = self.commander
        target = None
        ref = c.reference
        t = t_us * 1e-6
        if isinstance(ref, ReferenceWithState):  # a trajectory: position, velocity, acceleration
            st = ref.state(t)
            if st is not None:
                target = TargetSnapshot(st.pos_enu_m, st.vel_enu_m_s, st.acc_enu_m_s2, st.yaw_rad,
                                        np.asarray(self.core.attitude_ref_rad, float), float(self.core.u[0]))
        else:  # a plain reference source: position only
            target = TargetSnapshot(np.asarray(ref.preview(t, 0.0, 1)[0]), yaw_rad=ref.yaw_rad(t))
        v = self.core_config.vehicle
        if truth is None:
            truth = self._decode_truth(self._latest_truth_raw)
        return make_snapshot(c, t_us, truth=truth, target=target,
                             position_fix_m=self._last_pos_fix, max_thrust_n=v.max_total_thrust_n,
                             comm_errors=self.endpoint.stats.bad_frames, load_fraction=self.load_fraction,
                             baro_present=self.config.sensors.baro.enabled, plan=self.core.controller_plan(),
                             rotor_speeds_rad_s=np.array(self.core.omega_rad_s, dtype=float))


# ---- CLI ------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="autopilot",
        description="MAVLink autopilot flying the cascade MPC on a plant over the zenoh plant link.",
    )
    add_config_arguments(p)
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help="vehicle instance: system id 1+I, plant key quad/I, MAVLink ports +10*I (the 14540 API port +I)")
    p.add_argument("--mavlink", action="append", default=None, metavar="ENDPOINT",
                   help="MAVLink endpoint (repeatable): udpout:H:P, udpin:H:P, tcpin:H:P, tcp:H:P; default "
                        "udpout:127.0.0.1:14550, udpout:127.0.0.1:14540, tcpin:127.0.0.1:5760 (+10*I; the 14540 API port +I)")
    p.add_argument("--estimator", choices=["ekf", "truth"], default=None,
                   help="state source (default: config estimator.kind)")
    p.add_argument("--connect", action="append", default=None, metavar="ZENOH_ENDPOINT",
                   help="zenoh endpoint of the plant (default tcp/<link.listen_host>:<link.base_port+I>)")
    p.add_argument("--listen", action="append", default=None, metavar="ZENOH_ENDPOINT",
                   help="zenoh endpoint to listen on as well (optional)")
    p.add_argument("--router", default=None, metavar="ZENOH_ENDPOINT",
                   help="reach the plant through the zenoh router at this endpoint (python -m sitl.router) as its "
                        "client (default link.router; empty: direct peer link)")
    p.add_argument("--log", type=Path, default=None, metavar="DIR", help="write autopilot-<I>.csv and autopilot.log here")
    p.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                   help="keep the MAVLink signing key store (mavlink-signing-<I>.json) here "
                        "(default: config mavlink.signing.state_dir, else the working directory)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (wall clock)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if args.log is not None:
        args.log.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(args.log / "autopilot.log"))
    logging.basicConfig(level=args.log_level, format="%(asctime)s autopilot %(levelname)s %(message)s",
                        handlers=handlers)
    try:
        config = config_from_args(args)
        if args.router is not None:  # --router overrides link.router (checked like it)
            config = dataclasses.replace(config, link=dataclasses.replace(config.link, router=args.router))
            try:
                config.link.validate()
            except ValueError as exc:
                raise ValueError(f"--router {args.router!r}: {exc}") from None
        from autopilot.plant_link.security import autopilot_endpoints, session_config
        from autopilot.plant_link.transport import check_link_files
        zl, zc = autopilot_endpoints(config.link, args.instance, args.connect, args.listen)
        session_config("autopilot", config.link, listen=zl, connect=zc, instance=args.instance)
        check_link_files(config.link, "autopilot", args.instance)
    except ValueError as exc:
        print(f"autopilot: {exc}", file=sys.stderr)
        return 2
    try:
        proc = AutopilotProcess(config, instance=args.instance, mavlink_urls=args.mavlink, estimator=args.estimator,
                                connect=args.connect, listen=args.listen, log_dir=args.log, state_dir=args.state_dir)
    except ValueError as exc:
        print(f"autopilot: {exc}", file=sys.stderr)
        return 2

    def _signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping", signum)
        proc.stop()

    signal.signal(signal.SIGINT, _signal)
    signal.signal(signal.SIGTERM, _signal)
    # SIGUSR1: log the loop figures since the last SIGUSR1 (benchmarks measure a window with it)
    signal.signal(signal.SIGUSR1, lambda _s, _f: proc.mark_stats())
    try:
        return proc.run(args.duration)
    except OSError as exc:
        print(f"autopilot: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
