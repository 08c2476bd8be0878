"""Mission items and the mission protocol client (mavlink.io "Mission Protocol").

``vehicle.mission.upload(items)`` sends MISSION_COUNT, answers each MISSION_REQUEST_INT (and
legacy MISSION_REQUEST) with MISSION_ITEM_INT and ends on MISSION_ACK. Default timeout 1.5 s per
step and 5 retries: MISSION_COUNT is resent while the vehicle has not requested anything yet,
otherwise the last item is resent (a vehicle drops an out-of-sequence item and re-requests, and
re-acknowledges a repeated final item). ``seq`` 0 is the first item sent: PX4 and this project
treat it as a mission item, ArduPilot as home; pass a home item yourself for ArduPilot (see
:func:`home_item`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

from gcs_tools.errors import (
    MAV_MISSION_RESULT,
    MissionRejected,
    MissionTransferTimeout,
    MissionVerifyFailed,
    WaitTimeout,
    command_name,
    enum_desc,
    frame_name,
    mavlink,
)

if TYPE_CHECKING:
    from gcs_tools.link import Link

#: MAV_FRAME values whose x/y are latitude/longitude (degE7 in the INT messages).
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
#: MAV_FRAME values whose x/y are metres (metres * 1e4 in the INT messages).
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 13, 20, 21, 22, 23, 24})
#: Frames that are the same frame in float and INT spelling (for comparisons).
_FRAME_CANON = {5: 0, 6: 3, 11: 10}


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item in natural units.

    ``x``/``y``: latitude/longitude (deg) in global frames, metres in local frames (for
    MAV_FRAME_LOCAL_NED x north, y east; for MAV_FRAME_LOCAL_ENU x east, y north), param5/6 for
    other frames; ``z``: metres (altitude in global frames: relative to home for
    *_RELATIVE_ALT, AMSL for GLOBAL; local z as the frame says: down for NED, up for ENU).
    """

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True
    current: bool = False

    def int_xy(self) -> tuple[int, int]:
        """x, y as MISSION_ITEM_INT encodes them (degE7, metres*1e4, or raw)."""
        if self.frame in GLOBAL_FRAMES:
            s = 1e7
        elif self.frame in LOCAL_FRAMES:
            s = 1e4
        else:
            s = 1.0
        return int(round(self.x * s)), int(round(self.y * s))

    def describe(self) -> str:
        """Short text: command and frame names."""
        return f"{command_name(self.command)}, {frame_name(self.frame)}"

    def to_mavlink(self, seq: int, target_system: int, target_component: int, mission_type: int = 0):
        """The MISSION_ITEM_INT message for position ``seq``."""
        xi, yi = self.int_xy()
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, seq, self.frame, self.command,
            1 if self.current else 0, 1 if self.autocontinue else 0,
            self.param1, self.param2, self.param3, self.param4, xi, yi, self.z, mission_type,
        )

    @classmethod
    def from_mavlink(cls, msg: Any) -> "MissionItem":
        """From a MISSION_ITEM_INT or (float) MISSION_ITEM message, e.g. from ``mavwp``."""
        frame = int(msg.frame)
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT":
            if frame in GLOBAL_FRAMES:
                x, y = x * 1e-7, y * 1e-7
            elif frame in LOCAL_FRAMES:
                x, y = x * 1e-4, y * 1e-4
        return cls(
            command=int(msg.command), frame=frame, param1=float(msg.param1),
            param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4),
            x=x, y=y, z=float(msg.z), autocontinue=bool(msg.autocontinue),
            current=bool(msg.current),
        )


def home_item(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> MissionItem:
    """ArduPilot-style home item (seq 0): NAV_WAYPOINT in MAV_FRAME_GLOBAL, altitude AMSL."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL,
        x=lat_deg, y=lon_deg, z=alt_amsl_m,
    )


def items_equal(a: MissionItem, b: MissionItem, z_tol_m: float = 1e-3, param_tol: float = 1e-4) -> str | None:
    """None when two items agree as MAVLink transmits them, else the first difference as text.

    ``a`` is the item sent, ``b`` the one read back. Frames 3/6, 0/5, 10/11 (float/INT spelling
    of one frame) count as equal; ``current`` is ignored; a NaN param in ``a`` ("vehicle
    default") matches anything; x/y compared as INT-encoded (+-1 count). Frame, x, y, z are only
    compared for NAV commands (ArduPilot, for one, stores no frame for DO_ commands).
    """
    if a.command != b.command:
        return f"command {command_name(a.command)} != {command_name(b.command)}"
    for k in ("param1", "param2", "param3", "param4"):
        va, vb = getattr(a, k), getattr(b, k)
        if math.isnan(va):
            continue
        if not (abs(va - vb) <= param_tol * max(1.0, abs(va))):
            return f"{k} {va!r} != {vb!r}"
    if a.command > mavlink.MAV_CMD_NAV_LAST:
        return None
    if _FRAME_CANON.get(a.frame, a.frame) != _FRAME_CANON.get(b.frame, b.frame):
        return f"frame {frame_name(a.frame)} != {frame_name(b.frame)}"
    (ax, ay), (bx, by) = a.int_xy(), b.int_xy()
    if abs(ax - bx) > 1 or abs(ay - by) > 1:
        return f"x/y ({a.x!r}, {a.y!r}) != ({b.x!r}, {b.y!r})"
    if not abs(a.z - b.z) <= z_tol_m:
        return f"z {a.z!r} != {b.z!r}"
    if a.autocontinue != b.autocontinue:
        return f"autocontinue {a.autocontinue} != {b.autocontinue}"
    return None


class MissionClient:
    """The mission protocol over a :class:`~gcs_tools.link.Link` (``vehicle.mission``)."""

    def __init__(self, link: "Link") -> None:
        self.link = link

    def upload(self, items: Sequence[MissionItem], *, mission_type: int = 0,
                       timeout_s: float = 1.5, retries: int = 5) -> None:
        """Upload ``items`` (seq = list index) with the mission protocol.

        Raises :class:`MissionRejected` (which item, MAV_MISSION_RESULT, reason),
        :class:`MissionTransferTimeout` after ``retries`` silent timeouts in a row.
        """
        n = len(items)
        mav = self.link.conn.mav
        t_start = time.time()
        own = mav.srcSystem

        def send_count() -> None:
            mav.mission_count_send(self.link.target_system, self.link.target_component, n, mission_type)

        def send_item(seq: int) -> None:
            mav.send(items[seq].to_mavlink(seq, self.link.target_system, self.link.target_component, mission_type))

        send_count()
        last_sent: int | None = None
        misses = 0
        deadline = self.link.clock() + timeout_s
        while True:
            m = self.link._recv_until(deadline)
            if m is None:
                if self.link.clock() < deadline:
                    continue
                misses += 1
                if misses > retries:
                    where = "MISSION_COUNT" if last_sent is None else f"item {last_sent}"
                    raise MissionTransferTimeout(
                        f"mission upload stalled after {where}: no answer in {retries + 1} tries "
                        f"of {timeout_s:g} s"
                    )
                if last_sent is None:
                    send_count()
                else:
                    send_item(last_sent)
                deadline = self.link.clock() + timeout_s
                continue
            if not self.link._from_target(m):
                continue
            mt = m.get_type()
            if mt in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                if getattr(m, "target_system", 0) not in (0, own):
                    continue
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
            if mt in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(m.seq)
                if not 0 <= seq < n:
                    continue  # nonsense request; the vehicle will time out and retry
                send_item(seq)
                last_sent = seq
                misses = 0
                deadline = self.link.clock() + timeout_s
            elif mt == "MISSION_ACK":
                if m.type == mavlink.MAV_MISSION_ACCEPTED:
                    if n == 0 or last_sent == n - 1:
                        return
                    continue  # a stale ACK from an earlier transfer
                texts = self.link.failure_reason(t_start, 0.2)
                reason = enum_desc(MAV_MISSION_RESULT, m.type) + (f"; {texts}" if texts else "")
                desc = items[last_sent].describe() if last_sent is not None else ""
                raise MissionRejected(last_sent, m.type, reason, desc)

    def download(self, *, mission_type: int = 0, timeout_s: float = 1.5,
                         retries: int = 5) -> list[MissionItem]:
        """Download the stored mission (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT each)."""
        mav = self.link.conn.mav
        own = mav.srcSystem

        def ours(m: Any) -> bool:
            return (getattr(m, "target_system", 0) in (0, own)
                    and getattr(m, "mission_type", 0) == mission_type)

        count: int | None = None
        for _ in range(retries + 1):
            mav.mission_request_list_send(self.link.target_system, self.link.target_component, mission_type)
            try:
                m = self.link.wait_message(("MISSION_COUNT", "MISSION_ACK"), timeout_s, ours)
            except WaitTimeout:
                continue
            if m.get_type() == "MISSION_ACK":
                raise MissionRejected(None, m.type, "", "download")
            count = int(m.count)
            break
        if count is None:
            raise MissionTransferTimeout(f"no MISSION_COUNT after {retries + 1} requests")
        out: list[MissionItem] = []
        for seq in range(count):
            for _ in range(retries + 1):
                mav.mission_request_int_send(self.link.target_system, self.link.target_component, seq,
                                             mission_type)
                try:
                    m = self.link.wait_message(("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"), timeout_s,
                                          lambda m: ours(m) and (m.get_type() == "MISSION_ACK" or m.seq == seq))
                except WaitTimeout:
                    continue
                if m.get_type() == "MISSION_ACK":
                    raise MissionRejected(seq, m.type, "", "download")
                out.append(MissionItem.from_mavlink(m))
                break
            else:
                raise MissionTransferTimeout(f"no MISSION_ITEM_INT {seq} after {retries + 1} requests")
        mav.mission_ack_send(self.link.target_system, self.link.target_component, mavlink.MAV_MISSION_ACCEPTED,
                             mission_type)
        return out

    def clear(self, *, mission_type: int = 0, timeout_s: float = 1.5, retries: int = 5) -> None:
        """MISSION_CLEAR_ALL, answered by MISSION_ACK."""
        own = self.link.conn.mav.srcSystem
        for _ in range(retries + 1):
            self.link.conn.mav.mission_clear_all_send(self.link.target_system, self.link.target_component, mission_type)
            try:
                m = self.link.wait_message("MISSION_ACK", timeout_s,
                                      lambda m: getattr(m, "target_system", 0) in (0, own))
            except WaitTimeout:
                continue
            if m.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRejected(None, m.type)
            return
        raise MissionTransferTimeout(f"no MISSION_ACK to MISSION_CLEAR_ALL after {retries + 1} tries")

    def set_current(self, seq: int, timeout_s: float = 2.0, retries: int = 3) -> None:
        """MISSION_SET_CURRENT (no ACK in the protocol; confirmed by MISSION_CURRENT.seq)."""
        for _ in range(retries + 1):
            self.link.conn.mav.mission_set_current_send(self.link.target_system, self.link.target_component, seq)
            try:
                self.link.wait_message("MISSION_CURRENT", timeout_s, lambda m: m.seq == seq)
                return
            except WaitTimeout:
                continue
        raise WaitTimeout(f"MISSION_CURRENT never showed seq {seq}")

    def verify(self, items: Sequence[MissionItem], skip_seq0: bool = False) -> None:
        """Download and compare with ``items``; raise :class:`MissionVerifyFailed` on a difference.

        ``skip_seq0``: ignore item 0 (ArduPilot replaces an uploaded home item with its home).
        """
        got = self.download()
        if len(got) != len(items):
            raise MissionVerifyFailed(f"vehicle stores {len(got)} items, {len(items)} were uploaded")
        for seq, (a, b) in enumerate(zip(items, got)):
            if skip_seq0 and seq == 0:
                continue
            diff = items_equal(a, b)
            if diff:
                raise MissionVerifyFailed(f"item {seq} ({a.describe()}) differs after download: {diff}")
