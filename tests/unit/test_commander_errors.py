"""Errors on the commander's control and safety paths surface: a trajectory that fails is not
read as "reference at z = 0" (which the land detector and the estimator failsafe would take for
a landing) nor silently replaced by the vehicle's own state."""

from __future__ import annotations

import numpy as np
import pytest
from test_commander import Sim

from autopilot.commander import LandedState
from autopilot.modes import FlightMode


class _BrokenTrajectory:
    """Delegates to a working trajectory but fails where a trajectory bug would."""

    def __init__(self, inner, fail_preview: bool = False, fail_state: bool = False) -> None:
        self.inner = inner
        self.kind = inner.kind
        self.fail_preview = fail_preview
        self.fail_state = fail_state

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        if self.fail_preview:
            raise RuntimeError("trajectory bug (preview)")
        return self.inner.preview(t_s, dt_s, n)

    def preview_states(self, t_s: float, dt_s: float, n: int):
        return self.inner.preview_states(t_s, dt_s, n)

    def yaw_rad(self, t_s: float) -> float:
        return self.inner.yaw_rad(t_s)

    def state(self, t_s: float):
        if self.fail_state:
            raise RuntimeError("trajectory bug (state)")
        return self.inner.state(t_s)

    def update(self, t_s, nav, landed):
        return self.inner.update(t_s, nav, landed)


def _hovering(alt_m: float = 2.0) -> Sim:
    """Hovering in GUIDED at ``alt_m`` (m above home)."""
    s = Sim().boot()
    assert s.c.arm().ok and s.c.takeoff(max(alt_m, 1.0)).ok
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    assert s.c.guided_target([0.0, 0.0, alt_m]).ok
    assert s.run_until(lambda: abs(s.pos[2] - alt_m) < 1e-3, 10.0)
    return s


def test_a_failing_reference_preview_raises_instead_of_reading_as_ground() -> None:
    s = _hovering()
    s.c.reference = _BrokenTrajectory(s.c.reference, fail_preview=True)
    with pytest.raises(RuntimeError, match="preview"):
        s.c.step(s.t_us + 20_000, s.nav(), s.c.link)
    assert s.c.landed_state == LandedState.IN_AIR and s.c.armed  # not taken for a landing


def test_touchdown_expected_does_not_hide_a_failing_reference() -> None:
    s = _hovering(0.3)  # below touchdown_alt_m (0.5 m): the reference decides
    assert s.c.touchdown_expected  # low and not commanded up
    s.c.reference = _BrokenTrajectory(s.c.reference, fail_preview=True)
    with pytest.raises(RuntimeError, match="preview"):
        _ = s.c.touchdown_expected


def test_a_failing_reference_state_raises_on_a_mode_change() -> None:
    s = _hovering()
    s.c.reference = _BrokenTrajectory(s.c.reference, fail_state=True)
    with pytest.raises(RuntimeError, match="state"):
        s.c.set_mode(FlightMode.LOITER)


def test_start_state_falls_back_to_the_vehicle_only_when_far_from_the_reference() -> None:
    """The expected case (vehicle more than 1 m from the reference) still starts from the vehicle."""
    s = _hovering()
    s.offset = np.array([2.0, 0.0, 0.0])  # pushed 2 m east of its reference
    s.step()
    assert s.c.set_mode(FlightMode.LOITER).ok
    assert s.c.reference.state(s.t_us * 1e-6).pos_enu_m[0] == pytest.approx(2.0, abs=0.01)


# ---- the MAVLink command boundary ---------------------------------------------------------------


class _FailingPoll:
    def poll(self, now_s: float) -> tuple[bool, int, int]:
        raise RuntimeError("calibration bug")


class _Target:
    """Starts a long-running command whose poll fails, or fails at once."""

    def __init__(self, fail_now: bool) -> None:
        self.fail_now = fail_now

    def execute(self, cmd, now_s: float):
        from autopilot.mavlink.commands import IN_PROGRESS, Outcome

        if self.fail_now:
            raise ValueError("handler bug")
        return Outcome(IN_PROGRESS, running=_FailingPoll())


@pytest.mark.parametrize("fail_now", [True, False], ids=["execute", "poll"])
def test_a_failing_command_handler_is_acked_failed_and_reported(fail_now: bool) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from autopilot.mavlink.commands import FAILED, Command, CommandDispatcher

    sent, texts = [], []
    d = CommandDispatcher(_Target(fail_now), lambda msg, link: sent.append(msg),
                          statustext=lambda sev, text: texts.append((sev, text)))
    cmd = Command(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, mavlink.MAV_FRAME_GLOBAL, False, 0, 0,
                  (255, 190))
    d.dispatch(cmd, 0.0)
    d.tick(0.1)
    assert sent[-1].result == FAILED and d.stats.errors == 1
    assert texts == [(mavlink.MAV_SEVERITY_ERROR, f"command {cmd.command} failed: "
                      + ("handler bug" if fail_now else "calibration bug"))]
