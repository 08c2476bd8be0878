"""The links of one vehicle's MAVLink endpoint, apart from their sockets: the channels and their
receive queues, the receive filter, the round-robin poll, the receive mute and the GCS heartbeat
tracking (:class:`MavlinkLinks`). The sockets and the I/O thread that feeds them are
:class:`~autopilot.mavlink.endpoint.MavlinkEndpoint`, a :class:`MavlinkLinks` with sockets.

Every channel (one UDP destination or peer, one TCP client) owns a ``MAVLink`` parser object
used only by the I/O thread and a separate ``MAVLink`` packer object (its own sequence numbers)
used only by the thread that sends (the control loop). Received messages go to a bounded queue
per channel (``RX_QUEUE_PER_LINK``; when full the **oldest** message is dropped and counted in
``rx_dropped``) drained round-robin over the channels with :meth:`MavlinkLinks.poll` (a flood on
one link does not starve another); a channel that closed keeps its queue until it is drained.

Receive filter (:meth:`MavlinkLinks._deliver`, in the I/O thread, before anything is queued). Bad
input never raises: bad prefix/CRC/length frames, unknown message ids, messages addressed to
another system or component, our own messages echoed back and (when ``accept_types`` is set, as
the server does) message types the vehicle does not handle are counted in :class:`EndpointStats`
and dropped. Heartbeats from ground stations (MAV_TYPE_GCS) are tracked per channel
(:meth:`MavlinkLinks.gcs_seen`).

Receive mute (the MAVLink-signal failure of ``MAV_CMD_INJECT_FAILURE``, ``docs/failures.md``):
:meth:`MavlinkLinks.mute_rx` makes the vehicle deaf for a while of wall time: every message
that arrives (and every one still queued) is dropped and counted in ``rx_muted``, before the GCS
heartbeat tracking, so :meth:`~MavlinkLinks.gcs_seen` stops advancing and the GCS-loss failsafe
runs as on a real link loss. Sending is unaffected (telemetry still goes out).

MAVLink 2 signing (``signing=`` a :class:`~autopilot.mavlink.signing.VehicleSigning`): with a
key active every frame received is checked right after the mute and before anything else looks
at it (GCS heartbeat tracking included): a dropped frame changes nothing and is counted by
reason in the signing counters (``stats.rx_signing_dropped`` counts them all). Whether a channel
accepts unsigned frames is decided when it opens (``Channel.allow_unsigned``, from its endpoint
URL and peer address). :class:`Received` carries ``signed`` (a good signature of the active key).
"""

from __future__ import annotations

import collections
import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.mavlink.signing import VehicleSigning  # noqa: E402
from autopilot.mavlink.signing_policy import Verdict  # noqa: E402

#: Received messages waiting per channel (the oldest is dropped when full): 12 service calls of
#: the server's 20 messages, i.e. ~50 ms of a flood; a ground station waits for replies.
RX_QUEUE_PER_LINK = 256


@dataclass
class EndpointStats:
    """Counters since start (read them from any thread; they are plain ints)."""

    rx_bytes: int = 0
    rx_messages: int = 0
    bad_frames: int = 0  # bad prefix, CRC, length, incompat flags (pymavlink MAVLink_bad_data)
    unknown_messages: int = 0  # valid frame, message id not in the dialect
    other_target: int = 0  # addressed to another system/component
    own_echo: int = 0  # our own system/component id (loopback or a clone)
    parse_errors: int = 0  # exceptions inside the parser (parser reset)
    rx_dropped: int = 0  # receive queue full (the oldest message dropped)
    unhandled_types: int = 0  # valid, for us, but a type the vehicle does not handle (accept_types)
    rx_paused: int = 0  # times a socket was left unread for its receive budget
    rx_muted: int = 0  # dropped while the receive side was muted (mute_rx: injected signal loss)
    tx_messages: int = 0
    tx_dropped: int = 0  # TCP backlog full or socket error
    tcp_accepted: int = 0
    tcp_closed: int = 0
    rx_signing_dropped: int = 0  # refused by the signing policy (reasons: VehicleSigning counters)


@dataclass
class Channel:
    """One conversation partner: a UDP destination/peer or one TCP client."""

    link_id: int
    name: str  # e.g. "udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760#3"
    kind: str
    sock: socket.socket | None
    parser: Any
    packer: Any
    addr: tuple[str, int] | None = None
    outbuf: bytearray = field(default_factory=bytearray)
    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: bool = True
    gcs_last_heartbeat_wall_s: float | None = None
    gcs_system: int | None = None
    last_rx_wall_s: float | None = None
    rx_messages: int = 0
    rx: collections.deque = field(default_factory=lambda: collections.deque(maxlen=RX_QUEUE_PER_LINK))
    allow_unsigned: bool = False  # signing: this link accepts unsigned frames (configuration)


@dataclass(frozen=True, slots=True)
class Received:
    link_id: int
    msg: Any
    wall_s: float
    signed: bool = False  # arrived with a good signature of the active signing key


def _new_mav(system_id: int, component_id: int) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def _target_of(msg: Any) -> tuple[int | None, int | None]:
    ts = getattr(msg, "target_system", None)
    tc = getattr(msg, "target_component", None)
    return ts, tc


class MavlinkLinks:
    """The channels of one vehicle's MAVLink endpoint and what arrives on them (module
    docstring); no sockets and no thread of its own.

    Args:
        system_id, component_id: our MAVLink identity (component 1 = MAV_COMP_ID_AUTOPILOT1).
        clock: wall clock used for receive timestamps and GCS tracking (injectable for tests).
        signing: the vehicle's MAVLink 2 signing (None: never signs, accepts unsigned).
    """

    def __init__(self, system_id: int = 1, component_id: int = 1, clock: Callable[[], float] = time.monotonic,
                 signing: VehicleSigning | None = None) -> None:
        self.signing = signing
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self.clock = clock
        self.stats = EndpointStats()
        self._channels: dict[int, Channel] = {}
        self._chan_lock = threading.Lock()
        self._next_id = 0
        self._orphans: collections.deque[Channel] = collections.deque()  # closed, messages pending
        self._poll_rr = 0
        #: message types to queue (None: all); others are counted in ``unhandled_types``
        self.accept_types: frozenset[str] | None = None
        self._gcs_last_wall_s: float | None = None
        self._muted_until = -math.inf  # wall time (self.clock) until which inbound is dropped

    # ---- public API (caller's thread) ---------------------------------------------------
    def mute_rx(self, duration_s: float) -> None:
        """Drop every inbound message for ``duration_s`` of wall time from now (``math.inf``:
        until :meth:`unmute_rx` or the process ends); messages already queued are dropped too.
        Counted in ``stats.rx_muted``; sending is unaffected."""
        self._muted_until = self.clock() + max(0.0, float(duration_s))

    def unmute_rx(self) -> None:
        """End a receive mute now."""
        self._muted_until = -math.inf

    def rx_muted(self, now: float | None = None) -> bool:
        """True while inbound messages are being dropped (:meth:`mute_rx`)."""
        return (self.clock() if now is None else now) < self._muted_until

    def poll(self, max_messages: int = 500) -> list[Received]:
        """Received messages, at most ``max_messages``, taken round-robin over the channels
        (oldest first within a channel); never blocks. While muted, whatever is queued is
        dropped (counted) and nothing is returned."""
        out: list[Received] = []
        if self.rx_muted():
            for c in list(self._orphans) + self.channels():
                n = len(c.rx)
                if n:
                    c.rx.clear()
                    self.stats.rx_muted += n
            return out
        while self._orphans and not self._orphans[0].rx:
            self._orphans.popleft()
        queues = [c.rx for c in list(self._orphans) + self.channels() if c.rx]
        if not queues:
            return out
        self._poll_rr = (self._poll_rr + 1) % len(queues)
        queues = queues[self._poll_rr:] + queues[:self._poll_rr]
        while queues and len(out) < max_messages:
            for q in list(queues):
                try:
                    out.append(q.popleft())
                except IndexError:
                    queues.remove(q)
                    continue
                if not q:
                    queues.remove(q)
                if len(out) >= max_messages:
                    break
        return out

    def pending(self) -> int:
        """Received messages waiting to be polled (all channels)."""
        return sum(len(c.rx) for c in list(self._orphans) + self.channels())

    def channels(self) -> list[Channel]:
        with self._chan_lock:
            return [c for c in self._channels.values() if c.alive]

    def channel(self, link_id: int) -> Channel | None:
        with self._chan_lock:
            return self._channels.get(link_id)

    def gcs_seen(self) -> float | None:
        """Wall time of the latest GCS heartbeat on any channel, including channels that have
        closed since (a GCS whose TCP connection dropped is a lost GCS); None if never."""
        return self._gcs_last_wall_s

    # ---- channel bookkeeping and the receive filter (I/O thread) ------------------------
    def _add_channel(self, name: str, kind: str, sock: socket.socket | None, addr: tuple[str, int] | None = None,
                     url: str | None = None) -> Channel:
        sg = self.signing
        allow = sg is not None and sg.allows_unsigned(url or name, addr)
        with self._chan_lock:
            link_id = self._next_id
            self._next_id += 1
            ch = Channel(link_id, name, kind, sock, _new_mav(self.system_id, self.component_id),
                         _new_mav(self.system_id, self.component_id), addr=addr, allow_unsigned=allow)
            self._channels[link_id] = ch
        return ch

    def _forget_channel(self, ch: Channel) -> None:
        """Mark ``ch`` closed and take it out of the table; what it received and nobody polled
        yet stays to be handled (its socket is the endpoint's to close)."""
        ch.alive = False
        with self._chan_lock:
            gone = self._channels.pop(ch.link_id, None)
        if gone is not None and ch.rx:
            self._orphans.append(ch)  # what it sent before closing is still handled

    def _deliver(self, ch: Channel, data: bytes, now: float) -> None:
        self.stats.rx_bytes += len(data)
        try:
            msgs = ch.parser.parse_buffer(data) or []
        except Exception:
            self.stats.parse_errors += 1
            ch.parser = _new_mav(self.system_id, self.component_id)
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            if mtype.startswith("UNKNOWN_"):
                self.stats.unknown_messages += 1
                continue
            src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
            if src_sys == self.system_id and src_comp == self.component_id:
                self.stats.own_echo += 1
                continue
            if now < self._muted_until:
                # injected signal loss: dropped before the GCS tracking, so gcs_seen() ages
                self.stats.rx_muted += 1
                continue
            signed = False
            sg = self.signing
            if sg is not None and sg.active:
                verdict = sg.check_message(m, ch.allow_unsigned)
                if not verdict.accepted:
                    self.stats.rx_signing_dropped += 1
                    continue
                signed = verdict is Verdict.SIGNED
            ts, tc = _target_of(m)
            if (ts not in (None, 0, self.system_id)) or (tc not in (None, 0, self.component_id, mavlink.MAV_COMP_ID_ALL)):
                if mtype != "HEARTBEAT":
                    self.stats.other_target += 1
                    continue
            accept = self.accept_types
            if accept is not None and mtype not in accept:
                self.stats.unhandled_types += 1
                continue
            ch.rx_messages += 1
            ch.last_rx_wall_s = now
            if mtype == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
                ch.gcs_last_heartbeat_wall_s = now
                ch.gcs_system = src_sys
                self._gcs_last_wall_s = now
            self.stats.rx_messages += 1
            q = ch.rx
            if len(q) >= RX_QUEUE_PER_LINK:
                self.stats.rx_dropped += 1  # the append below pushes the oldest out
            q.append(Received(ch.link_id, m, now, signed))


__all__ = ["Channel", "EndpointStats", "MavlinkLinks", "RX_QUEUE_PER_LINK", "Received"]
