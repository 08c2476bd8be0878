"""Failsafes (``FailsafeConfig``), pure logic on simulated time and the process's link facts.

* Plant link lost (no sensor frame for ``plant_timeout_s``) while armed -> motors cut and disarm
  (EMERGENCY when it happened in flight); disarmed, only reported.
* Estimator unhealthy for ``estimator_timeout_s`` while flying -> LAND (only reported when the
  reference is already descending onto the ground).
* Fence breach (``fence_alt_max_m`` above home, ``fence_radius_m`` from home) -> RTL.
* GCS heartbeat lost for ``gcs_timeout_s`` (after one was seen, ``gcs_action`` != 0) while
  flying -> RTL / LAND / LOITER.
* Control loop overrunning (frames skipped, ``autopilot.loop_timing``) -> reported at once
  (STATUSTEXT, ``loop_ok`` for SYS_STATUS) and every ``OVERRUN_REPORT_INTERVAL_S``; sustained
  while flying -> BRAKE (hold here), then LAND if it has not recovered after ``overrun_hold_s``
  (``overrun_action``; or LAND at once, or report only).

Each check reads the vehicle through :class:`FailsafeView` and returns the actions to take, in
order (:class:`Say`, :class:`EnterMode`, :class:`Disarm`); the commander carries them out
before the next check runs, so each check sees the previous one's effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from autopilot.commander.types import DisarmReason, LinkStatus, Severity
from autopilot.failsafe_config import (
    GCS_ACTION_LAND,
    GCS_ACTION_LOITER,
    GCS_ACTION_NONE,
    GCS_ACTION_RTL,
    OVERRUN_ACTION_LAND,
    OVERRUN_ACTION_REPORT,
    FailsafeConfig,
)
from autopilot.loop_timing import OverrunLevel, OverrunStatus
from autopilot.modes import FlightMode
from autopilot.nav_state import NavState

#: An ongoing control-loop overrun is re-reported this often (simulated seconds).
OVERRUN_REPORT_INTERVAL_S = 5.0
#: Modes that already bring the vehicle down (a failsafe does not switch away from them).
LANDING_MODES = frozenset({FlightMode.LAND, FlightMode.RTL})
#: The mode each ``gcs_action`` switches to (unknown values: RTL).
GCS_ACTION_MODE: dict[int, FlightMode] = {
    GCS_ACTION_RTL: FlightMode.RTL,
    GCS_ACTION_LAND: FlightMode.LAND,
    GCS_ACTION_LOITER: FlightMode.LOITER,
}


# ---- actions -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Say:
    """Send a STATUSTEXT."""

    text: str
    severity: Severity = Severity.INFO


@dataclass(frozen=True, slots=True)
class EnterMode:
    """Switch to ``mode`` (the "Mode X (reason)" STATUSTEXT names ``reason``)."""

    mode: FlightMode
    reason: str


@dataclass(frozen=True, slots=True)
class Disarm:
    """Disarm now (motors cut)."""

    reason: DisarmReason


FailsafeAction = Say | EnterMode | Disarm


class FailsafeView(Protocol):
    """What the failsafes read of the vehicle (implemented by the commander)."""

    @property
    def fs(self) -> FailsafeConfig: ...

    @property
    def t_s(self) -> float: ...  # simulated time (s)

    @property
    def armed(self) -> bool: ...

    @property
    def flying(self) -> bool: ...

    @property
    def mode(self) -> FlightMode: ...

    @property
    def link(self) -> LinkStatus: ...

    @property
    def nav(self) -> NavState | None: ...

    @property
    def pos_m(self) -> np.ndarray: ...  # estimated position (world ENU, m)

    def reference_z_now(self) -> float: ...  # the reference's z now (m)


def fence_breached(cfg: FailsafeConfig, pos_m: np.ndarray) -> bool:
    """``pos_m`` (ENU, m, home at the origin) is above ``fence_alt_max_m`` or farther than
    ``fence_radius_m`` horizontally from home (whether or not the fence is enabled)."""
    return float(pos_m[2]) > cfg.fence_alt_max_m or math.hypot(float(pos_m[0]), float(pos_m[1])) > cfg.fence_radius_m


@dataclass
class FailsafeLatch:
    """Which failsafes have fired (each acts once per occurrence) and their timers (simulated s)."""

    estimator_bad_since_s: float | None = None
    estimator_triggered: bool = False
    fence_triggered: bool = False
    gcs_triggered: bool = False
    plant_triggered: bool = False
    overrun_reported_s: float | None = None  # last overrun STATUSTEXT
    overrun_triggered: bool = False
    overrun_hold_since_s: float | None = None  # the failsafe's BRAKE hold started


class Failsafes:
    """The failsafe checks and their latched state (see the module docstring)."""

    def __init__(self) -> None:
        self.latch = FailsafeLatch()
        self.emergency = False  # the plant link was lost in flight (MAV_STATE_EMERGENCY)
        self.loop_ok = True  # the control loop serves every frame (SYS_STATUS control health)
        self.loop_status: OverrunStatus | None = None

    def rearm(self) -> None:
        """A new flight: every latch cleared but the plant link's (still lost or not)."""
        self.latch = FailsafeLatch(plant_triggered=self.latch.plant_triggered)

    @property
    def critical(self) -> bool:
        """A failsafe other than the plant link has fired (MAV_STATE_CRITICAL while armed)."""
        la = self.latch
        return la.estimator_triggered or la.fence_triggered or la.gcs_triggered or la.overrun_triggered

    def plant(self, v: FailsafeView) -> list[FailsafeAction]:
        latch = self.latch
        silence = v.link.plant_silence_s
        if silence > v.fs.plant_timeout_s:
            if latch.plant_triggered:
                return []
            latch.plant_triggered = True
            if v.armed:
                self.emergency = v.flying
                return [Say(f"Plant link lost for {silence:.1f} s: motors cut", Severity.CRITICAL),
                        Disarm(DisarmReason.PLANT_LINK_LOST)]
            if math.isfinite(silence):
                return [Say(f"Plant link lost (no sensor data for {silence:.1f} s)", Severity.WARNING)]
            return [Say("Plant link: no sensor data yet (is the plant running?)", Severity.WARNING)]
        if latch.plant_triggered and v.nav is not None:
            latch.plant_triggered = False
            self.emergency = False
            return [Say("Plant link restored", Severity.NOTICE)]
        return []

    def estimator(self, v: FailsafeView, nav: NavState) -> list[FailsafeAction]:
        latch = self.latch
        if nav.healthy:
            latch.estimator_bad_since_s = None
            latch.estimator_triggered = False
            return []
        if latch.estimator_bad_since_s is None:
            latch.estimator_bad_since_s = v.t_s
        if (not v.flying or latch.estimator_triggered
                or v.t_s - latch.estimator_bad_since_s < v.fs.estimator_timeout_s):
            return []
        latch.estimator_triggered = True
        if v.reference_z_now() <= 0.0:
            # Already descending onto the ground (LAND, RTL or a mission's land item):
            # switching to LAND would change nothing but the mission state.
            return [Say("Estimator unhealthy while landing", Severity.WARNING)]
        actions: list[FailsafeAction] = [Say("Failsafe: estimator unhealthy -> LAND", Severity.CRITICAL)]
        if v.mode != FlightMode.LAND:
            actions.append(EnterMode(FlightMode.LAND, "estimator failsafe"))
        return actions

    def fence(self, v: FailsafeView) -> list[FailsafeAction]:
        cfg = v.fs
        if not cfg.fence_enabled or not v.flying:
            return []
        pos = v.pos_m
        breach = fence_breached(cfg, pos)
        if not breach:
            self.latch.fence_triggered = False
            return []
        if self.latch.fence_triggered:
            return []
        self.latch.fence_triggered = True
        alt = float(pos[2])
        what = f"altitude {alt:.1f} m" if alt > cfg.fence_alt_max_m else f"distance {math.hypot(pos[0], pos[1]):.1f} m"
        actions: list[FailsafeAction] = [Say(f"Failsafe: fence breach ({what}) -> RTL", Severity.CRITICAL)]
        if v.mode not in LANDING_MODES:
            actions.append(EnterMode(FlightMode.RTL, "fence"))
        return actions

    def gcs(self, v: FailsafeView) -> list[FailsafeAction]:
        action = int(v.fs.gcs_action)
        silence = v.link.gcs_silence_s
        if action == GCS_ACTION_NONE or silence is None:
            return []
        if silence <= v.fs.gcs_timeout_s:
            if self.latch.gcs_triggered:
                self.latch.gcs_triggered = False
                return [Say("GCS link restored", Severity.NOTICE)]
            return []
        if not v.flying or self.latch.gcs_triggered:
            return []
        self.latch.gcs_triggered = True
        target = GCS_ACTION_MODE.get(action, FlightMode.RTL)
        actions: list[FailsafeAction] = [Say(f"Failsafe: GCS lost {silence:.1f} s -> {target.name}", Severity.CRITICAL)]
        # LAND already comes down where it is: an RTL failsafe does not fly it home again.
        if v.mode != target and not (target == FlightMode.RTL and v.mode == FlightMode.LAND):
            actions.append(EnterMode(target, "GCS failsafe"))
        return actions

    def overrun(self, v: FailsafeView, loop: OverrunStatus) -> list[FailsafeAction]:
        """Report frames the loop could not control in time; act when it is sustained."""
        self.loop_status = loop
        latch = self.latch
        actions: list[FailsafeAction] = []
        if loop.level == OverrunLevel.OK:
            if not self.loop_ok:
                self.loop_ok = True
                latch.overrun_reported_s = None
                actions.append(Say("Control loop keeps up again", Severity.NOTICE))
            if latch.overrun_triggered:
                latch.overrun_triggered = False
                if latch.overrun_hold_since_s is not None:
                    latch.overrun_hold_since_s = None
                    actions.append(Say("Overrun failsafe: loop recovered, holding position", Severity.NOTICE))
            return actions
        self.loop_ok = False
        if latch.overrun_reported_s is None or v.t_s - latch.overrun_reported_s >= OVERRUN_REPORT_INTERVAL_S:
            latch.overrun_reported_s = v.t_s
            actions.append(Say(f"Control loop overrun: {loop.skipped_window} frames skipped in 1 s "
                               f"({100.0 * loop.window_fraction:.0f} %, worst pass {loop.worst_step_s * 1e3:.0f} ms)",
                               Severity.WARNING))
        action = int(v.fs.overrun_action)
        if loop.level != OverrunLevel.SUSTAINED or action == OVERRUN_ACTION_REPORT or not v.flying:
            return actions
        if not latch.overrun_triggered:
            latch.overrun_triggered = True
            if v.mode in LANDING_MODES:
                actions.append(Say("Failsafe: control loop overrun while landing", Severity.CRITICAL))
            elif action == OVERRUN_ACTION_LAND:
                actions += [Say("Failsafe: control loop overrun -> LAND", Severity.CRITICAL),
                            EnterMode(FlightMode.LAND, "overrun failsafe")]
            else:
                hold_s = float(v.fs.overrun_hold_s)
                latch.overrun_hold_since_s = v.t_s
                actions += [Say(f"Failsafe: control loop overrun -> BRAKE, LAND in {hold_s:.0f} s", Severity.CRITICAL),
                            EnterMode(FlightMode.BRAKE, "overrun failsafe")]
            return actions
        since = latch.overrun_hold_since_s
        if since is not None and v.t_s - since >= float(v.fs.overrun_hold_s):
            latch.overrun_hold_since_s = None
            if v.mode == FlightMode.BRAKE:
                actions += [Say("Failsafe: control loop still overrunning -> LAND", Severity.CRITICAL),
                            EnterMode(FlightMode.LAND, "overrun failsafe")]
        return actions
