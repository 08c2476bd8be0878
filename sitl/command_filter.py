"""Which rotor commands the plant process (``sitl.server``) accepts, and the counters of what it
did with every message (published in CLOCK, printed in the status line).

A command answers one frame of one plant session (epoch): the plant accepts the answer to the
frame it serves and ignores, counting each reason, a command for another session (sent before a
restart), for a frame not published yet, for the frame already answered (a duplicate) or for an
older one (stale). Pure: the server decodes and applies.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from autopilot import plant_link as pl

log = logging.getLogger("sitl")


@dataclass
class LinkCounters:
    commands_accepted: int = 0
    duplicate: int = 0        # command for a frame already answered / already applied
    stale: int = 0            # command for an older frame (out of order, late)
    future: int = 0           # command for a frame not published yet
    wrong_epoch: int = 0      # command answering another plant session (before a restart)
    malformed: int = 0        # bad magic/version/size/type/instance or non-finite values
    resends: int = 0          # lockstep re-publications of an unanswered frame
    hellos: int = 0
    motor_cuts: int = 0       # free-running only: command timeouts that cut spinning motors
    restarts: int = 0         # plant resets requested by the autopilot
    peer_restarts: int = 0    # autopilot epoch changes seen on accepted commands
    overruns: int = 0         # paced lockstep or free-running: > 0.2 s behind wall clock, re-anchored
    sim_settings: int = 0     # SIM settings handed to the plant
    sim_rejected: int = 0     # SIM settings refused (unknown name, out of range); also in malformed
    malformed_reasons: dict = field(default_factory=dict)

    @property
    def ignored(self) -> int:
        return self.duplicate + self.stale + self.future + self.wrong_epoch

    def count_malformed(self, reason: str) -> int:
        """One more malformed message, for ``reason`` (an exception name); the new total."""
        self.malformed += 1
        self.malformed_reasons[reason] = self.malformed_reasons.get(reason, 0) + 1
        return self.malformed

    def count_ignored(self, reason: str, msg: pl.CommandMessage, k: int) -> None:
        """One more command ignored for ``reason`` (a :func:`classify` result) while serving
        frame ``k``; logged (the first ten and every thousandth at INFO)."""
        setattr(self, reason, getattr(self, reason) + 1)
        n = self.ignored
        level = logging.INFO if n <= 10 or n % 1000 == 0 else logging.DEBUG
        log.log(level, "ignored %s command for frame %d (epoch %08x) while at frame %d (%d ignored so far)",
                reason, msg.command.frame, msg.plant_epoch, k, n)

    def summary(self) -> str:
        return (f"accepted={self.commands_accepted} duplicate={self.duplicate} stale={self.stale} "
                f"future={self.future} wrong_epoch={self.wrong_epoch} malformed={self.malformed} "
                f"resends={self.resends} motor_cuts={self.motor_cuts} restarts={self.restarts} "
                f"peer_restarts={self.peer_restarts} overruns={self.overruns} sim={self.sim_settings} "
                f"sim_rejected={self.sim_rejected}")


def classify(msg: pl.CommandMessage, epoch: int, k: int, last_applied: int) -> str:
    """'ok' or the reason a command is ignored by plant session ``epoch`` serving frame ``k``
    whose last applied command answered ``last_applied`` (lockstep: ``k - 1``): one of the
    :class:`LinkCounters` fields ``wrong_epoch``, ``future``, ``duplicate``, ``stale``."""
    if msg.plant_epoch != epoch:
        return "wrong_epoch"
    f = msg.command.frame
    if f > k:
        return "future"
    if f == last_applied:
        return "duplicate"
    if f < last_applied:
        return "stale"
    return "ok"
