"""Simulated time against wall time in the plant process (``sitl.server``): when a paced
lockstep frame is due, re-anchoring after a lag instead of catching up in a burst, and the
achieved speed-up (simulated / wall time) over an interval.

Pure: the server hands in the wall time it read (``time.monotonic``) and simulated time (us).
"""

from __future__ import annotations

#: A paced lockstep or free-running plant more than this far behind wall clock re-anchors
#: (frame t is due now) instead of catching up in a burst.
PACED_MAX_LAG_S = 0.2


class LockstepPacing:
    """Paced lockstep: frame at simulated time t is due at ``anchor + t / speedup`` of wall clock
    (``speedup`` 0: unpaced, every frame due at once)."""

    def __init__(self, speedup: float) -> None:
        self.wall_per_sim_us = 1e-6 / speedup if speedup > 0 else 0.0
        self.anchor_wall = 0.0  # wall time at which simulated time 0 (of the anchor) was due

    @property
    def paced(self) -> bool:
        return self.wall_per_sim_us > 0

    def restart(self, now: float) -> None:
        """Frame 0 (t = 0) is due ``now`` (start, plant reset)."""
        self.anchor_wall = now

    def due(self, t_us: int) -> float:
        """The wall time the frame at simulated time ``t_us`` is due."""
        return self.anchor_wall + t_us * self.wall_per_sim_us

    def reanchor_if_late(self, t_us: int, now: float, due: float) -> float | None:
        """The lag if the frame due at ``due`` goes out more than :data:`PACED_MAX_LAG_S` late
        at ``now`` (slow peer or CPU, or the peer was away): then it is due now (re-anchored),
        else None."""
        lag = now - due
        if lag <= PACED_MAX_LAG_S:
            return None
        self.anchor_wall = now - t_us * self.wall_per_sim_us
        return lag


class SpeedupMeter:
    """Simulated time over wall time since the start of the current interval."""

    def __init__(self) -> None:
        self.wall0 = 0.0
        self.sim0_us = 0

    def restart(self, now: float, t_us: int) -> None:
        self.wall0, self.sim0_us = now, t_us

    def lap(self, now: float, t_us: int) -> tuple[float | None, float]:
        """``(achieved speed-up or None if no wall time passed, interval length s)`` of the
        interval ending now; the next interval starts here."""
        dt = now - self.wall0
        achieved = max(0.0, (t_us - self.sim0_us) * 1e-6 / dt) if dt > 0 else None
        self.restart(now, t_us)
        return achieved, dt
