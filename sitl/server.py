"""The ``sitl`` plant process: a :class:`sitl.plant.Plant` served over the zenoh plant link.

Implements the plant side of ``docs/plant-link.md``: publishes one sensor frame (and truth) per
frame on ``<prefix>/<I>/sensors`` (``/truth``), takes rotor commands from ``<prefix>/<I>/command``,
publishes the clock/status on ``<prefix>/<I>/clock``, and owns simulated time in one of two modes
(as PX4 and ArduPilot SITL):

- lockstep (the default): frame k is published and the plant advances only when a command
  answering frame k of the current plant epoch arrives; frame k is re-published every
  ``link.lockstep_resend_s`` (wall clock) while unanswered; commands for any other frame or epoch
  are ignored and counted. No frame is ever skipped. With ``speedup`` N > 0 it is paced: frame
  k+1 is published no earlier than ``t0 + t_sim(k+1) / N`` of wall clock (so simulated time runs
  at most N x wall clock; when the peer or the CPU is slower the run is just slower, and a lag
  of more than ``PACED_MAX_LAG_S`` re-anchors ``t0`` instead of catching up in a burst).
  ``speedup`` None (or 0): unpaced, as fast as the answers come.
- free-running (``lockstep=False``): the plant advances at ``speedup`` x wall clock, holding the
  last accepted command; when no command has been accepted for ``link.command_timeout_s`` of
  simulated time the motors are cut (commanded to 0 rad/s), as an ESC would.

Threads: in free-running mode commands are received in a zenoh thread, queued as raw bytes, and
decoded and applied in the main loop. In lockstep mode (latency bound) the zenoh callback thread
decodes the command, steps the plant and, when the next frame is due already (always when
unpaced), publishes it itself, under ``_lock``; a frame that is not due yet is handed to the
main thread, which sleeps until its due time and publishes it (so pacing adds no latency when
the plant is behind, and never blocks zenoh's callback thread). The main thread also re-sends
unanswered frames, publishes the clock and watches for the stop request. Either way plant and
counter state is touched by one thread at a time.

The achieved speed-up (simulated / wall time) is measured over each 1 s clock interval and
published in CLOCK (``achieved_speedup``, with the requested one in ``speedup``); the status
log line every 5 s prints both.

Plant faults: a frame that cannot be encoded (a non-finite plant state: the link forbids NaN and
infinity) or an unexpected error while handling a command stops the server loudly: an error log
line naming the frame and the field, a last CLOCK with state stopping, exit code 1. The previous
frame is never re-sent after it (that would stall the run silently: its answers would count as
duplicates for ever).

SIM settings (``docs/failures.md``, message SIM on ``<prefix>/<I>/sim``): each one is decoded and
checked (:func:`autopilot.plant_link.sim_settings.validate`) and handed to the plant
(:meth:`sitl.plant.Plant.set_sim`) in the thread and under the lock that steps the plant (the
zenoh callback thread in lockstep, the main loop when free-running), so it takes effect at the
plant's next frame; the truth log's ``sim_event`` column names it on that frame. A malformed SIM
message, an unknown name or a value out of range is logged, counted in ``malformed`` (CLOCK; the
log line and the status line say which) and never applied; the plant goes on.

The codec is the plant link's (``autopilot.plant_link``, generated from its field tables), so
the wire format is described once in the project. Pacing and the achieved speed-up are
:mod:`sitl.pacing`'s, which commands are accepted and the counters :mod:`sitl.command_filter`'s.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from autopilot import plant_link as pl
from autopilot.plant_link import codegen
from autopilot.plant_link.security import plant_endpoints, session_config
from autopilot.plant_link.transport import open_link_session
from sitl.command_filter import LinkCounters, classify
from sitl.pacing import PACED_MAX_LAG_S, LockstepPacing, SpeedupMeter

if TYPE_CHECKING:  # the composed configuration (autopilot/configuration): its type only
    from autopilot.configuration import Config

log = logging.getLogger("sitl")

# The per-frame codec: generated from the plant link's field tables (autopilot/plant_link/
# schema.py), like the link's public encoders and decoders, so the wire format is described once
# in the project. These variants take positional arguments in the order this module (and the
# benchmark) calls them: no keyword passing and no wrapper call, 250 times per simulated second.
decode_command_fast = codegen.make_decoder(pl.COMMAND_LAYOUT, "decode_command_fast", positional=("data", "instance"))
"""``decode_command_fast(payload, instance)``: ``pl.decode_rotor_command``, positionally."""
encode_sensor_frame_fast = codegen.make_encoder(pl.SENSORS_LAYOUT, "encode_sensor_frame_fast",
                                                positional=("frame", "instance", "epoch"))
"""``encode_sensor_frame_fast(frame, instance, epoch)``: ``pl.encode_sensor_frame``, positionally."""
encode_truth_fast = codegen.make_flat_encoder(pl.TRUTH_LAYOUT, "encode_truth_fast",
                                              positional=("values", "t_us", "on_ground", "frame", "instance", "epoch"))
"""``encode_truth_fast(values, t_us, on_ground, frame, instance, epoch)``: TRUTH from
:meth:`sitl.plant.Plant.truth_values` (``pl.encode_truth_values``, positionally)."""

_STOP = object()  # sentinel put in the command queue to wake the main loop


class _SimPayload(bytes):
    """A SIM message's bytes in the command queue (free-running: handled by the main loop)."""


class PlantServer:
    """Serve one plant instance over zenoh until stopped, ``duration_s`` is reached or an error.

    Args:
        config: the run's configuration (``link`` section used here).
        plant: a :class:`sitl.plant.Plant` (or anything with its API).
        instance: vehicle instance number (key prefix ``<prefix>/<instance>``).
        lockstep: lockstep mode if true (the default), else free-running at ``speedup``.
        speedup: lockstep: pace simulated time to at most this multiple of wall clock (None or
            0: unpaced); free-running: the multiple of wall clock it runs at (> 0).
        listen / connect: zenoh endpoints of the plant's peer session.
        truth_log: optional :class:`sitl.truth_log.TruthLogWriter` (one row per frame).
        duration_s: stop after this much simulated time (None: run until signalled).
    """

    STATUS_LOG_INTERVAL_S = 5.0
    CLOCK_INTERVAL_S = 1.0
    PACED_MAX_LAG_S = PACED_MAX_LAG_S

    def __init__(self, config: Config, plant, *, instance: int = 0, lockstep: bool = True,
                 speedup: float | None = 1.0, listen: list[str] | None = None, connect: list[str] | None = None,
                 truth_log=None, duration_s: float | None = None) -> None:
        self.config = config
        self.link = config.link
        self.plant = plant
        self.instance = int(instance)
        self.lockstep = bool(lockstep)
        self.speedup = float(speedup or 0.0)  # requested; 0 = unpaced (lockstep only)
        if not self.lockstep and not self.speedup > 0:
            raise ValueError(f"free-running needs a speed-up > 0, got {speedup!r}")
        if not self.speedup >= 0:
            raise ValueError(f"speed-up must be >= 0 (0: unpaced), got {speedup!r}")
        self._pacing = LockstepPacing(self.speedup if self.lockstep else 0.0)
        self._pending = None          # paced lockstep: (frame, due wall time) waiting for the main thread
        self._wake = threading.Event()
        # Achieved speed-up, measured over each clock interval (and each status line's).
        self.achieved_speedup = 0.0
        self._clock_rate = SpeedupMeter()
        self._status_rate = SpeedupMeter()
        # direct link: listen on the default endpoint; routed (link.router): connect to the router
        self.listen, self.connect = plant_endpoints(self.link, self.instance, listen, connect or [])
        self.truth_log = truth_log
        self.duration_us = None if duration_s is None else int(round(duration_s * 1e6))
        self.keys = pl.link_keys(self.link.key_prefix, self.instance)
        self.epoch = pl.new_epoch()
        self.counters = LinkCounters()
        self.peer_epoch = 0
        self.state = pl.PlantState.STARTING
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._session = None
        self._alive_token = None      # the plant's liveliness token (keys.alive), set in _open
        self._pubs: dict = {}
        self._publish_truth = bool(self.link.publish_truth)
        self._put_sensors = self._put_truth = None  # bound publisher.put methods, set in _open
        self._frame = None            # current SensorFrame (paced lockstep: possibly not due yet)
        self._published = None        # last published SensorFrame
        self._frame_bytes = b""       # its encoding (re-published as is)
        self.fault: str | None = None  # set on a plant fault (the server stops, run() returns 1)
        self._last_clock = 0.0
        self._last_status = 0.0
        self._lock = threading.Lock()
        self._direct = False          # lockstep: commands handled in the zenoh callback thread
        self._closing = False

    # -- control --------------------------------------------------------------------------------
    def request_stop(self, reason: str = "") -> None:
        if not self._stop.is_set():
            if reason:
                log.info("stop requested (%s)", reason)
            self._stop.set()
            self._wake.set()
            self._commands.put(_STOP)

    @property
    def mode(self) -> pl.Mode:
        return pl.Mode.LOCKSTEP if self.lockstep else pl.Mode.FREE_RUNNING

    def mode_text(self) -> str:
        if not self.lockstep:
            return f"free-running x{self.speedup:g}"
        return f"lockstep paced x{self.speedup:g}" if self.speedup > 0 else "lockstep unpaced (max)"

    # -- zenoh ----------------------------------------------------------------------------------
    def _open(self) -> None:
        import zenoh

        cfg = session_config("plant", self.link, listen=self.listen, connect=self.connect, instance=self.instance)
        log.info("zenoh %s: listen %s, connect %s, multicast scouting off%s%s", cfg["mode"], self.listen,
                 self.connect or "[]", ", TLS" if self.link.tls.enabled else "",
                 ", access control" if "access_control" in cfg else "")
        self._session = open_link_session(cfg, stop_requested=self._stop.is_set, what="plant link")
        # Lockstep waits for answers anyway, so never drop; free-running must not stall on a slow peer.
        cc = zenoh.CongestionControl.BLOCK if self.lockstep else zenoh.CongestionControl.DROP
        for name in ("sensors", "truth", "clock"):
            self._pubs[name] = self._session.declare_publisher(getattr(self.keys, name), congestion_control=cc,
                                                               express=True)
        self._put_sensors = self._pubs["sensors"].put
        self._put_truth = self._pubs["truth"].put
        self._cmd_sub = self._session.declare_subscriber(self.keys.command, self._on_command_sample)
        self._sim_sub = self._session.declare_subscriber(self.keys.sim, self._on_sim_sample)
        # Liveliness: the token lives as long as this session; the autopilot sees it go at once
        # when this process dies or closes the link, and so tells a dead plant from a paused one.
        self._alive_token = self._session.liveliness().declare_token(self.keys.alive)
        try:
            self._matching = self._pubs["sensors"].declare_matching_listener(self._on_matching)
        except Exception:  # pragma: no cover - optional diagnostics
            self._matching = None
        log.info("keys: %s (out), %s (in), %s, %s, %s (in), %s (liveliness token)", self.keys.sensors,
                 self.keys.command, self.keys.truth, self.keys.clock, self.keys.sim, self.keys.alive)

    def _on_command_sample(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if self._direct:
            with self._lock:
                if self._direct and not self._stop.is_set():
                    try:
                        self._lockstep_command(payload)
                    except Exception as exc:
                        # zenoh would swallow it and the plant would stall at this frame with
                        # no error: stop loudly instead (malformed input never gets here).
                        log.exception("error handling a command in lockstep")
                        self._plant_fault(self._frame, f"{type(exc).__name__}: {exc}")
                    return
            if self._closing or self._stop.is_set():
                return
        self._commands.put(payload)

    def _on_sim_sample(self, sample) -> None:
        payload = _SimPayload(sample.payload.to_bytes())
        if self._direct:
            with self._lock:   # the plant is stepped under this lock in lockstep
                if self._direct and not self._stop.is_set():
                    try:
                        self._handle_sim(payload)
                    except Exception:  # never let a setting stop the plant: log, count, go on
                        log.exception("error handling a SIM message")
                    return
            if self._closing or self._stop.is_set():
                return
        self._commands.put(payload)

    def _handle_sim(self, payload: bytes) -> None:
        """Decode and check one SIM message and queue it in the plant for its next frame;
        malformed or refused ones are logged and counted (``malformed``), never applied."""
        c = self.counters
        try:
            msg = pl.decode_sim(payload, instance=self.instance)
        except pl.MalformedMessage as exc:
            n = c.count_malformed(type(exc).__name__)
            log.error("dropped malformed sim message (%d malformed so far): %s", n, exc)
            return
        name, value = msg.setting.name, msg.setting.value
        set_sim = getattr(self.plant, "set_sim", None)
        why = set_sim(name, value) if set_sim is not None else "this plant has no SIM settings"
        if why is not None:
            c.count_malformed("SimRejected")
            c.sim_rejected += 1
            log.error("rejected SIM setting %s=%r from epoch %08x (%d rejected): %s", name, value, msg.epoch,
                      c.sim_rejected, why)
            return
        c.sim_settings += 1
        log.info("SIM %s=%r from epoch %08x: takes effect at frame %d", name, value, msg.epoch, self.plant.frame + 1)

    def _on_matching(self, status) -> None:
        if status.matching:
            log.info("peer connected: a subscriber to %s appeared", self.keys.sensors)
        else:
            log.info("peer disconnected: no subscriber to %s any more", self.keys.sensors)

    def _close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            except Exception as exc:  # pragma: no cover
                log.warning("closing zenoh session: %s", exc)
            self._session = None
            log.info("zenoh session closed")

    # -- publishing -----------------------------------------------------------------------------
    def _publish_frame(self, frame) -> bool:
        """Encode and publish ``frame`` and its truth; False (and the server stopping) on a plant
        fault, i.e. a frame that cannot be encoded (a non-finite plant state)."""
        try:
            data = encode_sensor_frame_fast(frame, self.instance, self.epoch)
        except ValueError as exc:  # NonFiniteValue (or a wrong shape): never publish it
            self._plant_fault(frame, f"{exc} (frame not published)")
            return False
        # Only a frame that encoded becomes the current one: re-sends repeat these bytes and
        # commands are classified against it.
        self._frame = self._published = frame
        self._frame_bytes = data
        self._put_sensors(data)
        # Truth only when someone needs it (publish_truth or the truth log).
        if self._publish_truth:
            plant = self.plant
            try:
                truth = encode_truth_fast(plant.truth_values(), plant.t_us, plant.on_ground, frame.frame,
                                          self.instance, self.epoch)
            except ValueError as exc:
                self._plant_fault(frame, f"{exc} (its sensor frame went out, its truth did not)")
                return False
            self._put_truth(truth)
        if self.truth_log is not None:
            self.truth_log.write(self.plant.truth(), sim_event=getattr(self.plant, "sim_event", ""))
        return True

    def _plant_fault(self, frame, reason: str) -> None:
        """The plant produced something it cannot publish (docs/plant-link.md "The sitl process",
        plant faults): stop serving instead of re-sending the previous frame for ever (the
        autopilot would take its answers for duplicates and the run would stall silently). The
        last CLOCK says stopping, the process exits with code 1, the autopilot sees the link lost."""
        if self.fault is None:
            where = "" if frame is None else f" at frame {frame.frame} (t={frame.t_us / 1e6:.3f} s)"
            self.fault = f"plant fault{where}: {reason}"
            log.error("%s; stopping: last published frame %d, exit code 1", self.fault,
                      -1 if self._published is None else self._published.frame)
        self.request_stop("plant fault")

    def _republish(self) -> None:
        if self.fault is None:  # never re-send the frame before a fault as if nothing happened
            self._pubs["sensors"].put(self._frame_bytes)

    def clock_status(self) -> pl.ClockStatus:
        c = self.counters
        shown = self._published  # "the last one published" (paced lockstep may have computed the next)
        frame, t_us = (self.plant.frame, self.plant.t_us) if shown is None else (shown.frame, shown.t_us)
        return pl.ClockStatus(
            frame=frame, t_us=t_us, frame_period_us=self.plant.frame_period_us,
            mode=self.mode, state=self.state, speedup=self.speedup,
            peer_epoch=self.peer_epoch, commands_accepted=c.commands_accepted, commands_ignored=c.ignored,
            malformed=c.malformed, resends=c.resends, motor_cuts=c.motor_cuts, restarts=c.restarts,
            plant_rejected_commands=int(getattr(self.plant, "rejected_commands", 0)),
            achieved_speedup=min(self.achieved_speedup, 1e30),
        )

    def _publish_clock(self) -> None:
        self._pubs["clock"].put(pl.encode_clock(self.clock_status(), instance=self.instance, epoch=self.epoch))
        self._last_clock = time.monotonic()

    def _restart_rate(self, now: float) -> None:
        """Start the achieved-speed-up measurement intervals afresh (start, reset)."""
        self._clock_rate.restart(now, self.plant.t_us)
        self._status_rate.restart(now, self.plant.t_us)

    def _housekeeping(self, now: float) -> None:
        if now - self._last_clock >= self.CLOCK_INTERVAL_S:
            achieved, _ = self._clock_rate.lap(now, self.plant.t_us)
            if achieved is not None:
                self.achieved_speedup = achieved
            self._publish_clock()
            if self.truth_log is not None:
                self.truth_log.flush()
        if now - self._last_status >= self.STATUS_LOG_INTERVAL_S:
            self._last_status = now
            t_us = self.plant.t_us
            achieved, dt = self._status_rate.lap(now, t_us)
            achieved = achieved or 0.0
            requested = f"x{self.speedup:g}" if self.speedup > 0 else "unpaced"
            log.info("frame %d t=%.3f s speed-up requested %s achieved x%.2f (last %.0f s) %s", self.plant.frame,
                     t_us / 1e6, requested, achieved, dt, self.counters.summary())

    # -- commands -------------------------------------------------------------------------------
    def _decode(self, payload: bytes) -> pl.CommandMessage | None:
        try:
            return decode_command_fast(payload, self.instance)
        except pl.MalformedMessage as exc:
            n = self.counters.count_malformed(type(exc).__name__)
            log.error("dropped malformed command (%d so far): %s", n, exc)
            return None

    def _note_peer(self, msg: pl.CommandMessage) -> None:
        if msg.epoch != self.peer_epoch:
            if self.peer_epoch == 0:
                log.info("autopilot connected (epoch %08x), first command answers frame %d", msg.epoch,
                         msg.command.frame)
            else:
                self.counters.peer_restarts += 1
                log.warning("autopilot restarted: epoch %08x -> %08x", self.peer_epoch, msg.epoch)
            self.peer_epoch = msg.epoch

    def _handle_control_flags(self, msg: pl.CommandMessage) -> bool:
        """HELLO/RESET handling; True if the message was a control message (consumed)."""
        if msg.flags & pl.FLAG_RESET:
            if msg.plant_epoch != self.epoch:
                self.counters.wrong_epoch += 1
                log.warning("ignored reset request for plant epoch %08x (current %08x)", msg.plant_epoch, self.epoch)
                return True
            self._note_peer(msg)
            self._reset()
            return True
        if msg.flags & pl.FLAG_HELLO:
            self.counters.hellos += 1
            self._note_peer(msg)
            if self._pending is None:
                log.info("hello from autopilot epoch %08x: re-publishing frame %d", msg.epoch, self._frame.frame)
                self._republish()
            else:  # paced lockstep: the next frame goes out at its due time anyway
                log.info("hello from autopilot epoch %08x: frame %d goes out when due", msg.epoch,
                         self._frame.frame)
            self._publish_clock()
            return True
        return False

    def _reset(self) -> None:
        old = self.epoch
        self._pending = None
        self.plant.reset()
        self.epoch = pl.new_epoch()
        self.counters.restarts += 1
        self.state = pl.PlantState.STARTING
        log.warning("plant reset on request: epoch %08x -> %08x, frame 0", old, self.epoch)
        self._on_reset()
        self._publish_frame(self.plant.initial_frame())
        self._publish_clock()

    def _on_reset(self) -> None:
        self._last_pub = now = time.monotonic()
        self._pacing.restart(now)  # frame 0 (t = 0) goes out now
        self._restart_rate(now)
        self._held = self._initial_command()
        self._last_cmd_t_us = 0
        self._last_applied = -1
        self._cut = False

    def _initial_command(self) -> np.ndarray:
        if self.config.scenario.initial.rotors_spinning:
            return np.full(4, float(self.plant.vehicle.omega_hover_rad_s))
        return np.zeros(4)

    # -- main loops -----------------------------------------------------------------------------
    def run(self) -> int:
        """Serve until stopped; returns the process exit code (0 clean stop)."""
        try:
            self._open()
        except InterruptedError as exc:  # SIGINT/SIGTERM while waiting for the router
            log.info("%s", exc)
            return 0
        try:
            self._t_start_wall = time.monotonic()
            self._last_status = self._t_start_wall
            log.info("plant epoch %08x, mode %s, frame period %d us, resend %.3f s, command timeout %.3f s (sim%s)",
                     self.epoch, self.mode_text(), self.plant.frame_period_us, self.link.lockstep_resend_s,
                     self.link.command_timeout_s, "" if not self.lockstep else ", free-running only")
            self._on_reset()
            self._publish_frame(self.plant.initial_frame())
            self._publish_clock()
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_free()
            return 1 if self.fault is not None else 0
        finally:
            self.state = pl.PlantState.STOPPING
            try:
                if self._session is not None:
                    self._publish_clock()
            except Exception:  # pragma: no cover
                pass
            if self.truth_log is not None:
                self.truth_log.close()
                log.info("truth log %s: %d rows", self.truth_log.path, self.truth_log.rows)
            log.info("stopped at frame %d t=%.3f s; %s", self.plant.frame, self.plant.t_us / 1e6,
                     self.counters.summary())
            self._close()

    def _done(self) -> bool:
        if self._stop.is_set():
            return True
        if self.duration_us is not None and self.plant.t_us >= self.duration_us:
            log.info("duration reached (t=%.3f s)", self.plant.t_us / 1e6)
            return True
        return False

    def _run_lockstep(self) -> None:
        """Lockstep: commands are handled directly in the zenoh callback thread (under
        ``self._lock``; one thread hop less per round trip); this thread publishes paced frames
        that were not due yet when computed, re-sends unanswered frames, does housekeeping and
        watches for the stop request."""
        resend_s = self.link.lockstep_resend_s
        with self._lock:
            self._direct = True
            # Commands that arrived before the switch.
            while True:
                try:
                    item = self._commands.get_nowait()
                except queue.Empty:
                    break
                if item.__class__ is _SimPayload:
                    self._handle_sim(item)
                elif item is not _STOP:
                    self._lockstep_command(item)
        try:
            while not self._done():
                self._wake.clear()
                with self._lock:
                    if self._stop.is_set():   # e.g. a plant fault in the callback thread meanwhile
                        break
                    now = time.monotonic()
                    pending = self._pending
                    if pending is not None and now >= pending[1]:
                        self._pending = None
                        self._publish_due(pending[0], now, pending[1])
                        pending = None
                    if pending is not None:
                        wait = pending[1] - now     # paced: sleep until the next frame is due
                    else:
                        wait = self._last_pub + resend_s - now
                        if wait <= 0:
                            self.counters.resends += 1
                            n = self.counters.resends
                            if n <= 3 or n % 50 == 0:
                                log.info("frame %d unanswered for %.3f s: re-publishing (%d resends)",
                                         self._frame.frame, resend_s, n)
                            self._republish()
                            self._last_pub = now
                            wait = resend_s
                    self._housekeeping(now)
                self._wake.wait(min(wait, 0.25))
        finally:
            with self._lock:
                self._direct = False
                self._closing = True

    def _accept_command(self, payload: bytes, last_applied: int):
        """Decode, handle control flags and classify one command against the current frame.

        Returns the accepted message (counted, peer noted, plant RUNNING), or None when it was
        malformed, a control-only message, or ignored (duplicate, stale, future, wrong epoch).
        """
        msg = self._decode(payload)
        if msg is None or self._handle_control_flags(msg):
            return None
        k = self._frame.frame
        reason = classify(msg, self.epoch, k, last_applied)
        if reason != "ok":
            self.counters.count_ignored(reason, msg, k)
            return None
        self._note_peer(msg)
        self.counters.commands_accepted += 1
        self.state = pl.PlantState.RUNNING
        return msg

    def _lockstep_command(self, payload: bytes) -> None:
        if self._pending is not None:
            # Frame k+1 is computed but not due yet: anything now answers frame k (or is bogus).
            msg = self._decode(payload)
            if msg is not None and not self._handle_control_flags(msg):
                k = self._frame.frame - 1          # the frame the peer has seen
                self.counters.count_ignored(classify(msg, self.epoch, k, k), msg, k)  # future, duplicate or stale
            return
        msg = self._accept_command(payload, self._frame.frame - 1)
        if msg is None:
            return
        frame = self.plant.advance(msg.command.omega_rad_s)
        if self._pacing.paced:
            now = time.monotonic()
            due = self._pacing.due(frame.t_us)
            if now < due:
                self._frame = frame       # the current frame for command classification
                self._pending = (frame, due)
                self._wake.set()          # the main thread publishes it when due
                return
            self._publish_due(frame, now, due)
        else:
            self._last_pub = time.monotonic()
            self._publish_frame(frame)
        if self.duration_us is not None and self.plant.t_us >= self.duration_us:
            self.request_stop(f"duration reached, t={self.plant.t_us / 1e6:.3f} s")

    def _publish_due(self, frame, now: float, due: float | None = None) -> None:
        """Paced lockstep: publish ``frame`` (due at ``due`` <= now); re-anchor on a large lag."""
        if due is None:
            due = self._pacing.due(frame.t_us)
        # behind by more than the bound (slow peer or CPU, or the peer was away): no burst to
        # catch up, frame t_us is due now
        lag = self._pacing.reanchor_if_late(frame.t_us, now, due)
        if lag is not None:
            if self.state == pl.PlantState.RUNNING and self.plant.frame > 1:
                self.counters.overruns += 1
                n = self.counters.overruns
                if n <= 3 or n % 100 == 0:
                    log.info("lockstep %.3f s behind x%g pacing: re-anchoring (%d overruns)", lag, self.speedup, n)
        self._last_pub = now
        self._publish_frame(frame)
        if self.duration_us is not None and self.plant.t_us >= self.duration_us:
            self.request_stop(f"duration reached, t={self.plant.t_us / 1e6:.3f} s")

    def _run_free(self) -> None:
        period_s = self.plant.frame_period_us / 1e6 / self.speedup
        timeout_us = int(round(self.link.command_timeout_s * 1e6))
        next_wall = time.monotonic() + period_s
        while not self._done():
            now = time.monotonic()
            if now < next_wall:
                try:
                    item = self._commands.get(timeout=next_wall - now)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item.__class__ is _SimPayload:
                    self._handle_sim(item)
                    continue
                if item is not None:
                    self._free_command(item)
                    continue
            # Step one frame with the held command.
            if not self._cut and self.plant.t_us - self._last_cmd_t_us >= timeout_us:
                self._cut = True
                if np.any(self._held != 0.0):
                    self.counters.motor_cuts += 1
                    log.warning("no command for %.3f s (sim): motors cut", self.link.command_timeout_s)
                else:
                    log.info("no command for %.3f s (sim): motors stay off", self.link.command_timeout_s)
                self._held = np.zeros(4)
            frame = self.plant.advance(self._held)
            self._publish_frame(frame)
            next_wall += period_s
            now = time.monotonic()
            if now - next_wall > PACED_MAX_LAG_S:
                self.counters.overruns += 1
                if self.counters.overruns <= 3 or self.counters.overruns % 100 == 0:
                    log.warning("plant %.3f s behind wall clock x%g: re-anchoring (%d overruns)", now - next_wall,
                                self.speedup, self.counters.overruns)
                next_wall = now
            self._housekeeping(now)

    def _free_command(self, payload: bytes) -> None:
        msg = self._accept_command(payload, self._last_applied)
        if msg is None:
            return
        k = self._frame.frame
        self._held = np.array(msg.command.omega_rad_s, dtype=float)
        self._last_applied = msg.command.frame
        self._last_cmd_t_us = self.plant.t_us
        if self._cut:
            self._cut = False
            log.info("commands resumed at frame %d: motors re-enabled", k)
