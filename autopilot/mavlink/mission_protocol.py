"""The vehicle side of the MAVLink mission protocol (mavlink.io "Mission Protocol").

Driven by the caller: :meth:`MissionProtocol.handle` for every received mission message and
:meth:`MissionProtocol.tick` regularly, both with ``now_s``. MAVLink timeouts are link-level, so
the process passes the **wall** clock (a GCS's own timers are wall-clock too); tests inject time.
Replies go out through the ``send(msg, link_id)`` callable.

Upload (GCS -> vehicle)
  MISSION_COUNT -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ... -> MISSION_ACK.
  Every request is re-sent after ``timeout_s`` (1.5 s) without the item, at most ``max_retries``
  (5) times; then the upload is cancelled with MISSION_ACK OPERATION_CANCELLED. An
  out-of-sequence item (a duplicate or one ahead) is dropped and the expected one requested
  again. A legacy float MISSION_ITEM is accepted in place of MISSION_ITEM_INT. Each item is
  checked as it arrives (the error's MAV_MISSION_RESULT ends the upload at once) and the whole
  mission again at the end by ``MissionStore.replace``, which swaps it in atomically: a failed or
  cancelled upload leaves the stored mission unchanged. A repeated final item after a completed
  upload (the GCS missed our ACK) is acknowledged again with the same result.
  MISSION_COUNT 0 clears the mission. A MISSION_COUNT from the same partner during an upload
  restarts it. The GCS may cancel with a MISSION_ACK of its own.

Download (vehicle -> GCS)
  MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq) or legacy MISSION_REQUEST(seq)
  -> MISSION_ITEM_INT (always the INT message, as the notes for MAVSDK/MAVProxy require);
  GCS's MISSION_ACK ends it. A download serves the mission as it was at MISSION_REQUEST_LIST
  (per partner), so a concurrent upload cannot mix two missions into one download. A request
  for a seq beyond the count is answered MISSION_ACK INVALID_SEQUENCE.

Other operations
  MISSION_CLEAR_ALL -> MISSION_ACK (ACCEPTED; DENIED while flying a mission in AUTO).
  MISSION_SET_CURRENT -> no ACK (spec); MISSION_CURRENT is broadcast (valid seq) or a STATUSTEXT
  explains an invalid seq. MAV_CMD_DO_SET_MISSION_CURRENT goes through ``set_current``.
  mission_type FENCE and RALLY -> MISSION_ACK UNSUPPORTED (download, upload, clear);
  MAV_MISSION_TYPE_ALL clears the mission.

Busy rule: while an upload runs, any mission operation from **another** partner (different
link, system or component) gets MISSION_ACK DENIED and does not disturb the upload.

Upload while flying a mission: accepted and stored; the mission being flown keeps flying (the
trajectory was built from the old copy); the new mission flies from its current item (0 unless an
item is flagged current) on the next entry into AUTO (``on_changed`` tells the commander).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.navigation.mission import (  # noqa: E402
    MISSION_TYPE_MISSION,
    MissionItem,
    MissionStore,
    is_home_row,
    validate_item,
)

DEFAULT_TIMEOUT_S = 1.5
DEFAULT_MAX_RETRIES = 5
#: How long a completed upload is remembered for re-acknowledging a repeated final item.
REACK_WINDOW_S = 10.0
#: A download snapshot is dropped after this long without requests.
DOWNLOAD_IDLE_S = 10.0

Partner = tuple[int, int, int]  # (link_id, system, component)


@dataclass
class _Upload:
    partner: Partner
    count: int
    mission_type: int
    items: list[MissionItem]
    last_request_s: float
    retries: int = 0
    started_s: float = 0.0


@dataclass
class _Download:
    items: tuple[MissionItem, ...]
    mission_type: int
    last_s: float


@dataclass
class _Completed:
    partner: Partner
    last_seq: int
    result: int
    mission_type: int
    when_s: float


class MissionProtocol:
    """Mission protocol server over a :class:`MissionStore`.

    Args:
        store: the vehicle's mission store (replaced atomically on a completed upload).
        send: ``send(msg, link_id)`` for replies (pymavlink message objects).
        system_id, component_id: our identity (sender of replies).
        flying_mission: returns True while AUTO is flying the stored mission (clear is refused).
        on_changed: called after the stored mission changed (upload accepted, cleared).
        on_set_current: called with the new current seq after a valid set-current.
        statustext: ``statustext(severity, text)`` for operator messages.
        mission_current: builds the MISSION_CURRENT broadcast after a set-current (default:
            from the store alone).
    """

    def __init__(
        self,
        store: MissionStore,
        send: Callable[[Any, int], None],
        system_id: int = 1,
        component_id: int = 1,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        max_retries: int = DEFAULT_MAX_RETRIES,
        flying_mission: Callable[[], bool] = lambda: False,
        on_changed: Callable[[], None] = lambda: None,
        on_set_current: Callable[[int], None] = lambda seq: None,
        statustext: Callable[[int, str], None] = lambda sev, text: None,
        mission_current: Callable[[], Any] | None = None,
    ) -> None:
        self.store = store
        self._mission_current = mission_current
        self._send = send
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.timeout_s = float(timeout_s)
        self.max_retries = int(max_retries)
        self.flying_mission = flying_mission
        self.on_changed = on_changed
        self.on_set_current = on_set_current
        self.statustext = statustext
        self.upload: _Upload | None = None
        self._downloads: dict[Partner, _Download] = {}
        self._completed: _Completed | None = None
        self.counters: dict[str, int] = {}

    # ---- helpers --------------------------------------------------------------------------
    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def _ack(self, partner: Partner, result: int, mission_type: int) -> None:
        link, sysid, compid = partner
        self._send(self.mav.mission_ack_encode(sysid, compid, int(result), int(mission_type)), link)

    def _request(self, up: _Upload, now_s: float) -> None:
        link, sysid, compid = up.partner
        seq = len(up.items)
        self._send(self.mav.mission_request_int_encode(sysid, compid, seq, up.mission_type), link)
        up.last_request_s = now_s

    def busy(self) -> bool:
        return self.upload is not None

    def mission_current_msg(self) -> Any:
        """A MISSION_CURRENT for the stored mission (broadcast after a set-current)."""
        if self._mission_current is not None:
            return self._mission_current()
        total = self.store.count
        state = mavlink.MISSION_STATE_NO_MISSION if total == 0 else mavlink.MISSION_STATE_NOT_STARTED
        return self.mav.mission_current_encode(self.store.current_seq, total, state, 0)

    # ---- entry points ---------------------------------------------------------------------
    MESSAGE_TYPES = frozenset({
        "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
        "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    })

    def handle(self, msg: Any, link_id: int, now_s: float) -> bool:
        """Process one received message; False if it is not a mission-protocol message."""
        mtype = msg.get_type()
        if mtype not in self.MESSAGE_TYPES:
            return False
        partner: Partner = (int(link_id), int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        mission_type = int(getattr(msg, "mission_type", MISSION_TYPE_MISSION) or 0)
        up = self.upload
        if up is not None and partner != up.partner and mtype != "MISSION_SET_CURRENT":
            # Busy with another partner's upload.
            self._count("denied_busy")
            if mtype != "MISSION_ACK":
                self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            return True
        getattr(self, "_on_" + mtype.lower())(msg, partner, mission_type, now_s)
        return True

    def tick(self, now_s: float) -> None:
        """Retry or cancel a stalled upload; forget idle downloads."""
        up = self.upload
        if up is not None and now_s - up.last_request_s >= self.timeout_s:
            if up.retries >= self.max_retries:
                self._count("upload_timeout")
                self.upload = None
                self._ack(up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Mission upload timed out; mission unchanged")
            else:
                up.retries += 1
                self._count("upload_retry")
                self._request(up, now_s)
        for p in [p for p, d in self._downloads.items() if now_s - d.last_s > DOWNLOAD_IDLE_S]:
            del self._downloads[p]

    def set_current(self, seq: int) -> bool:
        """Set the current item (MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT); False if invalid."""
        if not self.store.set_current(int(seq)):
            return False
        self.on_set_current(self.store.current_seq)
        return True

    # ---- upload ---------------------------------------------------------------------------
    def _on_mission_count(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        self.upload = None  # a new count from the (same) partner restarts the upload
        err = self.store.check_count(int(msg.count), mission_type)
        if err is not None:
            self._count("count_rejected")
            self._ack(partner, err.result, mission_type)
            return
        if int(msg.count) == 0:
            result = self.store.clear(mission_type)
            self._ack(partner, result, mission_type)
            if result == mavlink.MAV_MISSION_ACCEPTED:
                self.on_changed()
            return
        self.upload = _Upload(partner, int(msg.count), mission_type, [], now_s, started_s=now_s)
        self._request(self.upload, now_s)

    def _on_mission_item_int(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        self._on_item(MissionItem.from_fields(msg, int_encoding=True), partner, mission_type, now_s)

    def _on_mission_item(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        self._on_item(MissionItem.from_fields(msg, int_encoding=False).as_int_encoding(), partner, mission_type, now_s)

    def _on_item(self, item: MissionItem, partner: Partner, mission_type: int, now_s: float) -> None:
        up = self.upload
        if up is None:
            done = self._completed
            if (done is not None and done.partner == partner and item.seq == done.last_seq
                    and now_s - done.when_s <= REACK_WINDOW_S):
                self._count("reack")
                self._ack(partner, done.result, done.mission_type)
            else:
                self._count("item_unexpected")
            return
        if mission_type != up.mission_type:
            self._count("item_wrong_type")
            self.upload = None
            self._ack(partner, mavlink.MAV_MISSION_INVALID, up.mission_type)
            return
        expected = len(up.items)
        if item.seq >= up.count:
            self._count("item_bad_seq")
            self.upload = None
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        if item.seq != expected:
            # Duplicate or ahead: drop it and ask for the right one again.
            self._count("item_out_of_sequence")
            self._request(up, now_s)
            return
        if not (item.seq == 0 and is_home_row(item, self.store.geodesy, self.store.cfg)):
            err = validate_item(item, self.store.geodesy, self.store.cfg)
            if err is not None:
                self._count("item_invalid")
                self.upload = None
                self._finish(partner, item.seq, err.result, mission_type, now_s)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission rejected: {err}"[:200])
                return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request(up, now_s)
            return
        self.upload = None
        result = self.store.replace(up.items, mission_type)
        if result.accepted:
            self._count("upload_ok")
            self.on_changed()
        else:
            self._count("upload_rejected")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission rejected: {result.reason}"[:200])
        self._finish(partner, item.seq, result.result, mission_type, now_s)

    def _finish(self, partner: Partner, seq: int, result: int, mission_type: int, now_s: float) -> None:
        self._completed = _Completed(partner, seq, result, mission_type, now_s)
        self._ack(partner, result, mission_type)

    def _on_mission_ack(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        if self.upload is not None and self.upload.partner == partner:
            self._count("upload_cancelled_by_gcs")
            self.upload = None  # the GCS gave up (or cancelled): mission unchanged
            return
        self._downloads.pop(partner, None)  # end of a download

    # ---- download -------------------------------------------------------------------------
    def _on_mission_request_list(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        code = self.store.check_type(mission_type)
        if code is not None:
            self._ack(partner, code, mission_type)
            return
        items = self.store.items
        self._downloads[partner] = _Download(items, mission_type, now_s)
        link, sysid, compid = partner
        self._send(self.mav.mission_count_encode(sysid, compid, len(items), mission_type), link)

    def _on_mission_request_int(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        self._serve(int(msg.seq), partner, mission_type, now_s)

    def _on_mission_request(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        self._serve(int(msg.seq), partner, mission_type, now_s)

    def _serve(self, seq: int, partner: Partner, mission_type: int, now_s: float) -> None:
        code = self.store.check_type(mission_type)
        if code is not None:
            self._ack(partner, code, mission_type)
            return
        dl = self._downloads.get(partner)
        items = dl.items if dl is not None else self.store.items
        if dl is not None:
            dl.last_s = now_s
        if not 0 <= seq < len(items):
            self._count("request_bad_seq")
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        it = items[seq].as_int_encoding()
        link, sysid, compid = partner
        current = 1 if seq == self.store.current_seq else 0
        self._send(
            self.mav.mission_item_int_encode(
                sysid, compid, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, int(it.x), int(it.y), float(it.z), mission_type,
            ),
            link,
        )

    # ---- clear / set current ---------------------------------------------------------------
    def _on_mission_clear_all(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        code = self.store.check_type(mission_type, for_clear=True)
        if code is not None:
            self._ack(partner, code, mission_type)
            return
        if self.flying_mission():
            self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Mission clear denied while flying AUTO")
            return
        result = self.store.clear(mission_type)
        self._ack(partner, result, mission_type)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self.on_changed()

    def _on_mission_set_current(self, msg: Any, partner: Partner, mission_type: int, now_s: float) -> None:
        if self.set_current(int(msg.seq)):
            self._send(self.mission_current_msg(), None)  # type: ignore[arg-type]  # broadcast
        else:
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            f"Mission set current {int(msg.seq)} invalid (count {self.store.count})")
