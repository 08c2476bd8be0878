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
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, Sequence

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from autopilot.commander import Commander, LinkStatus, NavigationPlanner, Severity  # noqa: E402
from autopilot.configuration import add_config_arguments, config_from_args  # noqa: E402
from autopilot.configuration.schema import Config  # noqa: E402
from autopilot.core_reports import CoreReports  # noqa: E402
from autopilot.loop_timing import LoopStats, OverrunMonitor, plan_backlog  # noqa: E402
from autopilot.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from autopilot.ports import default_endpoints  # noqa: E402
from autopilot.mavlink.server import MavlinkServer, make_snapshot  # noqa: E402
from autopilot.mavlink.signing import VehicleSigning  # noqa: E402
from autopilot.mavlink.telemetry import TargetSnapshot  # noqa: E402
from autopilot.geodesy import LocalFrame  # noqa: E402
from autopilot.navigation.mission import MissionStore  # noqa: E402
from autopilot.navigation.reference import has_state  # noqa: E402
from autopilot.plan_publisher import PlanPublisher  # noqa: E402
from autopilot.parameters import ParameterRegistry  # noqa: E402
from autopilot.plant_session import PlantClock, PlantSession, SensorFreshness, TruthCache  # noqa: E402
from autopilot.sim_params import SimForwarder  # noqa: E402,F401  (re-exported: the process's SIM owner)

if TYPE_CHECKING:  # imported where used at run time (the flight core and the link load late)
    from autopilot.flight_core import FlightCore
    from autopilot.plant_link import SensorMessage, TruthMessage

log = logging.getLogger("autopilot")

LOOP_IDLE_S = 0.02


def build_estimator(config: Config, kind: str | None = None) -> Any:
    """The state estimator of ``kind`` (default ``config.estimator.kind``): every kind the schema
    allows ("ekf", "truth") is built by ``autopilot.estimation.make_estimator``."""
    from autopilot.estimation import make_estimator

    return make_estimator(config, kind or config.estimator.kind)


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
        self._link: PlantLink | None = None
        self.truth = TruthCache(lambda data: self._link.decode_truth_payload(data) if self._link is not None else None)
        self.reports = CoreReports()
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
        self._subscribe_parameters()
        self.plant = PlantSession()  # the plant epoch served, the answer last sent
        self.clock = PlantClock()  # its CLOCK status, the silence of its frames
        self.sensors = SensorFreshness()  # the last position and heading fixes
        self._last_t_us = 0  # simulated time of the last frame served
        self._last_pass_s = 0.0
        self.plan_publisher = PlanPublisher(config.link.plan_rate_hz, instance)
        self.load_fraction = 0.0  # SYS_STATUS.load: loop pass time over the frame's wall budget
        self._stop = threading.Event()
        self._mark_requested = False
        self._candidate: tuple[Config, FlightCore] | None = None  # a flight core checked for a parameter change
        self._restoring = False  # registry.restore of sections the core already has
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
        self.reports.new_estimator()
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
        if config.estimator.kind == "truth" and self.truth.latest is None:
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

        def on_clock(msg: Any) -> None:
            self.clock.status = msg.status  # one reference assignment: read by the loop thread

        self.server.start()
        log.info("MAVLink endpoints: %s (system id %d)", ", ".join(self.endpoint.urls), self.endpoint.system_id)
        # truth arrives in a zenoh thread; it is decoded only when used (TruthCache.decode)
        link = PlantLinkClient(instance=self.instance, key_prefix=self.config.link.key_prefix, connect=self.connect,
                               listen=self.listen, connect_timeout_s=None, on_truth_raw=self.truth.store,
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
        gcs = self.endpoint.gcs_seen()
        gone = self._link is not None and self._link.plant_gone
        return LinkStatus(self.clock.silence_s(wall), None if gcs is None else wall - gcs, self.clock.lockstep, gone)

    def _report_clock(self) -> None:
        """What a new CLOCK status has to report (``PlantClock.news``: speed-up, stopping, a frame
        period this autopilot is not configured for), logged and said."""
        for level, severity, text in self.clock.news(int(round(1e6 / self.core_config.sensors.imu.rate_hz))):
            log.log(level, text)
            self.commander.say(text, severity)

    def _idle_step(self) -> None:
        self._report_clock()
        wall = time.monotonic()
        self.commander.step(self._last_t_us, None, self._link_status(wall))
        t_us = self._last_t_us
        self.server.service(lambda: self._snapshot(t_us), sim_s=t_us * 1e-6, wall_s=wall)

    def _serve(self, link: Any, pending: list) -> None:
        """One loop pass over the frames waiting now (oldest first)."""
        wall = time.monotonic()
        pass_t0 = time.perf_counter()
        self.clock.frame_arrived(wall)
        fresh = []
        for msg in pending:
            if self.plant.is_restart(msg.epoch):
                self._plant_restarted(msg.epoch)
                fresh.clear()  # frames of the old session are void
            if self.plant.begin(msg.epoch):  # the first plant, or a restarted one
                self.sim.plant_connected(link)
            last = self.plant.answered(msg)
            if last is not None:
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
        # frames that never reached this loop (queue overflow, a lossy link) are overruns too
        skipped = plan.skipped + self.plant.frames_lost_before(fresh[0])
        if skipped:
            self.stats.skipped += skipped
            self.stats.estimate_only += len(plan.estimate_only)
            for msg in plan.estimate_only:
                self.sensors.note(msg.frame)
                truth = (self.truth.decode(self.truth.by_frame.get(msg.frame.frame))
                         if self.estimator_kind == "truth" else None)
                try:
                    self.core.observe(msg.frame, truth)
                except ValueError as exc:  # truth estimator without truth for that frame
                    log.debug("estimate-only frame skipped: %s", exc)
        self._frame_step(link, plan.control, skipped, wall, pass_t0)

    def _plant_restarted(self, epoch: int) -> None:
        """A new plant epoch: estimator and controllers start afresh, the commander resets."""
        self.stats.plant_restarts += 1
        log.warning("plant restarted (epoch %08x -> %08x): re-initialising", self.plant.epoch, epoch)
        self.commander.plant_restarted()
        self._rebuild_core()
        self.sensors.forget_times()
        self.overruns.reset()

    def _frame_step(self, link: Any, msg: Any, skipped: int = 0, wall: float | None = None,
                    pass_t0: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        t0 = time.perf_counter()
        c0 = time.thread_time()
        frame = msg.frame
        self._last_t_us = frame.t_us
        self.sensors.note(frame)
        truth_raw = self.truth.payload(frame.frame)
        truth = self.truth.decode(truth_raw) if self.estimator_kind == "truth" else None
        c = self.commander
        self.core.reference = c.reference
        self.core.set_status(c.vehicle_status)  # the commander decides, the core acts
        self.core.note_skipped_frames(skipped)
        try:
            self.core.step(frame, truth)
        except ValueError as exc:  # e.g. flying on truth and no truth for this frame
            if (text := self.reports.step_error(frame.t_us, exc)) is not None:
                log.warning(text)
                self.commander.say(text[:200], Severity.WARNING)
        # The answer goes out first: the commander, the reports and the MAVLink service below run
        # while the plant integrates the next frame (in lockstep they were on the critical path).
        # A commander decision of this frame (e.g. a disarm) so reaches the rotors one frame (one
        # inner period) later, as an asynchronous commander's does on a real autopilot.
        # motors disabled: the core held (zero command); zeros also when its step could not run
        omega = np.asarray(self.core.omega_rad_s, float) if c.motors_enabled else np.zeros(4)
        link.send_command(msg, omega)
        self.plant.record(msg, omega)
        self.stats.frames += 1
        loop_status = self.overruns.record(frame.t_us, skipped, self._last_pass_s)
        sensors = self.core.sensor_health(self.sensors.health(frame.t_us))  # process view + EKF + limits
        log_csv = self._csv is not None and frame.frame % 5 == 0 and self.core.nav is not None
        log_ref = self.core.reference_m if log_csv else None  # before the commander updates its trajectory
        c.step(frame.t_us, self.core.nav, self._link_status(wall), sensors,
               thrust_ratio=self.core.thrust_ratio, loop=loop_status)
        for text, severity in self.reports.estimator_gaps(self.estimator.imu_gap_counts(), frame.t_us):
            self.commander.say(text, severity)
        self._report_clock()
        # (arming needs nothing here: the core restarts its controllers from the spool-up thrust
        # when the motors are released, FlightCore.restart_controllers)
        if not c.armed and self._was_armed and self._rebuild_pending:
            self._rebuild_core()
        self._was_armed = c.armed
        if not c.motors_enabled:
            self.core.cut_motors()  # what the estimator will see as commanded from the next frame on
        # the snapshot is built only if a message arrived or telemetry is due (most frames: not)
        self.server.service(lambda: self._snapshot(frame.t_us, truth if truth is not None else
                                                   self.truth.decode(truth_raw)),
                            sim_s=frame.t_us * 1e-6, wall_s=wall)
        self.plan_publisher.maybe_publish(frame.t_us, self.core.controller_plan, link)
        end = time.perf_counter()
        self._last_pass_s = end - (t0 if pass_t0 is None else pass_t0)
        budget_s = self.core.inner_period_us * 1e-6 / max(self.clock.speedup.requested or 1.0, 1e-3)
        self.load_fraction += 0.01 * (min(self._last_pass_s / budget_s, 1.0) - self.load_fraction)
        self.stats.record_step(end - t0, time.thread_time() - c0)
        if self._mark_requested:
            self._mark_requested = False
            log.info("loop window: %s", self.stats.take_window().summary(limit=None))
        if log_csv and log_ref is not None and self._csv is not None:
            n = self.core.nav
            r = log_ref
            self._csv.write(f"{frame.t_us * 1e-6:.4f},{c.mode.name},{int(c.armed)},{int(c.landed_state)},"
                            f"{n.pos_m[0]:.4f},{n.pos_m[1]:.4f},{n.pos_m[2]:.4f},{r[0]:.4f},{r[1]:.4f},{r[2]:.4f},"
                            f"{n.vel_m_s[0]:.4f},{n.vel_m_s[1]:.4f},{n.vel_m_s[2]:.4f},{self.core.u[0]:.4f}\n")

    def _snapshot(self, t_us: int, truth: Any = None) -> Any:
        c = self.commander
        target = None
        ref = c.reference
        t = t_us * 1e-6
        if has_state(ref):  # a trajectory: position, velocity, acceleration
            st = ref.state(t)
            if st is not None:
                target = TargetSnapshot(st.pos_enu_m, st.vel_enu_m_s, st.acc_enu_m_s2, st.yaw_rad,
                                        np.asarray(self.core.attitude_ref_rad, float), float(self.core.u[0]))
        else:  # a plain reference source: position only
            target = TargetSnapshot(np.asarray(ref.preview(t, 0.0, 1)[0]), yaw_rad=ref.yaw_rad(t))
        v = self.core_config.vehicle
        if truth is None:
            truth = self.truth.decode(self.truth.latest)
        return make_snapshot(c, t_us, truth=truth, target=target,
                             position_fix_m=self.sensors.pos_fix_m, max_thrust_n=v.max_total_thrust_n,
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
