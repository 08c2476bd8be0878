"""Flight-controller core: timestamped sensor frames in, rotor commands out (pure, no I/O).

One :class:`FlightCore` owns the cascade of paper Section 3:

    estimator (any StateEstimator) -> outer translational MPC (every outer period)
        -> attitude references (phi_r, theta_r from the MPC, psi_r from the reference)
        -> inner attitude MPC (every inner period) -> mixer -> RotorCommand

Scheduling uses the sample timestamps only (``frame.t_us``), never the wall clock: a controller
runs when at least its period (less half a frame of tolerance) has passed since its last run; the
first frame runs both. The reference time is the frame time in seconds since the plant started.

Optional ``clock`` (a callable returning seconds, e.g. ``time.perf_counter``) only measures the
per-step cost of each MPC (build plus solve) for the benchmark figures; it never influences a
command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.control.attitude_mpc import AttitudeMpc
from autopilot.control.mixer import Mixer
from autopilot.control.position_mpc import PositionMpc
from autopilot.nav_state import NavState, StateEstimator
from autopilot.navigation.reference import ReferenceSource
from autopilot.samples import RotorCommand, SensorFrame, TruthState


@dataclass
class CoreCounters:
    """Event counters since the last reset."""

    inner_steps: int = 0
    outer_steps: int = 0
    inner_fallbacks: int = 0
    outer_fallbacks: int = 0
    input_violations: int = 0      # a command outside a hard input/rate/rotor limit (should stay 0)
    attitude_violations: int = 0   # inner steps with |phi| or |theta| beyond the angle limit
    mixer_saturations: int = 0     # the mixer had to apply its priority

    @property
    def solver_fallbacks(self) -> int:
        return self.inner_fallbacks + self.outer_fallbacks

    @property
    def constraint_violations(self) -> int:
        return self.input_violations + self.attitude_violations


@dataclass
class TimingStats:
    """Per-step cost (microseconds) of each MPC, recorded only when a clock was given."""

    inner_us: list = field(default_factory=list)
    outer_us: list = field(default_factory=list)

    @staticmethod
    def _pct(values: list, q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    def summary(self) -> dict[str, float]:
        return {
            "inner_step_us_p50": self._pct(self.inner_us, 50), "inner_step_us_p99": self._pct(self.inner_us, 99),
            "outer_step_us_p50": self._pct(self.outer_us, 50), "outer_step_us_p99": self._pct(self.outer_us, 99),
        }


class FlightCore:
    """Cascade MPC flight controller (see module docstring).

    Attributes after each :meth:`step`: ``u`` (U1..U4, N and N m), ``attitude_ref_rad``
    (phi_r, theta_r, psi_r), ``reference_m`` (the reference position at the frame time), ``nav``
    (the last NavState), ``omega_rad_s`` (the last rotor command), ``counters``, ``timing``.
    """

    def __init__(self, config: Config, estimator: StateEstimator, reference: ReferenceSource,
                 clock: Callable[[], float] | None = None) -> None:
        self.config = config
        self.estimator = estimator
        self.reference = reference
        self.clock = clock
        v = config.vehicle
        c = config.controller
        self.inner = AttitudeMpc(v, c)
        self.outer = PositionMpc(v, c)
        self.mixer = Mixer(v.thrust_coeff_n_s2, v.drag_coeff_nm_s2, v.arm_length_m, v.omega_max_rad_s)
        self.inner_period_us = int(round(1e6 / c.inner_rate_hz))
        self.outer_period_us = int(round(1e6 / c.outer_rate_hz))
        self.outer_dt_s = 1.0 / c.outer_rate_hz
        self._angle_limit = c.inner.angle_limit_rad
        self._hover_u1 = v.mass_kg * v.gravity_m_s2
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        self.inner.reset()
        self.outer.reset()
        self.u = np.array([self._hover_u1, 0.0, 0.0, 0.0])
        self.attitude_ref_rad = np.zeros(3)
        self.reference_m = np.zeros(3)
        self.nav: NavState | None = None
        w0 = self.mixer.hover_speed(self.config.vehicle.mass_kg, self.config.vehicle.gravity_m_s2)
        self.omega_rad_s = np.full(4, w0)
        self.counters = CoreCounters()
        self.timing = TimingStats()
        self._last_inner_us: int | None = None
        self._last_outer_us: int | None = None
        self.last_inner_result = None
        self.last_outer_result = None

    # ------------------------------------------------------------------------------------------
    def _due(self, last: int | None, t_us: int, period_us: int) -> bool:
        return last is None or t_us - last >= period_us - self.inner_period_us // 2

    def step(self, frame: SensorFrame, truth: TruthState | None = None) -> RotorCommand:
        t_us = frame.t_us
        nav = self.estimator.update(frame, float(self.u[0]), truth)
        self.nav = nav
        t_s = t_us * 1e-6
        self.reference_m = self.reference.preview(t_s, 0.0, 1)[0]
        if self._due(self._last_outer_us, t_us, self.outer_period_us):
            self._run_outer(nav, t_s)
            self._last_outer_us = t_us
        if self._due(self._last_inner_us, t_us, self.inner_period_us):
            self._run_inner(nav)
            self._last_inner_us = t_us
        return RotorCommand(frame=frame.frame, t_us=t_us, omega_rad_s=self.omega_rad_s.copy())

    def _run_outer(self, nav: NavState, t_s: float) -> None:
        clock = self.clock
        t0 = clock() if clock else 0.0
        o = self.outer
        ref = self.reference.preview(t_s + self.outer_dt_s, self.outer_dt_s, o.hp)
        d = nav.disturbance_accel_m_s2
        res = o.step(nav.pos_m, nav.vel_m_s, float(nav.euler_rad[2]), ref, d, nav.euler_rad[:2])
        if clock:
            self.timing.outer_us.append((clock() - t0) * 1e6)
        self.counters.outer_steps += 1
        if res.fallback:
            self.counters.outer_fallbacks += 1
        self.last_outer_result = res
        self.u[0] = res.u[0]
        self.attitude_ref_rad = np.array([res.u[1], res.u[2], self.reference.yaw_rad(t_s)])
        tol = 1e-6
        if np.any(res.u < o.u_min - tol) or np.any(res.u > o.u_max + tol):
            self.counters.input_violations += 1

    def _run_inner(self, nav: NavState) -> None:
        clock = self.clock
        t0 = clock() if clock else 0.0
        e = nav.euler_rad
        w = self.omega_rad_s
        w_sum = float(w[0] - w[1] + w[2] - w[3])
        cmd = self.inner.step(e, nav.body_rates_rad_s, self.attitude_ref_rad, float(self.u[0]), w_sum)
        if clock:
            self.timing.inner_us.append((clock() - t0) * 1e6)
        res = cmd.result
        self.counters.inner_steps += 1
        if res.fallback:
            self.counters.inner_fallbacks += 1
        self.last_inner_result = res
        self.u[1:] = cmd.torques_nm
        omega, saturated = self.mixer.mix(self.u)
        if saturated:
            self.counters.mixer_saturations += 1
        self.omega_rad_s = omega
        if np.any(np.abs(cmd.torques_nm) > self.inner.u_max + 1e-6):
            self.counters.input_violations += 1
        if abs(float(e[0])) > self._angle_limit or abs(float(e[1])) > self._angle_limit:
            self.counters.attitude_violations += 1
