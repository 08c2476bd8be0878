"""The MAVLink link of the ground-station API: one pymavlink connection and its receive loop.

One thread: every wait pumps the link (:meth:`Link.recv`), so listeners (e.g. the telemetry
recorder) see every message, and a GCS HEARTBEAT (MAV_TYPE_GCS) is sent once per second.
Messages from the target system are cached (:meth:`Link.last`); its STATUSTEXTs (chunks joined)
and MISSION_ITEM_REACHED are kept. Commands (:meth:`Link.command_long`) follow the MAVLink
command protocol: retransmission with a rising ``confirmation``, IN_PROGRESS extends the wait.

MAVLink 2 signing: :func:`add_signing_arguments` gives a tool ``--signing-key HEX`` and
``--signing-passphrase TEXT`` (hashed exactly as MAVProxy's ``signing setup``: SHA-256 of the
ASCII passphrase); :func:`signing_key` reads them back and :func:`apply_signing` sets a pymavlink
connection to sign everything it sends and to accept only frames signed with that key (and the
unsigned RADIO_STATUS a radio modem injects, as MAVProxy does). A tool adds both with::

    add_signing_arguments(ap)                                # in the parser
    v = connect(a.connect, signing_key=signing_key(a))       # everything sent is signed
"""

from __future__ import annotations

import argparse
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Self, Sequence

# The key math is the vehicle's own (stdlib only; loads nothing else of autopilot), so a passphrase
# gives the ground station exactly the key the vehicle derives from it.
from autopilot.mavlink.signing_keys import parse_hex_key, passphrase_to_key
from gcs_tools.errors import (
    CommandFailed,
    CommandTimeout,
    LinkLost,
    NoHeartbeat,
    WaitTimeout,
    mavlink,
)

#: Heartbeat types that are not vehicles (QGroundControl and mavutil ignore them).
_NON_VEHICLE_TYPES = frozenset(
    {
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_ADSB,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    }
)



@dataclass(slots=True)
class StatusText:
    """A STATUSTEXT received at wall time ``t_s`` (s since the epoch).

    MAVLink 2 splits texts over 50 characters into chunks sharing a non-zero ``id`` with rising
    ``chunk_seq``; :class:`Vehicle` joins them into one entry.
    """

    t_s: float
    severity: int
    text: str
    text_id: int = 0
    last_chunk: int = 0


Listener = Callable[[Any], None]

#: Unsigned messages a signing ground station still accepts (MAVProxy's list: radio modems).
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, 166})  # 166: ardupilotmega RADIO


def _key_arg(text: str) -> bytes:
    try:
        return parse_hex_key(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _passphrase_arg(text: str) -> bytes:
    try:
        return passphrase_to_key(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_signing_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--signing-key HEX`` / ``--signing-passphrase TEXT`` (one of them) to a tool."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--signing-key", dest="signing_key", type=_key_arg, default=None, metavar="HEX",
                   help="MAVLink 2 signing key (64 hex digits): sign everything sent, accept only signed frames")
    g.add_argument("--signing-passphrase", dest="signing_key", type=_passphrase_arg, metavar="TEXT",
                   help="MAVLink 2 signing key as a passphrase (SHA-256, as MAVProxy's 'signing setup')")


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The key :func:`add_signing_arguments` parsed (None: no signing)."""
    return getattr(args, "signing_key", None)


def signing_timestamp(unix_s: float | None = None) -> int:
    """A MAVLink signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time (now)."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - 1_420_070_400) * 100_000))


def apply_signing(conn: Any, key: bytes | None, link_id: int | None = None,
                  initial_timestamp: int | None = None) -> None:
    """Sign everything ``conn`` (a mavutil connection) sends with ``key`` and accept only frames
    signed with it (plus :data:`UNSIGNED_ACCEPTED`); ``key`` None switches signing off."""
    if key is None:
        conn.disable_signing()
        return
    if len(key) != 32:
        raise ValueError("a signing key is 32 bytes")
    conn.setup_signing(bytes(key), sign_outgoing=True,
                       allow_unsigned_callback=lambda _mav, msg_id: msg_id in UNSIGNED_ACCEPTED,
                       initial_timestamp=signing_timestamp() if initial_timestamp is None else initial_timestamp,
                       link_id=link_id)


class Link:
    """One pymavlink connection to a vehicle: receive loop, listeners, waits, commands.

    :class:`gcs_tools.vehicle.Vehicle` adds the vehicle verbs (arm, modes, takeoff, ...) and
    the mission and parameter clients; everything here is protocol plumbing any of them uses.
    """

    def __init__(self, conn: Any, conn_str: str = "", link_timeout_s: float = 5.0,
                 gcs_heartbeat_hz: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.conn = conn
        #: Seconds, monotonic: the time source of every timeout, retransmission, quiet period and
        #: heartbeat period of this link and its clients (mission, parameters). Tests inject a
        #: fake one to check timeouts without wall-clock thresholds; message timestamps
        #: (:attr:`statustexts`, :meth:`last_age_s`) stay wall time (``time.time``).
        self.clock: Callable[[], float] = clock
        self.conn_str = conn_str
        self.link_timeout_s = float(link_timeout_s)
        self.target_system: int = 0
        self.target_component: int = 0
        self.autopilot: int | None = None
        self.mav_type: int | None = None
        self._last: dict[str, Any] = {}
        self._last_t: dict[str, float] = {}
        self._rx_listeners: list[Listener] = []
        self._tx_listeners: list[Listener] = []
        self.statustexts: deque[StatusText] = deque(maxlen=200)
        self.reached: list[tuple[float, int]] = []  # (wall s, seq) of MISSION_ITEM_REACHED
        self._hb_period_s = 1.0 / gcs_heartbeat_hz if gcs_heartbeat_hz > 0 else math.inf
        self._next_hb_s = 0.0
        self._last_vehicle_hb_s: float | None = None
        self.gcs_heartbeat_enabled = gcs_heartbeat_hz > 0
        conn.mav.set_send_callback(self._on_send)

    # -- plumbing --
    def close(self) -> None:
        """Close the connection."""
        try:
            self.conn.close()
        except Exception:  # pragma: no cover - best effort
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def add_listener(self, fn: Listener, sent: bool = False) -> None:
        """Call ``fn(msg)`` for every received message (``sent=True``: every sent one)."""
        (self._tx_listeners if sent else self._rx_listeners).append(fn)

    def remove_listener(self, fn: Listener) -> None:
        """Undo :meth:`add_listener` (both directions)."""
        for lst in (self._rx_listeners, self._tx_listeners):
            while fn in lst:
                lst.remove(fn)

    def _on_send(self, msg: Any, *args: Any, **kwargs: Any) -> None:
        for fn in list(self._tx_listeners):
            fn(msg)

    def _from_target(self, msg: Any) -> bool:
        return self.target_system != 0 and msg.get_srcSystem() == self.target_system

    def _maybe_send_heartbeat(self) -> None:
        if not self.gcs_heartbeat_enabled:
            return
        now = self.clock()
        if now >= self._next_hb_s:
            self._next_hb_s = now + self._hb_period_s
            try:
                self.conn.mav.heartbeat_send(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                )
            except OSError:
                pass  # udpin before the first packet: no peer address yet

    def recv(self, timeout_s: float = 0.1) -> Any | None:
        """Receive at most one message (any source) within ``timeout_s``; dispatch it.

        Messages from the target system update the cache read by :meth:`last`; STATUSTEXT and
        MISSION_ITEM_REACHED from it are kept in :attr:`statustexts` and :attr:`reached`.
        """
        try:
            self._maybe_send_heartbeat()
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, timeout_s))
        except OSError as e:  # connection reset / refused by the peer
            raise LinkLost(f"connection to {self.conn_str or 'the vehicle'} failed: {e}") from None
        if msg is None:
            return None
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return None
        now = time.time()
        if self._from_target(msg) and not (
            mtype == "HEARTBEAT" and msg.get_srcComponent() != self.target_component
        ):  # other components' heartbeats (camera, gimbal) must not hide the autopilot's state
            self._last[mtype] = msg
            self._last_t[mtype] = now
            if mtype == "HEARTBEAT":
                self._last_vehicle_hb_s = self.clock()
            elif mtype == "STATUSTEXT":
                self._add_statustext(msg, now)
            elif mtype == "MISSION_ITEM_REACHED":
                self.reached.append((now, int(msg.seq)))
        for fn in list(self._rx_listeners):
            fn(msg)
        return msg

    def _add_statustext(self, msg: Any, now: float) -> None:
        text = str(msg.text)
        tid = int(getattr(msg, "id", 0) or 0)
        chunk = int(getattr(msg, "chunk_seq", 0) or 0)
        if tid and self.statustexts:
            last = self.statustexts[-1]
            if last.text_id == tid and chunk == last.last_chunk + 1:
                last.text += text
                last.last_chunk = chunk
                return
        self.statustexts.append(StatusText(now, int(msg.severity), text, tid, chunk))

    def pump(self, duration_s: float) -> None:
        """Receive and dispatch messages for ``duration_s`` seconds."""
        end = self.clock() + duration_s
        while (left := end - self.clock()) > 0:
            self.recv(min(left, 0.1))

    def check_link(self) -> None:
        """Raise :class:`LinkLost` if no vehicle HEARTBEAT came for ``link_timeout_s``."""
        if self._last_vehicle_hb_s is not None and (
            self.clock() - self._last_vehicle_hb_s > self.link_timeout_s
        ):
            raise LinkLost(
                f"no HEARTBEAT from system {self.target_system} for more than "
                f"{self.link_timeout_s:.0f} s on {self.conn_str}: link lost"
            )

    def last(self, mtype: str) -> Any | None:
        """Latest message of a type from the target system, or None."""
        return self._last.get(mtype)

    def last_age_s(self, mtype: str) -> float:
        """Seconds since the latest message of that type arrived (inf if never)."""
        t = self._last_t.get(mtype)
        return math.inf if t is None else time.time() - t

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str,
                 poll_s: float = 0.1) -> None:
        """Pump messages until ``predicate()`` is true; evaluated after each message.

        Raises :class:`WaitTimeout` ("timed out after N s waiting for <what>") or
        :class:`LinkLost` when the vehicle's heartbeats stop meanwhile.
        """
        end = self.clock() + timeout_s
        while True:
            if predicate():
                return
            self.check_link()
            left = end - self.clock()
            if left <= 0:
                raise WaitTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
            self.recv(min(left, poll_s))

    def wait_message(self, mtype: str | Iterable[str], timeout_s: float,
                     condition: Callable[[Any], bool] | None = None, what: str | None = None) -> Any:
        """Wait for the next message of a type (from the target) satisfying ``condition``."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        end = self.clock() + timeout_s
        while True:
            left = end - self.clock()
            if left <= 0:
                raise WaitTimeout(
                    f"timed out after {timeout_s:g} s waiting for {what or '/'.join(sorted(types))}"
                )
            m = self.recv(min(left, 0.1))
            if m is not None and m.get_type() in types and self._from_target(m):
                if condition is None or condition(m):
                    return m

    def _recv_until(self, deadline: float) -> Any | None:
        left = deadline - self.clock()
        if left <= 0:
            return None
        return self.recv(min(left, 0.1))

    # -- heartbeat --
    def wait_heartbeat(self, timeout_s: float = 10.0, target_system: int | None = None) -> Any:
        """Wait for a vehicle HEARTBEAT; remember its system/component, autopilot and type.

        GCS, gimbal, ADSB and onboard-controller heartbeats and MAV_AUTOPILOT_INVALID are
        ignored. Prefers component 1 (MAV_COMP_ID_AUTOPILOT1) when several answer.
        Raises :class:`NoHeartbeat`.
        """
        end = self.clock() + timeout_s
        while True:
            left = end - self.clock()
            if left <= 0:
                raise NoHeartbeat(
                    f"no vehicle HEARTBEAT on {self.conn_str or 'the link'} within {timeout_s:g} s "
                    "(is the vehicle running, and is the connection string right?)"
                )
            m = self.recv(min(left, 0.1))
            if m is None or m.get_type() != "HEARTBEAT":
                continue
            if m.type in _NON_VEHICLE_TYPES or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                continue
            if target_system is not None and m.get_srcSystem() != target_system:
                continue
            if self.target_system == 0 or m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                self.target_system = m.get_srcSystem()
                self.target_component = m.get_srcComponent()
                self.autopilot = int(m.autopilot)
                self.mav_type = int(m.type)
                self.conn.target_system = self.target_system
                self.conn.target_component = self.target_component
                self._last["HEARTBEAT"] = m
                self._last_t["HEARTBEAT"] = time.time()
                self._last_vehicle_hb_s = self.clock()
                return m

    # -- commands --
    def command_long(self, command: int, params: Sequence[float] = (), *, timeout_s: float = 1.0,
                     retries: int = 3, check: bool = True, in_progress_timeout_s: float = 30.0) -> Any:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns the ACK message.

        Retransmits up to ``retries`` times on silence, with ``confirmation`` rising 0, 1, 2...
        (the vehicle must not execute a repeat twice). MAV_RESULT_IN_PROGRESS extends the wait
        up to ``in_progress_timeout_s`` for the final ACK. With ``check`` a result other than
        ACCEPTED raises :class:`CommandFailed`; no ACK at all raises :class:`CommandTimeout`.
        """
        p = list(params) + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 params")
        own = self.conn.mav.srcSystem
        for confirmation in range(retries + 1):
            t_sent = time.time()
            self.conn.mav.command_long_send(self.target_system, self.target_component, command,
                                            confirmation, *p)
            deadline = self.clock() + timeout_s
            while True:
                m = self._recv_until(deadline)
                if m is None:
                    if self.clock() >= deadline:
                        break
                    continue
                if (m.get_type() != "COMMAND_ACK" or not self._from_target(m)
                        or m.command != command):
                    continue
                if getattr(m, "target_system", 0) not in (0, own):
                    continue  # an ACK for another ground station
                if m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = self.clock() + in_progress_timeout_s
                    continue
                if check and m.result != mavlink.MAV_RESULT_ACCEPTED:
                    raise CommandFailed(command, m.result, self.failure_reason(t_sent))
                return m
        raise CommandTimeout(command, None, f"no answer after {retries + 1} tries of {timeout_s:g} s")

    def _texts_since(self, t_s: float) -> str:
        """STATUSTEXTs since wall time ``t_s``: the WARNING-or-worse ones if any, else all."""
        texts = [s for s in self.statustexts if s.t_s >= t_s]
        severe = [s for s in texts if s.severity <= mavlink.MAV_SEVERITY_WARNING]
        return "; ".join(s.text for s in (severe or texts))

    def failure_reason(self, t_s: float, linger_s: float = 0.3) -> str:
        """Pump ``linger_s`` more (explanations often trail the ACK), then :meth:`_texts_since`."""
        self.pump(linger_s)
        return self._texts_since(t_s)

    def set_message_interval(self, msg_id: int, hz: float, check: bool = True) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``msg_id`` at ``hz`` (0 = disable, <0 = default).

        Returns True when accepted; with ``check`` a refusal raises :class:`CommandFailed`.
        """
        interval_us = -1.0 if hz == 0 else (0.0 if hz < 0 else 1e6 / hz)
        ack = self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us],
                                check=check)
        return ack.result == mavlink.MAV_RESULT_ACCEPTED

    def request_message(self, msg_id: int, timeout_s: float = 3.0, params: Sequence[float] = ()) -> Any:
        """MAV_CMD_REQUEST_MESSAGE: ask for one message now and return it when it arrives."""
        t0 = time.time()
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, [msg_id, *params])
        name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)
        m = self.last(name)
        if m is not None and self._last_t.get(name, 0.0) >= t0:
            return m  # arrived together with the ACK
        return self.wait_message(name, timeout_s)
