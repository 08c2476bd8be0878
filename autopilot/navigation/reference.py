"""Reference sources: the time-parametrized path the outer MPC tracks, with preview.

:class:`ReferenceSource` is the interface (the mission trajectory generator implements it too);
:class:`HelixReference` is the paper's timed helix (Eq. 19)::

    x_r = cos(t/2),  y_r = sin(t/2),  z_r = t/10        (|v| = sqrt(0.5^2 + 0.1^2) m/s)

Times are simulated seconds from the start of the flight (the flight core derives them from the
sample timestamps). Frames: world ENU, yaw psi about z (rad).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, Sequence, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from autopilot.navigation.trajectory import RefState


class ReferenceSource(Protocol):
    """A position/yaw reference with preview over the MPC horizon."""

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        """Positions r(t_s + i dt_s), i = 0..n-1, shape (n, 3), world ENU (m)."""
        ...

    def yaw_rad(self, t_s: float) -> float:
        """Yaw reference psi_r(t_s) (rad)."""
        ...


@runtime_checkable
class ReferenceWithState(Protocol):
    """A reference source that also gives its full state (position, velocity, acceleration,
    yaw) at a time: the trajectories of ``autopilot.navigation.trajectory`` and the commander's
    wrappers (telemetry reports it as the position target)."""

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray: ...

    def yaw_rad(self, t_s: float) -> float: ...

    def state(self, t_s: float) -> "RefState": ...


@runtime_checkable
class LevelReference(Protocol):
    """A reference flown on its altitude only with the attitude level (the commander's
    position-loss failsafe, ``autopilot.commander.planner.LevelTrajectory``): the flight core
    holds no horizontal position; ``trim_disturbance`` False: it does not cancel the estimated
    horizontal disturbance either (flies estimated-level, drifts with the wind)."""

    level_attitude: bool
    trim_disturbance: bool


_PROTOCOL_CACHE: dict[tuple[type, type], bool] = {}


def _conforms(obj: object, protocol: type) -> bool:
    """``isinstance(obj, protocol)`` for a runtime-checkable protocol, cached per type of ``obj``
    (typing's check walks the protocol's members on every call: ~20 us, every outer step and
    every telemetry snapshot). Valid for the classes here, whose members are class attributes,
    methods or attributes every ``__init__`` sets."""
    key = (type(obj), protocol)
    hit = _PROTOCOL_CACHE.get(key)
    if hit is None:
        hit = _PROTOCOL_CACHE[key] = isinstance(obj, protocol)
    return hit


def is_level_reference(obj: object) -> bool:
    """``obj`` is a :class:`LevelReference` (flown on its altitude only, level)."""
    return _conforms(obj, LevelReference)


def has_state(obj: object) -> bool:
    """``obj`` is a :class:`ReferenceWithState` (gives position, velocity, acceleration, yaw)."""
    return _conforms(obj, ReferenceWithState)


class HelixReference:
    """Eq. 19 generalised: center + radius (cos(w t), sin(w t)) + climb t, yaw held constant.

    Defaults are the paper's: radius 1 m, w = 0.5 rad/s, climb 0.1 m/s, center (0, 0, 0),
    yaw 0 rad.
    """

    def __init__(self, radius_m: float = 1.0, angular_rate_rad_s: float = 0.5,
                 climb_rate_m_s: float = 0.1, center_m: Sequence[float] = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, start_time_s: float = 0.0) -> None:
        self.radius_m = float(radius_m)
        self.w = float(angular_rate_rad_s)
        self.climb = float(climb_rate_m_s)
        self.center = np.asarray(center_m, float).reshape(3)
        self.yaw = float(yaw_rad)
        self.t0 = float(start_time_s)

    def position(self, t_s: float) -> np.ndarray:
        return self.preview(t_s, 0.0, 1)[0]

    def velocity(self, t_s: float) -> np.ndarray:
        tau = t_s - self.t0
        return np.array([-self.radius_m * self.w * np.sin(self.w * tau),
                         self.radius_m * self.w * np.cos(self.w * tau), self.climb])

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        tau = (t_s - self.t0) + dt_s * np.arange(n)
        out = np.empty((n, 3))
        out[:, 0] = self.center[0] + self.radius_m * np.cos(self.w * tau)
        out[:, 1] = self.center[1] + self.radius_m * np.sin(self.w * tau)
        out[:, 2] = self.center[2] + self.climb * tau
        return out

    def yaw_rad(self, t_s: float) -> float:
        return self.yaw


class HoverReference:
    """Hold one position and yaw."""

    def __init__(self, position_m: Sequence[float], yaw_rad: float = 0.0) -> None:
        self.p = np.asarray(position_m, float).reshape(3)
        self.yaw = float(yaw_rad)

    def position(self, t_s: float) -> np.ndarray:
        return self.p.copy()

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        return np.tile(self.p, (n, 1))

    def yaw_rad(self, t_s: float) -> float:
        return self.yaw
