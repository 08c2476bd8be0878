"""Telemetry streams: which message is due on which link, at which rate, and how many bytes a
link may carry (:class:`StreamScheduler`, :class:`SendBudget`). The messages themselves are
built by :mod:`autopilot.mavlink.telemetry`; the server (:mod:`autopilot.mavlink.server`) asks
this module what is due and sends it.

Clocks: link-level status messages (``WALL_CLOCK_MESSAGES``: HEARTBEAT, SYS_STATUS,
EXTENDED_SYS_STATE, SYSTEM_TIME, MISSION_CURRENT) are scheduled on the **wall** clock, so a
ground station's heartbeat timeout works at any simulation speed and when the plant stalls.
State streams (attitude, position, targets, SIM_STATE, ...) are scheduled on **simulated**
time, as ArduPilot SITL does with ``--speedup``: a recording gets the requested resolution in
simulated time.

Rates are per link (a MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM changes the link it
came on, as in ArduPilot and PX4), starting from ``DEFAULT_RATES_HZ``.

Limits (the telemetry is encoded in the control-loop thread, so a ground station must not be able
to load that thread without bound):

* every stream is capped at ``MAX_RATE_HZ`` = 50 Hz per message and link (ArduPilot's cap), on
  every path that sets a rate (:meth:`StreamScheduler.set_rate`, ``set_interval_us``,
  ``request_data_stream``); an interval below ``MIN_INTERVAL_US`` is accepted and capped;
* at most ``STREAM_MSGS_PER_CALL`` stream messages per link per service call: the rest stay due
  and go out on the next call (one pending instance per stream, never a queue);
* :class:`SendBudget`: at most ``LINK_BUDGET_BYTES_PER_S`` bytes per second of **wall** time per
  link (token bucket, ``LINK_BUDGET_BURST_S`` of burst). Protocol replies are charged to the
  bucket but never refused; stream messages that do not fit are skipped and counted
  (``telemetry_dropped``), HEARTBEAT excepted. In a lockstep run faster than real time the
  simulated-time streams thus thin out gracefully instead of loading the loop.
"""

from __future__ import annotations

import math
import os
from typing import Any, Iterable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

WALL_CLOCK_MESSAGES = frozenset(
    {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME", "MISSION_CURRENT"}
)

#: Default stream rates (Hz) per link; 0 = off until requested.
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0,
    "MISSION_CURRENT": 1.0,
    "HOME_POSITION": 0.5,
    "ATTITUDE": 10.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 2.0,
    "ESTIMATOR_STATUS": 1.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "SIM_STATE": 10.0,
    "TRAJECTORY_REPRESENTATION_WAYPOINTS": 10.0,  # the outer MPC's plan
    "DEBUG_VECT": 10.0,  # DIST_ACC: the disturbance estimate
    "NAMED_VALUE_FLOAT": 10.0,  # THR_GAIN: the thrust-gain estimate
    "ACTUATOR_OUTPUT_STATUS": 10.0,  # commanded rotor speeds
}

#: Messages this vehicle can stream (by MAVLink id).
STREAMABLE: dict[int, str] = {
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}"): name for name in DEFAULT_RATES_HZ
}

#: Upper bound of each stream's MAVLink 2 frame length (bytes; full payload, unsigned).
STREAM_FRAME_BYTES: dict[str, int] = {
    name: 12 + mavlink.mavlink_map[mid].unpacker.size for mid, name in STREAMABLE.items()
}

#: Legacy REQUEST_DATA_STREAM groups (ArduPilot's grouping where it overlaps).
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("GPS_RAW_INT",),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "GPS_RAW_INT",
                                              "POSITION_TARGET_LOCAL_NED"),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: ("ATTITUDE_TARGET",),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION", "SIM_STATE"),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("TRAJECTORY_REPRESENTATION_WAYPOINTS", "DEBUG_VECT", "NAMED_VALUE_FLOAT",
                                     "ACTUATOR_OUTPUT_STATUS"),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "ESTIMATOR_STATUS", "HOME_POSITION"),
}

#: Highest rate of any stream, per message and link (ArduPilot caps its streams at 50 Hz).
MAX_RATE_HZ = 50.0
#: The smallest interval MAV_CMD_SET_MESSAGE_INTERVAL gets (a smaller one is capped to it).
MIN_INTERVAL_US = int(round(1e6 / MAX_RATE_HZ))  # 20000
#: Stream messages per link and service call (all 19 streams due at once take three calls).
STREAM_MSGS_PER_CALL = 8
#: Telemetry bytes per link and second of wall time. Every stream at MAX_RATE_HZ is 59.7 kB/s
#: (upper bound: MAVLink 2 frames at their full payload length, unsigned); the default rates are
#: 9.1 kB/s (4.5 kB/s before the plan streams, 4.6 kB/s of them). 64 kB/s still takes the worst
#: legal request at real time (1.07x margin) and lets the default streams run untouched up to ~7x
#: real time in lockstep (beyond, streams are skipped, never queued); on a 2-core machine it bounds
#: the encode + pack work to ~1,300 messages/s/link (~30 ms of CPU per second per link).
LINK_BUDGET_BYTES_PER_S = 64_000
#: Bucket depth, seconds of budget (absorbs the burst when all streams fall due together).
LINK_BUDGET_BURST_S = 0.25
#: MAVLink 2 framing around a payload: 10-byte header + 2-byte CRC (unsigned).
MAVLINK2_OVERHEAD = 12


def cap_rate_hz(rate_hz: float) -> float:
    """A requested rate as the vehicle runs it: 0 (off) for <= 0 or NaN, at most MAX_RATE_HZ."""
    rate = float(rate_hz)
    if not rate > 0.0:  # also NaN
        return 0.0
    return min(rate, MAX_RATE_HZ)


_FRAME_BYTES: dict[int, int] = {}


def frame_bytes(msg: Any) -> int:
    """Upper bound of ``msg``'s MAVLink 2 frame length (full payload, no signature)."""
    mid = getattr(msg, "id", None)
    n = _FRAME_BYTES.get(mid) if mid is not None else None
    if n is None:
        unpacker = getattr(type(msg), "unpacker", None)
        n = MAVLINK2_OVERHEAD + (unpacker.size if unpacker is not None else 255)
        if mid is not None:
            _FRAME_BYTES[mid] = n
    return n


class SendBudget:
    """Per-link token buckets of telemetry bytes, refilled on the wall clock.

    :meth:`charge` takes bytes unconditionally (protocol replies: never refused; the bucket may
    go into debt, at most one bucket depth, so a reply burst silences streams for a bounded
    time); :meth:`allows` says whether a stream message of ``nbytes`` fits now.
    """

    def __init__(self, bytes_per_s: float = LINK_BUDGET_BYTES_PER_S, burst_s: float = LINK_BUDGET_BURST_S) -> None:
        self.bytes_per_s = float(bytes_per_s)
        self.capacity = max(1.0, self.bytes_per_s * float(burst_s))
        self._tokens: dict[int, float] = {}
        self._t: dict[int, float] = {}
        self.dropped: dict[int, int] = {}  # link -> stream messages skipped for the budget

    def _refill(self, link_id: int, wall_s: float) -> float:
        t = self._t.get(link_id)
        tokens = self._tokens.get(link_id, self.capacity)
        if t is not None and wall_s > t:
            tokens = min(self.capacity, tokens + (wall_s - t) * self.bytes_per_s)
        if t is None or wall_s > t:
            self._t[link_id] = wall_s
        self._tokens[link_id] = tokens
        return tokens

    def allows(self, link_id: int, nbytes: int, wall_s: float) -> bool:
        return self._refill(link_id, wall_s) >= nbytes

    def charge(self, link_id: int, nbytes: int, wall_s: float) -> None:
        tokens = self._refill(link_id, wall_s)
        self._tokens[link_id] = max(-self.capacity, tokens - nbytes)

    def drop(self, link_id: int, n: int = 1) -> None:
        self.dropped[link_id] = self.dropped.get(link_id, 0) + n

    def forget(self, link_id: int) -> None:
        self._tokens.pop(link_id, None)
        self._t.pop(link_id, None)
        self.dropped.pop(link_id, None)


class StreamScheduler:
    """Per-link message intervals and due times."""

    def __init__(self, defaults: dict[str, float] | None = None) -> None:
        self.defaults = dict(DEFAULT_RATES_HZ if defaults is None else defaults)
        self._rates: dict[int, dict[str, float]] = {}
        self._next: dict[tuple[int, str], float] = {}
        # Fast path of due(): after a full scan at (sim, wall), nothing can be due before the
        # earliest next due time of each clock, as long as the clocks did not go backwards (the
        # re-sync rule) and neither the links nor any rate changed (each change invalidates).
        self._scan_links: tuple[int, ...] | None = None
        self._scan_sim = self._scan_wall = math.inf
        self._min_sim = self._min_wall = -math.inf

    def _invalidate(self) -> None:
        self._scan_links = None

    def rates(self, link_id: int) -> dict[str, float]:
        """The rates of ``link_id`` (a mutable view: after changing it directly, the next
        :meth:`due` may miss the change until :meth:`set_rate` or :meth:`forget` is called;
        change rates with :meth:`set_rate`)."""
        r = self._rates.get(link_id)
        if r is None:
            r = self._rates[link_id] = dict(self.defaults)
            self._invalidate()
        return r

    def set_rate(self, link_id: int, name: str, rate_hz: float) -> float:
        """0 turns the stream off; rates are capped to MAX_RATE_HZ (:func:`cap_rate_hz`).
        Returns the rate set."""
        rate = cap_rate_hz(rate_hz)
        self.rates(link_id)[name] = rate
        self._next.pop((link_id, name), None)
        self._invalidate()
        return rate

    def reset_rate(self, link_id: int, name: str) -> None:
        self.set_rate(link_id, name, self.defaults.get(name, 0.0))

    def set_interval_us(self, link_id: int, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, >0 interval (below
        MIN_INTERVAL_US: capped to it, see :meth:`interval_us`). False if the message cannot be
        streamed."""
        name = STREAMABLE.get(int(msg_id))
        if name is None:
            return False
        if interval_us < 0:
            self.set_rate(link_id, name, 0.0)
        elif interval_us == 0:
            self.reset_rate(link_id, name)
        else:
            self.set_rate(link_id, name, 1e6 / float(interval_us))
        return True

    def interval_us(self, link_id: int, msg_id: int) -> int:
        """MESSAGE_INTERVAL answer: -1 off, 0 not supported, else the interval."""
        name = STREAMABLE.get(int(msg_id))
        if name is None:
            return 0
        rate = self.rates(link_id).get(name, 0.0)
        return -1 if rate <= 0 else int(round(1e6 / rate))

    def request_data_stream(self, link_id: int, stream_id: int, rate_hz: float, start: bool) -> None:
        """Legacy REQUEST_DATA_STREAM (MAVProxy sends MAV_DATA_STREAM_ALL at 4 Hz on connect);
        every rate capped to MAX_RATE_HZ by :meth:`set_rate`."""
        if stream_id == mavlink.MAV_DATA_STREAM_ALL:
            names: Iterable[str] = {n for g in DATA_STREAM_GROUPS.values() for n in g}
        else:
            names = DATA_STREAM_GROUPS.get(int(stream_id), ())
        for name in names:
            if not start:
                self.set_rate(link_id, name, 0.0)
            elif rate_hz > 0:
                self.set_rate(link_id, name, rate_hz)

    def due(self, link_ids: Iterable[int], sim_s: float, wall_s: float,
            max_per_link: int | None = None) -> dict[str, list[int]]:
        """Message name -> links on which it is due now (and advance their due times).

        ``max_per_link``: at most that many messages per link; the others are left due (their
        due times untouched) for the next call, in the order of :meth:`rates` (HEARTBEAT first).
        """
        links = tuple(link_ids)
        if (links == self._scan_links and self._scan_sim <= sim_s < self._min_sim
                and self._scan_wall <= wall_s < self._min_wall):
            return {}
        out: dict[str, list[int]] = {}
        min_sim = min_wall = math.inf
        deferred = False
        for link in links:
            n_due = 0
            for name, rate in self.rates(link).items():
                if rate <= 0:
                    continue
                wall_msg = name in WALL_CLOCK_MESSAGES
                now = wall_s if wall_msg else sim_s
                key = (link, name)
                nxt = self._next.get(key)
                period = 1.0 / rate
                if nxt is None or now >= nxt or nxt - now > 2 * period:  # (also re-sync after a clock reset)
                    if max_per_link is not None and n_due >= max_per_link:
                        deferred = True
                        continue
                    n_due += 1
                    out.setdefault(name, []).append(link)
                    on_time = nxt is not None and 0.0 <= now - nxt < period
                    nxt = self._next[key] = (nxt + period) if on_time else (now + period)
                if wall_msg:
                    min_wall = min(min_wall, nxt)
                else:
                    min_sim = min(min_sim, nxt)
        self._scan_links = None if deferred else links  # deferred messages: no fast path
        self._scan_sim, self._scan_wall = sim_s, wall_s
        self._min_sim, self._min_wall = min_sim, min_wall
        return out

    def forget(self, link_id: int) -> None:
        self._rates.pop(link_id, None)
        for key in [k for k in self._next if k[0] == link_id]:
            del self._next[key]
        self._invalidate()


__all__ = [
    "DATA_STREAM_GROUPS", "DEFAULT_RATES_HZ", "LINK_BUDGET_BURST_S", "LINK_BUDGET_BYTES_PER_S", "MAVLINK2_OVERHEAD",
    "MAX_RATE_HZ", "MIN_INTERVAL_US", "STREAMABLE", "STREAM_FRAME_BYTES", "STREAM_MSGS_PER_CALL", "SendBudget",
    "StreamScheduler", "WALL_CLOCK_MESSAGES", "cap_rate_hz", "frame_bytes",
]
