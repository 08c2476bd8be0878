"""Bookkeeping of the mission being flown (pure): which stored mission, the item in progress,
the items reached, and the MISSION_CURRENT state derived from them.

A run is *active* while AUTO flies it; leaving AUTO pauses it (the next AUTO entry restarts
from the store's current item). A mission uploaded while one flies does not change the run: the
run remembers the store ``generation`` it flies, and MISSION_CURRENT reports NOT_STARTED for
the new mission until it is started.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.commander.types import MissionSource, MissionState


def mission_valid(mission: MissionSource) -> bool:
    """The store holds a mission with something to fly."""
    plan = mission.plan
    return mission.count > 0 and plan is not None and len(plan.steps) > 0


@dataclass
class MissionRun:
    active: bool = False  # AUTO flies it
    complete: bool = False  # it was flown to its end
    generation: int | None = None  # the store generation being (or last) flown
    seq: int = 0  # the item in progress
    reached: set[int] = field(default_factory=set)  # items reported reached (once each)

    def start(self, seq: int, generation: int) -> None:
        """Fly ``generation`` of the stored mission from item ``seq``."""
        self.active = True
        self.complete = False
        self.generation = generation
        self.seq = int(seq)
        self.reached = set()

    @property
    def continues(self) -> bool:
        """Active and not finished (it may land on an item and take off again)."""
        return self.active and not self.complete

    def first_reach(self, seq: int) -> bool:
        """Record item ``seq`` reached; True the first time (report MISSION_ITEM_REACHED)."""
        if seq in self.reached:
            return False
        self.reached.add(seq)
        return True

    def finish(self) -> bool:
        """The flown mission ended; True the first time (report it)."""
        if not self.active or self.complete:
            return False
        self.complete = True
        return True

    def progress(self, mission: MissionSource, in_auto: bool) -> tuple[int, int, MissionState]:
        """(current seq, total, state) for MISSION_CURRENT, given the store and the mode."""
        total = mission.count
        if total == 0:
            return 0, 0, MissionState.NO_MISSION
        if self.complete and self.generation == mission.generation:
            return max(0, total - 1), total, MissionState.COMPLETE
        if self.active and self.generation == mission.generation:
            return self.seq, total, MissionState.ACTIVE if in_auto else MissionState.PAUSED
        return mission.current_seq, total, MissionState.NOT_STARTED
