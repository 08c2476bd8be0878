"""The plant as the autopilot's loop sees it: which plant session (epoch) it serves and the answer
it last sent, what the plant's CLOCK said, the plant's truth payloads, and how fresh the slow
fixes are.

Bookkeeping only (no I/O, no clock reads): the process hands in the messages and the wall time
it read; what is to be reported comes back as text for the process to log and say.

- :class:`PlantSession`: the plant epoch and the last :class:`Answer` (a lockstep re-send of the
  answered frame gets the same answer again; a new epoch is a restarted plant);
- :class:`PlantClock`: the latest CLOCK status (set in a zenoh thread), the wall time of the
  last sensor frame (plant silence), and what changed in the CLOCK worth a STATUSTEXT;
- :class:`TruthCache`: the undecoded truth payloads of the last frames (set in a zenoh thread),
  decoded only when used, the last one decoded kept;
- :class:`SensorFreshness`: the last position and heading fixes and their age.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from autopilot.commander.types import SensorHealth, Severity
from autopilot.loop_timing import SpeedupMonitor

if TYPE_CHECKING:  # the link package loads late (autopilot.process)
    from autopilot.plant_link import ClockStatus, SensorMessage, TruthMessage

#: A slow sensor silent this long (simulated time) is unhealthy.
SENSOR_STALE_S = 0.5
#: Truth payloads kept by frame: pruned to the newest ``TRUTH_KEEP`` when more than
#: ``TRUTH_KEEP_MAX`` are held.
TRUTH_KEEP, TRUTH_KEEP_MAX = 32, 64


@dataclass(frozen=True)
class Answer:
    """The rotor command last sent to the plant: a lockstep re-send of that frame gets it again."""

    epoch: int  # plant epoch it answered
    frame: int  # sensor frame number it answered
    omega: np.ndarray  # rotor speeds sent (rad/s)


class PlantSession:
    """The plant epoch served and the answer last sent in it."""

    def __init__(self) -> None:
        self.epoch: int | None = None  # None: no plant seen yet
        self.last_answer: Answer | None = None

    def is_restart(self, epoch: int) -> bool:
        """A frame of another plant session than the one served (the plant restarted)."""
        return self.epoch is not None and epoch != self.epoch

    def begin(self, epoch: int) -> bool:
        """Serve plant session ``epoch`` from now on; True if it is a new one (the first plant or
        a restarted one: the answers of the old one are void)."""
        if epoch == self.epoch:
            return False
        self.epoch = epoch
        self.last_answer = None
        return True

    def answered(self, msg: SensorMessage) -> Answer | None:
        """The answer already sent for this frame or a later one of its session (None: not
        answered yet)."""
        last = self.last_answer
        if last is not None and last.epoch == msg.epoch and msg.frame.frame <= last.frame:
            return last
        return None

    def frames_lost_before(self, msg: SensorMessage) -> int:
        """Frames of this session between the last answered one and ``msg`` that never reached
        the loop (queue overflow, a lossy link)."""
        last = self.last_answer
        if last is None or last.epoch != msg.epoch:
            return 0
        return max(0, msg.frame.frame - last.frame - 1)

    def record(self, msg: SensorMessage, omega: np.ndarray) -> None:
        self.last_answer = Answer(msg.epoch, msg.frame.frame, omega)


class PlantClock:
    """The plant's CLOCK status and the silence of its sensor frames.

    ``status`` is assigned by the link's zenoh thread (one reference assignment) and read by the
    loop; :meth:`news` reads each new status once.
    """

    def __init__(self) -> None:
        self.status: ClockStatus | None = None  # the plant's last clock status (zenoh thread)
        self.speedup = SpeedupMonitor()
        self.last_frame_wall: float | None = None  # wall time of the last sensor frame
        self._seen: ClockStatus | None = None
        self._stopping_said = False  # "Plant stopping" said for the current stop
        self._period_said: int | None = None  # the plant frame period last checked (us)

    def frame_arrived(self, wall: float) -> None:
        self.last_frame_wall = wall

    def silence_s(self, wall: float) -> float:
        """Wall time since the last sensor frame (inf before the first)."""
        return float("inf") if self.last_frame_wall is None else wall - self.last_frame_wall

    @property
    def lockstep(self) -> bool:
        """The plant said it runs in lockstep and is not stopping: its silence is a pause."""
        from autopilot.plant_link import Mode, PlantState

        clock = self.status
        return clock is not None and clock.mode == Mode.LOCKSTEP and clock.state != PlantState.STOPPING

    def news(self, expected_period_us: int) -> list[tuple[int, Severity, str]]:
        """What a new CLOCK status (if one arrived) has to report, as ``(log level, severity,
        text)``: lockstep falling below 90 % of the requested speed-up (and back), the plant
        announcing it is stopping (once per stop), and a frame period that is not
        ``expected_period_us`` (once per value: every filter and controller period would be
        wrong)."""
        status = self.status
        if status is None or status is self._seen:
            return []
        self._seen = status
        from autopilot.plant_link import Mode, PlantState

        out: list[tuple[int, Severity, str]] = []
        text = self.speedup.update(status.mode == Mode.LOCKSTEP, status.speedup, status.achieved_speedup)
        if text is not None:
            out.append((logging.WARNING, Severity.WARNING if self.speedup.slow else Severity.NOTICE, text))
        stopping = status.state == PlantState.STOPPING
        if stopping and not self._stopping_said:
            out.append((logging.WARNING, Severity.WARNING,
                        f"Plant stopping at t={status.t_us * 1e-6:.2f} s (simulator closing its link)"))
        self._stopping_said = stopping
        period = int(status.frame_period_us)
        if period != expected_period_us and period != self._period_said:
            out.append((logging.ERROR, Severity.CRITICAL,
                        f"Plant frame period {period} us, expected {expected_period_us} us "
                        "(sensors.imu.rate_hz differs between plant and autopilot)"))
        self._period_said = period
        return out


class TruthCache:
    """The plant's truth payloads by frame, undecoded (decoded only when used).

    :meth:`store` runs in a zenoh thread; ``decode_payload`` is the link's decoder (None when
    there is no link yet).
    """

    def __init__(self, decode_payload: Callable[[bytes], TruthMessage | None]) -> None:
        self.latest: bytes | None = None  # the plant's last truth payload
        self.by_frame: dict[int, bytes] = {}  # frame -> undecoded truth payload
        self._decode_payload = decode_payload
        self._decoded: tuple[bytes | None, Any] = (None, None)  # (payload, TruthState) last decoded

    def store(self, frame: int, data: bytes) -> None:
        self.latest = data
        raw = self.by_frame
        raw[frame] = data
        if len(raw) > TRUTH_KEEP_MAX:
            for k in sorted(raw)[:-TRUTH_KEEP]:
                raw.pop(k, None)

    def payload(self, frame: int) -> bytes | None:
        """The payload of ``frame``, else the latest one."""
        return self.by_frame.get(frame, self.latest)

    def decode(self, data: bytes | None) -> Any:
        """The TruthState of a raw truth payload (None if absent or malformed); the last one is cached."""
        if data is None:
            return None
        last, truth = self._decoded
        if data is not last:
            msg = self._decode_payload(data)
            truth = None if msg is None else msg.truth
            self._decoded = (data, truth)
        return truth


class SensorFreshness:
    """The last position and heading fixes (simulated time) and whether they are fresh."""

    def __init__(self) -> None:
        self.pos_t_us: int | None = None
        self.head_t_us: int | None = None
        self.pos_fix_m: np.ndarray | None = None  # the last position fix (kept across a restart)

    def note(self, frame: Any) -> None:
        if frame.position is not None:
            self.pos_t_us = frame.t_us
            self.pos_fix_m = np.asarray(frame.position.pos_m, float)
        if frame.heading is not None:
            self.head_t_us = frame.t_us

    def forget_times(self) -> None:
        """A restarted plant: no fix of the new session yet."""
        self.pos_t_us = self.head_t_us = None

    def health(self, t_us: int) -> SensorHealth:
        """The process's view at ``t_us``: a fix older than :data:`SENSOR_STALE_S` is stale."""
        def fresh(last: int | None) -> bool:
            return last is not None and (t_us - last) * 1e-6 <= SENSOR_STALE_S

        return SensorHealth(imu_ok=True, position_ok=fresh(self.pos_t_us), heading_ok=fresh(self.head_t_us))
