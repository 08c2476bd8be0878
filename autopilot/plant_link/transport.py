"""The plant link's zenoh transport: session configurations and the autopilot-side client.

What goes over the wire is ``docs/plant-link.md`` (normative), implemented by
:mod:`autopilot.plant_link.schema` (tables) and :mod:`autopilot.plant_link.codec` (bytes); this
module only moves those bytes: zenoh peer configurations for both ends (page "Transport") and
:class:`PlantLinkClient`, the autopilot's end of the link (also used by tests and tools).
zenoh is imported only when a session is opened or a configuration is built.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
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

log = logging.getLogger("autopilot.plant_link")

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
                       low_latency: bool = True) -> zenoh.Config:
    """zenoh config of the plant: a peer listening on ``listen`` (loopback by default), optionally
    also connecting to ``connect`` (e.g. a router), multicast scouting off, the low-latency
    transport unless ``low_latency`` is false (``link.low_latency``)."""
    import zenoh

    return zenoh.Config.from_json5(json.dumps(_zenoh_config_dict(listen, connect, None, low_latency)))


def autopilot_zenoh_config(connect: Sequence[str] = ("tcp/127.0.0.1:7447",), listen: Sequence[str] = (),
                           connect_timeout_s: float | None = None, low_latency: bool = True) -> zenoh.Config:
    """zenoh config of the autopilot side: a peer that connects to the plant (or a router) and,
    by default, listens nowhere; multicast scouting off.

    ``connect_timeout_s=None`` opens the session at once and keeps retrying in the background (the
    plant may start later); a number makes :func:`zenoh.open` wait that long for the connection
    and fail if no endpoint answers.
    """
    import zenoh

    return zenoh.Config.from_json5(json.dumps(_zenoh_config_dict(listen, connect, connect_timeout_s, low_latency)))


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
    ) -> None:
        self.instance = int(instance)
        self.keys = link_keys(key_prefix, instance)
        self.epoch = epoch if epoch is not None else new_epoch()
        self._connect = list(connect)
        self._listen = list(listen)
        self._connect_timeout_s = connect_timeout_s
        self._low_latency = bool(low_latency)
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
        self._lock = threading.Lock()
        self._session = None
        self._publisher = None
        self._sim_publisher = None
        self._subs: list = []

    # -- lifetime -------------------------------------------------------------------------------
    def open(self) -> "PlantLinkClient":
        import zenoh

        self._session = zenoh.open(autopilot_zenoh_config(self._connect, self._listen, self._connect_timeout_s,
                                                          self._low_latency))
        self._publisher = self._session.declare_publisher(
            self.keys.command, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        # SIM settings are rare and must not be lost: reliable, blocking, like commands.
        self._sim_publisher = self._session.declare_publisher(
            self.keys.sim, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        self._subs.append(self._session.declare_subscriber(self.keys.sensors, self._sensor_cb))
        if self._subscribe_truth:
            self._subs.append(self._session.declare_subscriber(self.keys.truth, self._truth_cb))
        if self._subscribe_clock:
            self._subs.append(self._session.declare_subscriber(self.keys.clock, self._clock_cb))
        return self

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None
                self._publisher = None
                self._sim_publisher = None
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

    def publish_raw(self, payload: bytes) -> None:
        """Publish bytes on the command key as they are (tests use this for malformed messages)."""
        if self._publisher is None:
            raise RuntimeError("PlantLinkClient is not open")
        self._publisher.put(payload)
