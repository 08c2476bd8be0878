"""Control-loop timing: what to do with a backlog of sensor frames, overrun accounting, and the
loop's step figures (:class:`LoopStats`).

Pure (no I/O, no clock reads): the process hands in the frames that are waiting and the
simulated time; durations it measured on the wall clock are passed in as numbers.

Why this exists. With a free-running plant (``sitl --free-running``), sensor frames arrive at
the plant's pace whether or not the autopilot keeps up. The loop used to take them strictly in
order from a 1024-deep queue: once a ground station stole enough CPU for the queue to fill, every
command was computed on a frame tens to hundreds of milliseconds old and reached the plant that
much later. The inner attitude loop (250 Hz) and the altitude loop are not stable with that delay,
so the vehicle oscillated and flew away, and nothing said so. A flight controller acts on the
newest sample: :func:`plan_backlog` feeds the older frames to the estimator only (so it knows
exactly which time each IMU sample covers), drops what is too old to be worth integrating (the
estimator then sees a gap and inflates its covariance), and runs the controllers once, on the
newest frame. Frames that were not controlled are *overruns*, counted by :class:`OverrunMonitor`,
which also tells the commander when they are sustained (the overrun failsafe).

In lockstep the plant waits for every answer, so a backlog never forms and no frame is an overrun:
a slow loop only makes the simulation slower (the achieved speed-up says so).
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Sequence, TypeVar

import numpy as np

T = TypeVar("T")

#: At most this many frames older than the newest are fed to the estimator in one loop pass
#: (about 32 ms of IMU at 250 Hz); older ones are dropped and the estimator bridges the gap.
MAX_CATCHUP_FRAMES = 8


@dataclass(frozen=True)
class BacklogPlan(Generic[T]):
    """How to serve the frames waiting at one loop pass (oldest first in ``estimate_only``)."""

    estimate_only: tuple[T, ...]  # fed to the estimator, not controlled, not answered
    dropped: int                  # frames too old to use at all (the estimator sees a gap)
    control: T                    # the newest frame: estimated, controlled and answered

    @property
    def skipped(self) -> int:
        """Frames that got no command of their own (overruns)."""
        return len(self.estimate_only) + self.dropped


def plan_backlog(frames: Sequence[T], max_catchup: int = MAX_CATCHUP_FRAMES) -> BacklogPlan[T]:
    """Plan one loop pass over ``frames`` (waiting frames, oldest first, at least one)."""
    if not frames:
        raise ValueError("plan_backlog needs at least one frame")
    older = frames[:-1]
    keep = older[-max_catchup:] if max_catchup > 0 else ()
    return BacklogPlan(tuple(keep), len(older) - len(keep), frames[-1])


class OverrunLevel(enum.IntEnum):
    OK = 0          # every frame of the window was controlled
    OVERRUN = 1     # some frames of the window were skipped (reported)
    SUSTAINED = 2   # more than the allowed fraction skipped for ``sustain_s`` (failsafe)


@dataclass(frozen=True)
class OverrunStatus:
    level: OverrunLevel
    skipped_total: int        # frames never controlled since start
    skipped_window: int       # ... within the last window
    window_fraction: float    # skipped / (skipped + controlled) within the last window
    worst_step_s: float       # longest loop pass within the window (wall seconds, as measured)

    @property
    def healthy(self) -> bool:
        return self.level == OverrunLevel.OK


class OverrunMonitor:
    """Counts frames the loop could not serve in time over a sliding window of simulated time.

    Args:
        window_s: length of the sliding window (simulated seconds).
        max_fraction: skipped fraction of the window's frames above which the loop is failing.
        sustain_s: failing continuously this long (simulated seconds) -> ``SUSTAINED``.
    """

    def __init__(self, window_s: float = 1.0, max_fraction: float = 0.2, sustain_s: float = 1.0) -> None:
        if window_s <= 0 or not 0 <= max_fraction <= 1 or sustain_s < 0:
            raise ValueError("OverrunMonitor: window_s > 0, 0 <= max_fraction <= 1, sustain_s >= 0")
        self.window_us = int(round(window_s * 1e6))
        self.max_fraction = float(max_fraction)
        self.sustain_us = int(round(sustain_s * 1e6))
        self.reset()

    def reset(self) -> None:
        self._events: deque[tuple[int, int]] = deque()  # (t_us, skipped) per controlled pass
        self._worst: deque[tuple[int, float]] = deque()  # (t_us, step_s), step_s decreasing: window max
        self._controlled = 0
        self._skipped = 0
        self.skipped_total = 0
        self.controlled_total = 0
        self._failing_since_us: int | None = None
        self.status = OverrunStatus(OverrunLevel.OK, 0, 0, 0.0, 0.0)

    def record(self, t_us: int, skipped: int, step_s: float = 0.0) -> OverrunStatus:
        """One loop pass that controlled the frame at ``t_us`` after skipping ``skipped`` older
        ones; ``step_s`` is how long the pass took (wall seconds, for the report only).

        O(1) amortised per pass (it runs every frame): window sums are kept incrementally and the
        window's longest pass by a monotonic deque; the status object is reused while unchanged.
        """
        skipped = max(0, int(skipped))
        t_us = int(t_us)
        step_s = float(step_s)
        events = self._events
        if events and t_us < events[-1][0]:  # the clock went back (plant restart)
            events.clear()
            self._worst.clear()
            self._controlled = self._skipped = 0
            self._failing_since_us = None
        events.append((t_us, skipped))
        worst = self._worst
        while worst and worst[-1][1] <= step_s:
            worst.pop()
        worst.append((t_us, step_s))
        self._controlled += 1
        self._skipped += skipped
        self.controlled_total += 1
        self.skipped_total += skipped
        horizon = t_us - self.window_us
        while events[0][0] <= horizon:
            old = events.popleft()
            self._controlled -= 1
            self._skipped -= old[1]
        while worst[0][0] <= horizon:
            worst.popleft()
        total = self._controlled + self._skipped
        frac = self._skipped / total if total else 0.0
        failing = frac > self.max_fraction
        if failing:
            if self._failing_since_us is None:
                self._failing_since_us = t_us
        else:
            self._failing_since_us = None
        if failing and t_us - self._failing_since_us >= self.sustain_us:
            level = OverrunLevel.SUSTAINED
        elif self._skipped > 0:
            level = OverrunLevel.OVERRUN
        else:
            level = OverrunLevel.OK
        st = self.status
        w = worst[0][1]
        if (st.level is not level or st.skipped_total != self.skipped_total or st.skipped_window != self._skipped
                or st.window_fraction != frac or st.worst_step_s != w):
            self.status = st = OverrunStatus(level, self.skipped_total, self._skipped, frac, w)
        return st




class SpeedupMonitor:
    """Watches the plant's achieved speed-up against the requested one (lockstep, paced).

    Fed with each clock status (about 1 Hz); :meth:`update` returns a message to report when the
    run falls below ``threshold`` of the request for ``samples`` consecutive statuses, and when it
    is back, else None. Unpaced runs (requested 0) and free-running plants are never "slow".
    """

    def __init__(self, threshold: float = 0.9, samples: int = 3) -> None:
        self.threshold = float(threshold)
        self.samples = int(samples)
        self.slow = False
        self._run = 0
        self.achieved = 0.0
        self.requested = 0.0

    def update(self, lockstep: bool, requested: float, achieved: float) -> str | None:
        self.requested, self.achieved = float(requested), float(achieved)
        if not lockstep or requested <= 0 or achieved <= 0:
            self._run = 0
            return None
        below = achieved < self.threshold * requested
        self._run = self._run + 1 if below else 0
        if below and not self.slow and self._run >= self.samples:
            self.slow = True
            return (f"Simulation slower than requested: x{achieved:.2f} of x{requested:g} "
                    f"(CPU-bound; lockstep, no frame skipped)")
        if not below and self.slow:
            self.slow = False
            return f"Simulation back at the requested speed: x{achieved:.2f} of x{requested:g}"
        return None


@dataclass
class LoopStats:
    """The loop's counters and the durations of its steps (measured by the process, wall and
    thread CPU time); the newest 50 000 to 100 000 steps are kept."""

    frames: int = 0
    resends: int = 0
    plant_restarts: int = 0
    skipped: int = 0        # frames not controlled (a newer one was already waiting): overruns
    estimate_only: int = 0  # ... of which the estimator still saw
    step_s: list = field(default_factory=list)
    step_cpu_s: list = field(default_factory=list)  # the same steps in this thread's CPU time
    window_start: int = 0  # index into step_s of the current measurement window

    KEEP = 50000  # steps kept when more than twice as many are held

    def record_step(self, step_s: float, cpu_s: float) -> None:
        self.step_s.append(step_s)
        self.step_cpu_s.append(cpu_s)
        if len(self.step_s) > 2 * self.KEEP:
            del self.step_s[:self.KEEP]
            del self.step_cpu_s[:self.KEEP]
            self.window_start = max(0, self.window_start - self.KEEP)

    def take_window(self) -> "LoopStats":
        """The counters with the steps since the previous call (a measurement window); the next
        window starts now."""
        w = LoopStats(self.frames, self.resends, self.plant_restarts, self.skipped, self.estimate_only,
                      self.step_s[self.window_start:], self.step_cpu_s[self.window_start:])
        self.window_start = len(self.step_s)
        return w

    def summary(self, limit: int | None = 20000) -> str:
        """Counters and the step figures of the last ``limit`` steps (None: all kept)."""
        if not self.step_s:
            return "no frames"
        k = -limit if limit else 0
        a = np.array(self.step_s[k:]) * 1e3
        text = (f"frames {self.frames}, resends {self.resends}, plant restarts {self.plant_restarts}, "
                f"skipped {self.skipped} (estimated {self.estimate_only}), "
                f"loop step ms p50 {np.percentile(a, 50):.3f} p99 {np.percentile(a, 99):.3f} max {a.max():.3f}")
        if self.step_cpu_s:
            c = np.array(self.step_cpu_s[k:]) * 1e3
            text += f", cpu ms p50 {np.percentile(c, 50):.3f} p99 {np.percentile(c, 99):.3f}"
        return text


__all__ = ["BacklogPlan", "LoopStats", "MAX_CATCHUP_FRAMES", "OverrunLevel", "OverrunMonitor", "OverrunStatus",
           "SpeedupMonitor", "plan_backlog"]
