"""The vehicle side of the MAVLink parameter protocol over :class:`ParameterRegistry`.

* PARAM_REQUEST_LIST -> every PARAM_VALUE (param_index, param_count set; REAL32), sent a few
  per service call (``LIST_BURST``) so a list never stalls the loop; a new request restarts it.
* PARAM_REQUEST_READ by id (param_index = -1) or by index -> PARAM_VALUE; unknown -> nothing
  (spec) but a STATUSTEXT names the id.
* PARAM_SET -> set, then PARAM_VALUE with the value now in force, broadcast on every link (so
  every GCS sees the change). By then every consumer of the section has applied it (the
  registry's subscribers, :meth:`~autopilot.param_registry.ParameterRegistry.subscribe`). A refused
  set (unknown id, out of range, not an integer/boolean, unsafe while flying, cross-field
  validation, refused by the consumer that owns the section -- e.g. home while armed) is answered
  with PARAM_VALUE of the unchanged value (what QGC and MAVProxy expect) plus a STATUSTEXT saying
  why.
* A setting the vehicle itself changes the way a PARAM_SET would (``MAV_CMD_INJECT_FAILURE``
  setting SIM_ parameters) goes through :meth:`ParamProtocol.set_values`: the same registry set,
  the same subscribers, the same PARAM_VALUE broadcast.

Ids are sent as 16 bytes, not NUL-terminated when 16 long (pymavlink pads and strips).
"""

from __future__ import annotations

import os
from collections import deque
from typing import Any, Callable, Iterable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.param_registry import ParameterError, ParameterRegistry, to_real32  # noqa: E402

LIST_BURST = 40


def _decode_id(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(raw).split("\0", 1)[0].strip()


class ParamProtocol:
    """Parameter protocol server.

    Args:
        registry: the parameter registry (its ``set`` produces the new Config).
        send: ``send(msg, link_id)``; ``link_id`` None broadcasts.
        flying: returns True while the vehicle is airborne (unsafe sets refused).
        on_changed: called with the ParamSpec after a successful set (the section's subscribers
            have applied it already; for logging or extra reactions).
        on_same_value: called with the ParamSpec and the value after an accepted PARAM_SET of
            the value already in force (the registry notified no subscriber): for settings whose
            every set is an event (``SIM_GUST_SPD`` starts a gust at each set).
        statustext: ``statustext(severity, text)``.
    """

    def __init__(
        self,
        registry: ParameterRegistry,
        send: Callable[[Any, int | None], None],
        system_id: int = 1,
        component_id: int = 1,
        *,
        flying: Callable[[], bool] = lambda: False,
        on_changed: Callable[[Any], None] = lambda spec: None,
        on_same_value: Callable[[Any, float], None] = lambda spec, value: None,
        statustext: Callable[[int, str], None] = lambda sev, text: None,
    ) -> None:
        self.registry = registry
        self._send = send
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.flying = flying
        self.on_changed = on_changed
        self.on_same_value = on_same_value
        self.statustext = statustext
        self._pending: dict[int, deque[int]] = {}  # link -> indices still to send
        self.counters: dict[str, int] = {}

    MESSAGE_TYPES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def value_msg(self, index: int) -> Any:
        spec = self.registry.by_index(index)
        value = to_real32(self.registry.get(spec.param_id))
        return self.mav.param_value_encode(spec.param_id.encode("ascii"), value, mavlink.MAV_PARAM_TYPE_REAL32,
                                           len(self.registry), index)

    def handle(self, msg: Any, link_id: int, now_s: float = 0.0) -> bool:
        mtype = msg.get_type()
        if mtype not in self.MESSAGE_TYPES:
            return False
        if mtype == "PARAM_REQUEST_LIST":
            self._count("list")
            self._pending[link_id] = deque(range(len(self.registry)))
            self.service()
        elif mtype == "PARAM_REQUEST_READ":
            self._count("read")
            index = int(msg.param_index)
            if index < 0:
                pid = _decode_id(msg.param_id)
                if pid not in self.registry:
                    self._count("unknown")
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {pid}")
                    return True
                index = self.registry.index_of(pid)
            elif index >= len(self.registry):
                self._count("unknown")
                return True
            self._send(self.value_msg(index), link_id)
        else:
            self._on_set(msg, link_id)
        return True

    def _on_set(self, msg: Any, link_id: int) -> None:
        pid = _decode_id(msg.param_id)
        self._count("set")
        if pid not in self.registry:
            self._count("unknown")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {pid}")
            return
        index = self.registry.index_of(pid)
        version = self.registry.version
        try:
            self.registry.set(pid, float(msg.param_value), flying=bool(self.flying()))
        except ParameterError as exc:
            self._count("refused")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"PARAM {exc}"[:200])
            self._send(self.value_msg(index), link_id)
            return
        spec = self.registry.spec(pid)
        self.on_changed(spec)
        if self.registry.version == version:  # the value in force: nobody was notified
            self.on_same_value(spec, self.registry.get(pid))
        self._send(self.value_msg(index), None)

    def set_values(self, values: dict[str, float]) -> None:
        """Set several parameters as PARAM_SETs would (the vehicle's own changes, e.g. an
        injected failure): each is checked first, then set through the registry (its
        subscribers apply it), then PARAM_VALUE goes out on every link. All or nothing: if one
        set is refused, those already made are set back and the ParameterError is raised."""
        flying = bool(self.flying())
        for pid, value in values.items():
            self.registry.check(pid, value, flying=flying)  # raises ParameterError
        done: list[tuple[str, float]] = []
        try:
            for pid, value in values.items():
                before = self.registry.get(pid)
                self.registry.set(pid, value, flying=flying)
                done.append((pid, before))
        except ParameterError:
            for pid, before in reversed(done):
                try:
                    self.registry.set(pid, before, flying=flying)
                except ParameterError:  # pragma: no cover - the old value was accepted before
                    pass
            raise
        for pid in values:
            self._count("set_by_vehicle")
            self.on_changed(self.registry.spec(pid))
        self.broadcast(values)

    def broadcast(self, param_ids: Iterable[str]) -> None:
        """PARAM_VALUE of each id on every link (values changed by the vehicle, not by a SET)."""
        for pid in param_ids:
            self._send(self.value_msg(self.registry.index_of(pid)), None)

    def service(self, budget: int = LIST_BURST) -> None:
        """Send the next part of any pending parameter lists."""
        for link in list(self._pending):
            queue = self._pending[link]
            n = 0
            while queue and n < budget:
                self._send(self.value_msg(queue.popleft()), link)
                n += 1
            if not queue:
                del self._pending[link]

    def forget(self, link_id: int) -> None:
        self._pending.pop(link_id, None)
