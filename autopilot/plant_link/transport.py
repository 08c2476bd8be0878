"""The plant link's zenoh transport: session configurations and the autopilot-side client.

What goes over the wire is ``docs/plant-link.md`` (normative), implemented by
:mod:`autopilot.plant_link.schema` (tables) and :mod:`autopilot.plant_link.codec` (bytes); this
module only moves those bytes: zenoh configurations for both ends (page "Transport"; built by
:mod:`autopilot.plant_link.security` from ``[link]``: direct peer link or through a router, TLS,
access control), :func:`open_link_session` (opens one, waiting for a router) and
:class:`PlantLinkClient`, the autopilot's end of the link (also used by tests and tools).
zenoh is imported only when a session is opened or a configuration is built.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from autopilot.plant_link.codec import (
    decode_clock,
    decode_sensor_frame,
    decode_truth,
    encode_rotor_command,
    encode_sim,
    peek_header,
    truth_frame,
)
from autopilot.plant_link.security import (
    LinkSecurityError,
    autopilot_endpoints,
    is_routed,
    plant_endpoints,
    session_config,
    tls_files,
)
from autopilot.plant_link.schema import (
    FLAG_HELLO,
    FLAG_RESET,
    MSG_TRUTH,
    ClockMessage,
    MalformedMessage,
    SensorMessage,
    TruthMessage,
    link_keys,
    new_epoch,
)
from autopilot.samples import RotorCommand

if TYPE_CHECKING:  # zenoh is imported only when used
    import zenoh

    from autopilot.plant_link.config import LinkConfig

__all__ = ["LinkSecurityError", "PlantLinkClient", "autopilot_endpoints", "autopilot_zenoh_config",
           "check_link_files", "open_link_session", "plant_endpoint", "plant_endpoints", "plant_zenoh_config"]

log = logging.getLogger("autopilot.plant_link")

#: A plant liveliness token lost while the plant's frames were arriving (the last one less than
#: this long ago, wall s) is a plant gone: its process ended or closed its session (zenoh
#: undeclares the token when the session's transport closes, within milliseconds of a kill). A
#: token lost after a longer silence is the lease expiry of a living but frozen plant (SIGSTOP,
#: a host stalled: zenoh's lease, 10 s by default), which stays a pause.
PLANT_GONE_MAX_SILENCE_S = 2.0
#: Routed link: how long after a token loss the client looks whether its router is still there
#: (wall s). A token that went with the router is the link lost, not the plant.
ROUTER_SETTLE_S = 0.3

# ------------------------------------------------------------------------------------------------
# Endpoints and zenoh configuration
# ------------------------------------------------------------------------------------------------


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
                       low_latency: bool = True, *, link: LinkConfig | None = None,
                       instance: int = 0) -> zenoh.Config:
    """zenoh config of the plant: a peer listening on ``listen`` (loopback by default), optionally
    also connecting to ``connect``, multicast scouting off, the low-latency transport unless
    ``low_latency`` is false (``link.low_latency``).

    With ``link`` the configuration follows ``[link]`` instead (``low_latency`` is then
    ``link.low_latency``): a client of ``link.router`` when routed, TLS and access control when
    enabled (:func:`autopilot.plant_link.security.session_config`)."""
    import zenoh

    if link is not None:
        d = session_config("plant", link, listen=listen, connect=connect, instance=instance)
    else:
        d = _zenoh_config_dict(listen, connect, None, low_latency)
    return zenoh.Config.from_json5(json.dumps(d))


def autopilot_zenoh_config(connect: Sequence[str] = ("tcp/127.0.0.1:7447",), listen: Sequence[str] = (),
                           connect_timeout_s: float | None = None, low_latency: bool = True, *,
                           link: LinkConfig | None = None, instance: int = 0) -> zenoh.Config:
    """zenoh config of the autopilot side: a peer that connects to the plant and, by default,
    listens nowhere; multicast scouting off. With ``link``: as ``[link]`` says (a client of the
    router when routed, TLS, access control), see :func:`plant_zenoh_config`.

    ``connect_timeout_s=None`` opens the session at once and keeps retrying in the background (the
    plant may start later); a number makes :func:`zenoh.open` wait that long for the connection
    and fail if no endpoint answers. (Routed: the time of one attempt, see :func:`open_link_session`.)
    """
    import zenoh

    if link is not None:
        d = session_config("autopilot", link, listen=listen, connect=connect, instance=instance,
                           connect_timeout_s=connect_timeout_s)
    else:
        d = _zenoh_config_dict(listen, connect, connect_timeout_s, low_latency)
    return zenoh.Config.from_json5(json.dumps(d))


def check_link_files(link: LinkConfig, role: str, instance: int | None = None) -> None:
    """Raise :class:`LinkSecurityError` (naming the key) if TLS is on and a certificate or key
    file of ``role`` does not exist (the path templates resolved for this role and instance)."""
    if not link.tls.enabled:
        return
    for key, path in tls_files(link.tls, role, instance).items():
        if not os.path.isfile(path):
            raise LinkSecurityError(f"key '{key}': file {path!r} (for {role}"
                                    f"{'' if instance is None or role == 'router' else f' {instance}'}) does not exist",
                                    key=key)


def open_link_session(config: dict, *, stop_requested: Callable[[], bool] | None = None,
                      what: str = "plant link") -> zenoh.Session:
    """Open a zenoh session from a :func:`~autopilot.plant_link.security.session_config` dict.

    A peer opens at once (it retries its connections in the background). A client (routed) can
    only open once its router answers, so each attempt waits ``connect.timeout_ms`` and, while
    ``stop_requested`` is given and false, the next attempt follows (either side may start
    before the router; a signal stops the wait within one attempt). Without ``stop_requested`` a
    client makes one attempt. Raises ``zenoh.ZError`` when it gives up, ``InterruptedError`` when
    stopped while waiting.
    """
    import zenoh

    text = json.dumps(config)
    if config.get("mode") != "client" or stop_requested is None:
        return zenoh.open(zenoh.Config.from_json5(text))
    attempt, t0 = 0, time.monotonic()
    while True:
        t_try = time.monotonic()
        try:
            return zenoh.open(zenoh.Config.from_json5(text))
        except zenoh.ZError as exc:
            if time.monotonic() - t_try < 0.2:
                time.sleep(0.5)  # an attempt that failed at once (e.g. bad address): do not spin
            attempt += 1
            if attempt == 1 or attempt % 10 == 0:
                log.warning("%s: router %s not reachable yet (%s); retrying (%.0f s so far)", what,
                            ", ".join(config["connect"]["endpoints"]), str(exc).split(" at ")[0], time.monotonic() - t0)
        if stop_requested():
            raise InterruptedError(f"{what}: stopped while waiting for the router")


# ------------------------------------------------------------------------------------------------
# Autopilot-side client
# ------------------------------------------------------------------------------------------------


class PlantLinkClient:
    """The autopilot end of the link (also used by tests and tools).

    Opens a zenoh peer session, subscribes to the sensor frames (and optionally truth and clock)
    of one instance, and publishes rotor commands and SIM settings (:meth:`send_sim`). Received
    sensor frames go to ``on_sensors`` (called in a zenoh thread) if given, else into the bounded
    queue :attr:`sensors` (oldest dropped when full). Malformed messages are dropped, logged and
    counted in :attr:`malformed`.

    ``on_truth_raw`` (instead of ``on_truth``): called with ``(frame, payload bytes)`` of each
    truth message whose header is valid, without decoding the body; the receiver decodes only
    the samples it uses, with :meth:`decode_truth_payload` (the autopilot needs truth only for
    SIM_STATE telemetry unless it flies on truth, so this keeps ~30 us per frame of decoding
    off a thread that competes with the control loop).

    ``link`` (a ``[link]`` configuration) makes the session follow it: a client of
    ``link.router`` when routed (``open`` then waits for the router, retrying while
    ``stop_requested`` is given and false), TLS with this instance's ``autopilot-<I>``
    certificate, access control on a direct link (``autopilot/plant_link/security.py``). Without
    it the session is the plain loopback peer of ``low_latency``.

    ``watch_plant`` (default on): watch the plant's zenoh liveliness token (``<prefix>/<I>/alive``,
    ``docs/plant-link.md`` "Plant liveliness"). :attr:`plant_gone` turns true when the token goes
    while the plant's frames were still arriving (:data:`PLANT_GONE_MAX_SILENCE_S`) and, routed,
    the router is still connected: the plant process ended. A plant that declares no token
    (e.g. an outside simulator) is never "gone": only its silence counts, as before.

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
        link: LinkConfig | None = None,
        stop_requested: Callable[[], bool] | None = None,
        watch_plant: bool = True,
    ) -> None:
        self.instance = int(instance)
        self.keys = link_keys(key_prefix, instance)
        self.epoch = epoch if epoch is not None else new_epoch()
        self._connect = list(connect)
        self._listen = list(listen)
        self._connect_timeout_s = connect_timeout_s
        self._low_latency = bool(low_latency)
        self._link = link                  # [link]: router, TLS, access control (None: plain peer)
        self._stop_requested = stop_requested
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
        self._watch_plant = bool(watch_plant)
        #: the plant's liveliness token: None never seen (a plant without one), True present, False gone
        self.plant_alive: bool | None = None
        self._last_sensor_wall: float | None = None  # monotonic time of the last sensor sample
        self._token_lost_wall: float | None = None   # the token went while frames were arriving
        self._gone = False                           # ... and that was confirmed (plant_gone)
        self._lock = threading.Lock()
        self._session = None
        self._publisher = None
        self._sim_publisher = None
        self._plan_publisher = None
        self._subs: list = []

    # -- lifetime -------------------------------------------------------------------------------
    def open(self) -> "PlantLinkClient":
        import zenoh

        if self._link is None:
            self._session = zenoh.open(autopilot_zenoh_config(self._connect, self._listen, self._connect_timeout_s,
                                                              self._low_latency))
        else:
            check_link_files(self._link, "autopilot", self.instance)
            cfg = session_config("autopilot", self._link, listen=self._listen, connect=self._connect,
                                 instance=self.instance, connect_timeout_s=self._connect_timeout_s)
            self._session = open_link_session(cfg, stop_requested=self._stop_requested)
        self._publisher = self._session.declare_publisher(
            self.keys.command, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        # SIM settings are rare and must not be lost: reliable, blocking, like commands.
        self._sim_publisher = self._session.declare_publisher(
            self.keys.sim, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        # the controller plan is telemetry: never block the control loop for it (dropped under
        # congestion), not express (batched with whatever goes out anyway)
        self._plan_publisher = self._session.declare_publisher(
            self.keys.plan, congestion_control=zenoh.CongestionControl.DROP, express=False)
        self._subs.append(self._session.declare_subscriber(self.keys.sensors, self._sensor_cb))
        if self._subscribe_truth:
            self._subs.append(self._session.declare_subscriber(self.keys.truth, self._truth_cb))
        if self._subscribe_clock:
            self._subs.append(self._session.declare_subscriber(self.keys.clock, self._clock_cb))
        if self._watch_plant:
            self._subs.append(self._session.liveliness().declare_subscriber(self.keys.alive, self._alive_cb,
                                                                            history=True))
        return self

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None
                self._publisher = None
                self._sim_publisher = None
                self._plan_publisher = None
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
        self._last_sensor_wall = time.monotonic()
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
            self._on_truth_raw(truth_frame(data), data)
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

    def _alive_cb(self, sample) -> None:
        import zenoh

        now = time.monotonic()
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if self.plant_alive is not True:
                    log.info("plant link: the plant's liveliness token %s is present", self.keys.alive)
                self.plant_alive, self._token_lost_wall, self._gone = True, None, False
                return
            self.plant_alive = False
            last = self._last_sensor_wall
            silence = math.inf if last is None else now - last
            if silence < PLANT_GONE_MAX_SILENCE_S:
                log.warning("plant link: the plant's liveliness token is gone (its session ended, "
                            "last frame %.2f s ago)", silence)
                self._token_lost_wall = now
            else:
                log.warning("plant link: the plant's liveliness token is gone after %.1f s without frames "
                            "(a lease expiry: a stopped plant or host, still taken as a pause)", silence)

    @property
    def plant_gone(self) -> bool:
        """The plant's liveliness token went away while its frames were arriving (and, routed, the
        router is still connected): the plant process is gone, not paused. False while the token
        was never seen (a plant that declares none), while it is present, and after it came back."""
        with self._lock:
            lost = self._token_lost_wall
            if lost is None:
                return False
            if self._gone:
                return True
            if self._link is not None and is_routed(self._link):
                if time.monotonic() - lost < ROUTER_SETTLE_S:
                    return False
                session = self._session
                try:
                    routers = list(session.info.routers_zid()) if session is not None else []
                except Exception as exc:  # pragma: no cover - cannot tell: take the plant as gone
                    log.debug("plant link: routers_zid: %s", exc)
                    routers = [None]
                if not routers:
                    log.warning("plant link: the plant's liveliness token went with the router: "
                                "the link is lost, the plant not known gone")
                    self._token_lost_wall = None
                    return False
            self._gone = True
            return True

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

    def send_sim(self, name: str, value: float) -> None:
        """Publish one SIM setting (``docs/failures.md``: e.g. ``send_sim("SIM_WIND_SPD", 5.0)``,
        m/s) on ``<prefix>/<I>/sim``; the plant applies it at its next frame.

        Raises:
            ValueError: unknown name, or a value the plant would reject (not finite, out of the
                setting's range, a fraction for an integer setting); nothing is sent.
            RuntimeError: the client is not open.
        """
        payload = encode_sim(name, value, instance=self.instance, epoch=self.epoch)
        self.publish_sim_raw(payload)

    def publish_sim_raw(self, payload: bytes) -> None:
        """Publish bytes on the sim key as they are (tests use this for rejected settings)."""
        if self._sim_publisher is None:
            raise RuntimeError("PlantLinkClient is not open")
        self._sim_publisher.put(payload)

    def publish_plan(self, payload: bytes) -> None:
        """Publish an encoded controller plan (``autopilot.control.plan_codec``) on
        ``<prefix>/<I>/plan``; dropped, not queued, when the session is congested."""
        if self._plan_publisher is None:
            raise RuntimeError("PlantLinkClient is not open")
        self._plan_publisher.put(payload)

    def publish_raw(self, payload: bytes) -> None:
        """Publish bytes on the command key as they are (tests use this for malformed messages)."""
        if self._publisher is None:
            raise RuntimeError("PlantLinkClient is not open")
        self._publisher.put(payload)
