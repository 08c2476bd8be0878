"""The mission store: validated uploads, the current item, generations, re-homing.

Pure: no I/O, no clock reads. Items as uploaded: :mod:`autopilot.navigation.mission_items`;
validation into the flown plan: :mod:`autopilot.navigation.mission_plan` (both re-exported here:
``autopilot.navigation.mission`` is the import point of the mission model).

Store semantics
---------------
:class:`MissionStore` validates a whole upload before touching the stored mission (like PX4's
inactive slot): a failed upload leaves the old mission, its current item and its generation
unchanged. Only ``mission_type`` MISSION is stored; FENCE and RALLY are answered
MAV_MISSION_UNSUPPORTED; clearing MAV_MISSION_TYPE_ALL clears the mission. A count above
``mission_capacity`` is MAV_MISSION_NO_SPACE. ``generation`` increments on every change so the
commander can tell that the mission it flies was replaced (docs/missions.md).

Home and navigation settings may change (parameters HOME_*, NAV_*; :mod:`autopilot.param_registry`):
the store keeps the items as uploaded and re-derives the flown steps
(:meth:`MissionStore.apply_settings`), so a global-frame item stays at its lat/lon when home
moves (PX4/ArduPilot semantics; a download returns the same lat/lon) while its local position
changes; local-frame items stay at their offset from home. A change under which the stored
mission would be invalid (an item now beyond ``max_distance_m`` of the new home, a lowered
capacity) is refused (:meth:`MissionStore.check_settings`) -- clear or replace the mission first.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission_items import *  # noqa: F401,F403
from autopilot.navigation.mission_plan import *  # noqa: F401,F403
from autopilot.navigation.mission_items import MissionItem, result_name  # noqa: F401
from autopilot.navigation.mission_plan import (  # noqa: F401
    MissionError, MissionPlan, PlanStep, SpeedKind, StepKind, is_home_row, item_to_step, validate_item,
    validate_mission)



# ---- store -------------------------------------------------------------------------------------


def _steps_key(plan: MissionPlan) -> str:
    """The plan's flown steps as text: equal iff the steps are (NaN-safe, exact for floats)."""
    return repr((plan.steps, plan.home_row_dropped))


@dataclass(frozen=True)
class UploadResult:
    """Outcome of :meth:`MissionStore.replace`: ``result`` is the MISSION_ACK type."""

    result: int
    errors: tuple[MissionError, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.result == MISSION_ACCEPTED

    @property
    def reason(self) -> str:
        return "; ".join(str(e) for e in self.errors) if self.errors else "accepted"


@dataclass
class MissionStore:
    """The vehicle's mission (mission_type MISSION only), replaced atomically.

    Attributes:
        plan: the stored, validated mission.
        current_seq: seq of the current item (0 when empty).
        generation: incremented on every change (upload, clear); not on set_current.
    """

    geodesy: HomeGeodesy
    cfg: NavigationConfig = field(default_factory=NavigationConfig)
    plan: MissionPlan = field(default_factory=MissionPlan)
    current_seq: int = 0
    generation: int = 0

    # -- queries --
    @property
    def count(self) -> int:
        return self.plan.count

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.plan.items

    def item(self, seq: int) -> MissionItem:
        """The stored item ``seq`` as uploaded (IndexError when out of range)."""
        if not 0 <= seq < self.count:
            raise IndexError(f"no mission item {seq} (count {self.count})")
        return self.plan.items[seq]

    @property
    def opaque_id(self) -> int:
        """CRC-32 of the stored items (MISSION_ACK/MISSION_COUNT opaque_id; 0 when empty)."""
        if not self.plan.items:
            return 0
        text = repr([(i.frame, i.command, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z) for i in self.plan.items])
        return zlib.crc32(text.encode()) or 1

    @staticmethod
    def check_type(mission_type: int, for_clear: bool = False) -> int | None:
        """None when ``mission_type`` is handled, else the MAV_MISSION_RESULT to answer."""
        if mission_type == MISSION_TYPE_MISSION or (for_clear and mission_type == MISSION_TYPE_ALL):
            return None
        return MISSION_UNSUPPORTED

    def check_count(self, count: int, mission_type: int = MISSION_TYPE_MISSION) -> MissionError | None:
        """Check a MISSION_COUNT before the transfer starts (type, capacity)."""
        code = self.check_type(mission_type)
        if code is not None:
            return MissionError(None, code, f"mission_type {mission_type} is not supported (only MISSION)")
        if count < 0:
            return MissionError(None, MISSION_INVALID, f"count {count} is negative")
        if count > self.cfg.mission_capacity:
            return MissionError(None, MISSION_NO_SPACE, f"{count} items exceed the capacity of {self.cfg.mission_capacity}")
        return None

    # -- changes --
    def replace(self, items: list[MissionItem] | tuple[MissionItem, ...], mission_type: int = MISSION_TYPE_MISSION) -> UploadResult:
        """Validate the whole upload and swap it in; on any error keep the old mission.

        ``result`` is the code of the first error (MISSION_ACK carries one code); ``errors``
        lists them all. The current item becomes the (first) item uploaded with current = 1,
        else seq 0, moved past a dropped home row.
        """
        err = self.check_count(len(items), mission_type)
        if err is not None:
            return UploadResult(err.result, (err,))
        wrong_type = [i for i in items if i.mission_type != mission_type]
        if wrong_type:
            e = MissionError(wrong_type[0].seq, MISSION_INVALID, f"item mission_type {wrong_type[0].mission_type} differs from the upload's {mission_type}")
            return UploadResult(e.result, (e,))
        plan, errors = validate_mission(items, self.geodesy, self.cfg)
        if plan is None:
            return UploadResult(errors[0].result, tuple(errors))
        self.plan = plan
        flagged = [i.seq for i in plan.items if i.current == 1]
        self.current_seq = self._normalise_seq(flagged[0] if flagged else 0)
        self.generation += 1
        return UploadResult(MISSION_ACCEPTED)

    def clear(self, mission_type: int = MISSION_TYPE_MISSION) -> int:
        """Clear the mission; returns the MAV_MISSION_RESULT for MISSION_ACK."""
        code = self.check_type(mission_type, for_clear=True)
        if code is not None:
            return code
        self.plan = MissionPlan()
        self.current_seq = 0
        self.generation += 1
        return MISSION_ACCEPTED

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (unchanged) when out of range.

        Selecting a dropped home row selects the first flown item.
        """
        if not 0 <= seq < self.count:
            return False
        self.current_seq = self._normalise_seq(seq)
        return True

    def _normalise_seq(self, seq: int) -> int:
        if self.plan.home_row_dropped and seq == 0 and self.count > 1:
            return 1
        return seq

    # -- settings (home, navigation limits) --
    def revalidated(self, geodesy: HomeGeodesy | None = None,
                    cfg: NavigationConfig | None = None) -> tuple[MissionPlan | None, list[MissionError]]:
        """The stored items validated again against another home (``geodesy``) and/or navigation
        ``cfg`` (default: the current ones): what such a change would make of the stored mission.

        The items are kept exactly as uploaded, so a global-frame item stays at its lat/lon (its
        local ENU position moves with home, as on PX4/ArduPilot), and a local-frame item stays at
        its offset from home.
        """
        geodesy = self.geodesy if geodesy is None else geodesy
        cfg = self.cfg if cfg is None else cfg
        if not self.plan.items:
            return MissionPlan(), []
        return validate_mission(self.plan.items, geodesy, cfg)

    def check_settings(self, geodesy: HomeGeodesy | None = None, cfg: NavigationConfig | None = None, *,
                       allow_plan_change: bool = True) -> str | None:
        """None when the stored mission stays valid under ``geodesy`` / ``cfg``; else why not
        (a refusal text for the parameter protocol).

        ``allow_plan_change`` False (a mission is being flown) also refuses a change that
        would alter the flown steps (the home-row rule, home).
        """
        plan, errors = self.revalidated(geodesy, cfg)
        if plan is None:
            return f"the stored mission would be invalid ({errors[0]}); clear or replace it first"
        if not allow_plan_change and _steps_key(plan) != _steps_key(self.plan):
            return "it would change the mission being flown"
        return None

    def apply_settings(self, geodesy: HomeGeodesy | None = None, cfg: NavigationConfig | None = None) -> bool:
        """Switch to a new home (``geodesy``) and/or navigation ``cfg``, re-deriving the flown steps
        from the stored items (see :meth:`revalidated`).

        Returns True when the steps changed; then ``generation`` increments (the mission is, for
        the commander, a new one). Raises ValueError (nothing changed) if the stored mission is
        invalid under the new settings: call :meth:`check_settings` first.
        """
        geodesy = self.geodesy if geodesy is None else geodesy
        cfg = self.cfg if cfg is None else cfg
        plan, errors = self.revalidated(geodesy, cfg)
        if plan is None:
            raise ValueError(f"stored mission invalid under the new settings: {errors[0]}")
        self.geodesy, self.cfg = geodesy, cfg
        if _steps_key(plan) == _steps_key(self.plan):
            return False
        self.plan = plan
        self.current_seq = self._normalise_seq(self.current_seq)
        self.generation += 1
        return True

    def subscribe(self, registry: Any, *, mission_flying: Callable[[], bool] = lambda: False,
                  on_plan_changed: Callable[[], None] = lambda: None) -> None:
        """Own the ``navigation`` and ``home`` sections of a parameter registry (anything with
        ``subscribe(section, apply, check=, owner=)``, i.e. :class:`~autopilot.param_registry.ParameterRegistry`).

        A change is refused when the stored mission would become invalid, or, while
        ``mission_flying()``, when it would change the steps being flown; once committed the
        steps are re-derived and ``on_plan_changed()`` is called if they changed.
        """
        flying_ok = lambda: not mission_flying()  # noqa: E731

        def check_navigation(nav: NavigationConfig) -> str | None:
            return self.check_settings(cfg=nav, allow_plan_change=flying_ok())

        def apply_navigation(nav: NavigationConfig) -> None:
            if self.apply_settings(cfg=nav):
                on_plan_changed()

        def check_home(home: Any) -> str | None:
            try:
                geodesy = HomeGeodesy.from_config(home)
            except ValueError as exc:
                return str(exc)
            return self.check_settings(geodesy=geodesy, allow_plan_change=flying_ok())

        def apply_home(home: Any) -> None:
            if self.apply_settings(geodesy=HomeGeodesy.from_config(home)):
                on_plan_changed()

        registry.subscribe("navigation", apply_navigation, check=check_navigation, owner="mission store")
        registry.subscribe("home", apply_home, check=check_home, owner="mission store")

    def remaining_steps(self) -> tuple[PlanStep, ...]:
        """The plan's steps from the current item on."""
        return self.plan.steps[self.plan.step_index_for_seq(self.current_seq):]
