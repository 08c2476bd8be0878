"""What the flight core's steps have to tell the ground station, rate-limited on simulated time: a
step that could not run (the estimator had no input) and the IMU gaps the estimator bridged or
re-initialised after. The process logs and says what comes back."""

from __future__ import annotations

import math

from autopilot.commander.types import Severity
from autopilot.nav_state import ImuGapCounts

#: At most one text of a kind per this much simulated time.
REPORT_INTERVAL_S = 5.0


class CoreReports:
    """Report state of the flight core in use (:meth:`new_estimator` when it is replaced)."""

    def __init__(self) -> None:
        self._last_error_s = -math.inf
        self._last_gap_text_s = -math.inf
        self._gaps_reported = self._resets_reported = 0

    def new_estimator(self) -> None:
        """A new estimator counts its gaps from zero."""
        self._gaps_reported = self._resets_reported = 0

    def step_error(self, t_us: int, exc: Exception) -> str | None:
        """The text for a flight-core step that could not run, at most every
        :data:`REPORT_INTERVAL_S` (the vehicle cannot arm meanwhile: no estimate converges)."""
        t_s = t_us * 1e-6
        if t_s - self._last_error_s < REPORT_INTERVAL_S and self._last_error_s <= t_s:
            return None
        self._last_error_s = t_s
        return f"Flight core step skipped: {exc}"

    def estimator_gaps(self, counts: ImuGapCounts | None, t_us: int) -> list[tuple[str, Severity]]:
        """Texts for the IMU gaps the estimator reports since the last call: every
        re-initialisation, the bridged gaps at most every :data:`REPORT_INTERVAL_S`."""
        if counts is None:
            return []
        out = []
        gaps, resets = counts.bridged, counts.resets
        if resets > self._resets_reported:
            self._resets_reported = resets
            out.append((f"EKF: IMU gap of {counts.last_gap_s:.2f} s, position and velocity "
                        f"re-initialised from the next fix", Severity.WARNING))
        if gaps > self._gaps_reported:
            t_s = t_us * 1e-6
            if t_s - self._last_gap_text_s >= REPORT_INTERVAL_S:
                self._last_gap_text_s = t_s
                out.append((f"EKF: {gaps - self._gaps_reported} IMU gap(s) bridged, last "
                            f"{counts.last_gap_s * 1e3:.0f} ms: covariance inflated", Severity.NOTICE))
                self._gaps_reported = gaps
        return out
