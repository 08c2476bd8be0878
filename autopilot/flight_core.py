"""Flight-controller core: timestamped sensor frames in, rotor commands out (pure, no I/O).

One :class:`FlightCore` owns the cascade of paper Section 3:

    estimator (any StateEstimator) -> outer translational MPC (every outer period)
        -> attitude references (phi_r, theta_r from the MPC, psi_r from the reference)
        -> inner attitude MPC (every inner period) -> mixer -> RotorCommand

Scheduling uses the sample timestamps only (``frame.t_us``), never the wall clock: a controller
runs when at least its period (less half a frame of tolerance) has passed since its last run; the
first frame runs both. The reference time is the frame time in seconds since the plant started.

Ownership: this core is the only writer of its commands (``u``, ``omega_rad_s``), of its
controllers' state (resets, Delta-u memory), of the spool-up thrust and of the hints the
estimator gets (the :class:`~autopilot.nav_state.StateEstimator` protocol). The commander
decides -- armed, motors enabled, resting on the ground, land suspected, touchdown expected
(:class:`~autopilot.commander.types.VehicleStatus`, given with :meth:`FlightCore.set_status`)
-- and the core acts on it; :meth:`FlightCore.cut_motors` stops the commanded thrust at once
(a disarm decided after this frame's step: the estimator sees no thrust from then on).

Ground contact (``set_status`` / ``set_vehicle_state``, from the commander every frame): while
the vehicle rests on the ground (landed) or the motors are disabled, the rotors are commanded to
zero and the controllers are *held*: the Delta-u memory of both MPCs (previous inputs, attitude
references) is reset every frame, so nothing integrates against the ground, and the estimator is
told (``set_ground_contact``: zero-velocity update, no disturbance learning).

Spool-up (one owner, one value): when the controllers are released (a takeoff from the ground,
or motors enabled in the air) they start from the spool-up thrust :attr:`FlightCore.spool_thrust_n`
= the hover thrust of the nominal model over the estimated thrust gain (``m g / thrust_gain``,
:meth:`FlightCore.spool_thrust`): it is the collective thrust the estimator is told for the
first frame and the outer MPC's previous input (its Delta-u starts there); from then on the
outer MPC commands the thrust. A takeoff from the ground is *spooling* until lift-off
(``LIFTOFF_HEIGHT_M`` above the ground or climbing faster than ``LIFTOFF_SPEED_M_S``, at most
``SPOOL_MAX_S``): meanwhile the disturbance estimate is neither learnt nor compensated (the
ground reaction is not a disturbance) and the attitude references are level; the attitude loop
holds them against the ground (a torque-free spool-up until lift-off was tried and removed: it
made the lift-off depend on the frame the switch flipped, 51 mm between two noise-free runs
armed 96 frames apart). ``thrust_ratio`` (the commanded U1 over the
hover thrust learnt in flight) feeds the commander's land detector.

Failures (``docs/failures.md``): the estimator's :class:`~autopilot.estimation.health.AidingStatus`
and the control limits are summarised for the commander by :meth:`FlightCore.sensor_health`.
A :class:`~autopilot.navigation.reference.LevelReference` (the commander's position-loss failsafe: no position,
so no horizontal reference may be chased) is flown on its altitude only: the outer MPC sees no
horizontal error or velocity, so its attitude references are the trim that cancels the estimated
disturbance (level in truth: the disturbance estimate carries the attitude estimate's own tilt
error; yaw kept); with
no vertical aid either (no position and no baro fix) the collective thrust is held at most at
the learnt hover thrust, so a dead-reckoned altitude error can never make the vehicle climb
away (it sinks onto the ground at the descent speed instead). A failed IMU (no attitude or rate
measurement) flies with zero torques (equal rotors: no feedback can be trusted, so no torque is
commanded) and at most ``IMU_FAILED_THRUST_FRACTION`` of the hover thrust: it comes down where it
is within a couple of seconds (the hover thrust once it sinks faster than
``IMU_FAILED_DESCENT_M_S``), since its tilt drifts and any more thrust would fly it sideways.

Optional ``clock`` (a callable returning seconds, e.g. ``time.perf_counter``) only measures the
per-step cost of each MPC (build plus solve) for the benchmark figures; it never influences a
command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.control.attitude_mpc import AttitudeMpc
from autopilot.control.mixer import Mixer
from autopilot.control.plan import ControllerPlan
from autopilot.control.position_mpc import PositionMpc
from autopilot.nav_state import NavState, StateEstimator
from autopilot.navigation.reference import ReferenceSource, is_level_reference
from autopilot.samples import RotorCommand, SensorFrame, TruthState

if TYPE_CHECKING:
    from autopilot.commander.types import SensorHealth, VehicleStatus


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


#: Reference sources whose preview is a pure function of the time (no state changes between the
#: step and a later read of ``reference_m``): for these ``reference_m`` is evaluated on read.

#: Lift-off detection after a takeoff from the ground (height above the ground, climb speed).
LIFTOFF_HEIGHT_M = 0.1
LIFTOFF_SPEED_M_S = 0.3
#: A spool-up that has not lifted off after this long ends anyway (s).
SPOOL_MAX_S = 10.0
#: Hover thrust learning: low-pass time constant (s), learnt above this height over the ground (m).
HOVER_LEARN_TAU_S = 2.0
HOVER_LEARN_MIN_HEIGHT_M = 0.3
#: IMU failed: the collective thrust is held at most at this fraction of the learnt hover thrust
#: (the vehicle comes down quickly: with no attitude measurement its tilt drifts, and more
#: thrust would only turn into horizontal acceleration), at most the hover thrust once it
#: descends faster than :data:`IMU_FAILED_DESCENT_M_S` (m/s, from the remaining fixes).
IMU_FAILED_THRUST_FRACTION = 0.75
IMU_FAILED_DESCENT_M_S = 2.0
#: The outer MPC counts as at its tilt limit within this fraction of the angle limit.
TILT_LIMIT_FRACTION = 0.98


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
        self._outer_angle_limit = float(self.outer.u_max[1])
        self._hover_u1 = v.mass_kg * v.gravity_m_s2
        self._on_ground = False
        self._motors_enabled = True
        self._land_suspected = False
        self._land_u1_cap_n = 0.0
        self.reset()

    @property
    def reference_m(self) -> np.ndarray:
        """The reference position at the time of the last step (evaluated on first read)."""
        r = self._reference_m
        if r is None:
            ref, t_s = self._reference_at
            r = self._reference_m = ref.preview(t_s, 0.0, 1)[0]
        return r

    @reference_m.setter
    def reference_m(self, value: np.ndarray) -> None:
        self._reference_m = value

    def _set_reference_time(self, t_s: float) -> None:
        """``reference_m`` at ``t_s``, deferred to its first read (most frames nobody reads it:
        one preview per frame was ~10 % of the frame path). A trajectory that keeps state may
        answer differently once its ``update`` ran, so a reader reads it in the same frame before
        the commander's step (the process logs it so; ``sitl.evaluate`` has no commander)."""
        self._reference_at = (self.reference, t_s)
        self._reference_m = None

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
        self._outer_step_ref: tuple[int, np.ndarray] | None = None
        self._inner_step_us = 0
        self._plan_cache: tuple[int, ControllerPlan] | None = None  # (outer step us, its plan)
        self.hover_thrust_n = self._hover_u1  # learnt in flight (low-pass of U1)
        self.spool_thrust_n = self._hover_u1  # the spool-up thrust of the last release (N)
        self.thrust_ratio = 1.0  # U1 / hover_thrust_n (0 while held on the ground)
        self.held = False  # controllers held (landed or motors disabled) at the last step
        self.spooling = False  # takeoff from the ground in progress, not lifted off yet
        self._resting = False  # the last status: resting on the ground (a release spools up)
        self._spool_start_us = 0
        self._ground_z = 0.0
        self._last_t_us: int | None = None
        self.aiding = None  # the estimator's AidingStatus at the last step (None: not reported)
        self.mixer_saturated = False  # the mixer applied its priority at the last inner step
        self.outer_saturated = False  # the outer MPC at its tilt or thrust limit at its last step
        self.level_flight = False  # flying level on the altitude only (position lost / IMU failed)

    def set_status(self, status: "VehicleStatus") -> None:
        """The commander's :class:`~autopilot.commander.types.VehicleStatus` for the next step
        (see :meth:`set_vehicle_state`)."""
        self.set_vehicle_state(status.ground_contact, status.motors_enabled, status.land_suspected,
                               status.touchdown_expected, status.landed)

    def set_vehicle_state(self, on_ground: bool, motors_enabled: bool = True, land_suspected: bool = False,
                          touchdown_expected: bool = False, landed: bool | None = None) -> None:
        """The commander's view for the next step: landed on the ground (armed, ON_GROUND);
        whether the motors may run; whether the land detector suspects ground contact (the
        attitude references are then held level, so the inner MPC does not wind up against the
        ground); whether a touchdown is expected (told to the estimator). Leaving the ground
        (on_ground -> False while the motors run) starts a spool-up."""
        if land_suspected and not self._land_suspected:
            self._land_u1_cap_n = float(self.u[0])  # from now on thrust may only go down
        self._land_suspected = bool(land_suspected)
        self.estimator.set_touchdown_expected(bool(touchdown_expected) and not self._land_suspected)
        on_ground, motors_enabled = bool(on_ground), bool(motors_enabled)
        if self._resting and not on_ground and motors_enabled:
            self.spooling = True
            self._spool_start_us = self._last_t_us or 0
        self._on_ground = on_ground
        self._motors_enabled = motors_enabled
        # resting on the ground: held against it (armed, landed) or motors off while landed
        self._resting = on_ground or (not motors_enabled and bool(on_ground if landed is None else landed))

    def cut_motors(self) -> None:
        """The motors stop now (disarmed, or a new core installed before arming): no thrust, no
        torque, rotors at zero -- what the estimator is told as commanded from now on (also for
        the estimate-only frames before the next step). The next step holds the controllers as
        long as the commander keeps the motors disabled."""
        self.u = np.zeros(4)
        self.omega_rad_s = np.zeros(4)

    def spool_thrust(self) -> float:
        """The spool-up thrust (N): the nominal model's hover thrust over the estimated thrust
        gain, ``m g / thrust_gain`` (the thrust that carries the vehicle's weight)."""
        return self._hover_u1 / self._thrust_gain()

    def restart_controllers(self) -> None:
        """Release from held: both MPCs forget their Delta-u memory and start from the spool-up
        thrust (:meth:`spool_thrust`), level and without torque."""
        spool = self.spool_thrust_n = self.spool_thrust()
        self.outer.reset(np.array([spool, 0.0, 0.0]))
        self.inner.reset()
        self.u[0] = spool

    def note_skipped_frames(self, skipped: int) -> None:
        """The loop skipped ``skipped`` frames before this one (``autopilot.loop_timing``): the
        rotors ran late or held commands meanwhile, so the estimator must not learn a
        disturbance from the mismatch for a while."""
        if skipped > 0:
            self.estimator.note_late_commands()

    def _ground_contact(self, resting: bool, touching: bool) -> None:
        self.estimator.set_ground_contact(resting, touching)

    def _hold(self, frame: SensorFrame, truth: TruthState | None) -> RotorCommand:
        """On the ground / motors off: zero rotors, controllers reset (no Delta-u memory)."""
        nav = self._estimate(frame, truth, held=True)
        t_s = frame.t_us * 1e-6
        self._set_reference_time(t_s)
        self.inner.reset()
        self.outer.reset()
        self.u = np.zeros(4)
        self.omega_rad_s = np.zeros(4)
        self.attitude_ref_rad = np.array([0.0, 0.0, float(nav.euler_rad[2])])
        self._last_inner_us = self._last_outer_us = None  # both run at the first frame after
        self.thrust_ratio = 0.0
        self.held = True
        self.mixer_saturated = self.outer_saturated = False
        self.spooling = False
        if self._on_ground:
            self._ground_z = float(nav.pos_m[2])
        return RotorCommand(frame=frame.frame, t_us=frame.t_us, omega_rad_s=self.omega_rad_s.copy())

    def _thrust_gain(self) -> float:
        """The estimated thrust gain the outer MPC flies on (1.0: none, or not compensating)."""
        g = self.nav.thrust_gain if self.nav is not None else 1.0
        return g if self.outer.compensate and g > 0.0 else 1.0

    def controller_plan(self) -> ControllerPlan | None:
        """Both MPCs' predictions at their last steps (world ENU; see
        :class:`~autopilot.control.plan.ControllerPlan`), or None while the controllers are held
        (on the ground, motors off) or before their first steps. Computed from the MPCs' step
        data on the first call after an outer step (read-only: the steps do not use it; the
        inner prediction is the one of the inner step at that call) and kept until the next
        outer step, so any number of readers costs at most one prediction per outer step."""
        outer_res, inner_res, step = self.last_outer_result, self.last_inner_result, self._outer_step_ref
        if self.held or outer_res is None or inner_res is None or step is None:
            return None
        cached = self._plan_cache
        if cached is not None and cached[0] == step[0]:
            return cached[1]
        pos, vel = self.outer.predicted_path(outer_res)
        y_inner = self.inner.mpc.predict(inner_res.plan)
        plan = ControllerPlan(
            outer_t_us=step[0], outer_dt_s=self.outer_dt_s, position_enu_m=pos, velocity_enu_m_s=vel,
            reference_enu_m=np.array(step[1], dtype=float), outer_inputs=np.array(outer_res.plan, dtype=float),
            yaw_rad=float(self.attitude_ref_rad[2]), inner_t_us=self._inner_step_us,
            inner_dt_s=self.inner_period_us * 1e-6, attitude_rad=y_inner[:, :3].copy(),
            body_rates_rad_s=y_inner[:, 3:6].copy(), inner_inputs=np.array(inner_res.plan, dtype=float))
        self._plan_cache = (step[0], plan)
        return plan

    # ------------------------------------------------------------------------------------------
    def _due(self, last: int | None, t_us: int, period_us: int) -> bool:
        return last is None or t_us - last >= period_us - self.inner_period_us // 2

    def observe(self, frame: SensorFrame, truth: TruthState | None = None) -> NavState:
        """Estimator only, for a frame the loop could not control in time (a newer one is
        already waiting, see ``autopilot.loop_timing``): the estimator integrates its IMU sample
        over the sample's true interval and applies its fixes with the thrust that was actually
        commanded meanwhile; controllers, command and scheduling are untouched."""
        return self._estimate(frame, truth, held=self._on_ground or not self._motors_enabled)

    def _estimate(self, frame: SensorFrame, truth: TruthState | None, held: bool) -> NavState:
        """The estimator update with the ground-contact flags and the collective thrust actually
        commanded (zero while ``held`` on the ground or with the motors off); sets ``nav``."""
        if held:
            self._ground_contact(self._on_ground, self._on_ground)
            u1 = 0.0
        else:
            self._ground_contact(False, self.spooling)
            u1 = float(self.u[0])
        self.nav = nav = self.estimator.update(frame, u1, truth)
        self.aiding = self.estimator.aiding()
        return nav

    @property
    def imu_failed(self) -> bool:
        """The estimator declared its IMU failed (no attitude or rate measurement)."""
        a = self.aiding
        return a is not None and not a.imu_ok

    def sensor_health(self, base: "SensorHealth | None" = None) -> "SensorHealth":
        """The commander's :class:`SensorHealth` at the last step: ``base`` (the process's view,
        e.g. fixes arriving) combined with the estimator's aiding and input checks and this
        core's control limits."""
        from autopilot.commander.types import SensorHealth  # the commander's vocabulary (no cycle)

        b = base if base is not None else SensorHealth()
        a = self.aiding
        nav = self.nav
        att_err = 0.0
        if nav is not None and not self.held:
            e = nav.euler_rad
            r = self.attitude_ref_rad
            att_err = max(abs(float(e[0]) - float(r[0])), abs(float(e[1]) - float(r[1])))
        sat = self.mixer_saturated and not self.held
        if a is None:
            return SensorHealth(b.imu_ok, b.position_ok, b.heading_ok, b.baro_ok, b.imu_fault, b.estimator_ok,
                                sat, sat or (self.outer_saturated and not self.held), att_err)
        return SensorHealth(
            imu_ok=b.imu_ok and a.imu_ok, position_ok=b.position_ok and a.position_ok,
            heading_ok=b.heading_ok and a.heading_ok, baro_ok=b.baro_ok and a.baro_ok,
            imu_fault=a.imu_fault or b.imu_fault, estimator_ok=a.core_ok,
            mixer_saturated=sat, control_saturated=sat or (self.outer_saturated and not self.held),
            attitude_error_rad=att_err,
        )

    def step(self, frame: SensorFrame, truth: TruthState | None = None) -> RotorCommand:
        t_us = frame.t_us
        self._last_t_us = t_us
        if self._on_ground or not self._motors_enabled:
            return self._hold(frame, truth)
        if self.held:  # released: spool-up thrust, no Delta-u memory
            self.held = False
            self.restart_controllers()
        nav = self._estimate(frame, truth, held=False)
        if self.spooling and (float(nav.pos_m[2]) > self._ground_z + LIFTOFF_HEIGHT_M
                              or float(nav.vel_m_s[2]) > LIFTOFF_SPEED_M_S
                              or (t_us - self._spool_start_us) * 1e-6 > SPOOL_MAX_S):
            self.spooling = False
        t_s = t_us * 1e-6
        self._set_reference_time(t_s)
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
        d = None if self.spooling else nav.disturbance_accel_m_s2  # not compensated on the ground
        pos, vel = nav.pos_m, nav.vel_m_s
        level_ref = self.reference if is_level_reference(self.reference) else None
        level = self.imu_failed or (level_ref is not None and bool(level_ref.level_attitude))
        self.level_flight = level
        if level:
            # altitude only: no horizontal error or velocity to act on, so the MPC plans only
            # the tilt that cancels the estimated disturbance. That trim is what "level" is: the
            # disturbance estimate (from the accelerometer and the thrust model, no fixes needed)
            # also carries the attitude estimate's own tilt error, and the hover attitude flown
            # with fixes was this trim; an estimated-level attitude would drift off at g times
            # that error.
            ref = np.array(ref, dtype=float)
            ref[:, 0] = float(pos[0])
            ref[:, 1] = float(pos[1])
            vel = np.array([0.0, 0.0, float(vel[2])])
            if d is not None and (self.imu_failed or (level_ref is not None and not level_ref.trim_disturbance)):
                # told not to fight the wind (beyond the limits): fly estimated-level, drift
                d = np.array([0.0, 0.0, float(d[2])])
        res = o.step(pos, vel, float(nav.euler_rad[2]), ref, d, nav.euler_rad[:2], nav.thrust_gain)
        self._outer_step_ref = (int(t_s * 1e6 + 0.5), ref)  # (step time us, the reference it tracked)
        if clock:
            self.timing.outer_us.append((clock() - t0) * 1e6)
        self.counters.outer_steps += 1
        if res.fallback:
            self.counters.outer_fallbacks += 1
        self.last_outer_result = res
        self.u[0] = res.u[0]
        if self._land_suspected:
            # Ground contact suspected: hold the collective thrust non-increasing (as ArduPilot and
            # PX4 keep the throttle low while the land detector decides), so a late estimate of
            # the stop cannot spin the rotors up again on the ground.
            self._land_u1_cap_n = min(self._land_u1_cap_n, float(res.u[0]))
            self.u[0] = self._land_u1_cap_n
            o.u_prev[0] = self._land_u1_cap_n
        if (not self.spooling and float(nav.pos_m[2]) > self._ground_z + HOVER_LEARN_MIN_HEIGHT_M
                and abs(float(nav.vel_m_s[2])) < 1.0):
            self.hover_thrust_n += self.outer_dt_s / (HOVER_LEARN_TAU_S + self.outer_dt_s) * (
                float(res.u[0]) - self.hover_thrust_n)
        a = self.aiding
        if self.imu_failed:
            frac = 1.0 if float(nav.vel_m_s[2]) < -IMU_FAILED_DESCENT_M_S else IMU_FAILED_THRUST_FRACTION
            self.u[0] = min(float(self.u[0]), frac * self.hover_thrust_n)
            o.u_prev[0] = self.u[0]
        elif level and a is not None and not a.position_ok and not (a.baro_ok and self.config.sensors.baro.enabled):
            # nothing measures the altitude: never more than hover thrust, so an altitude
            # error of the dead reckoning cannot make the vehicle climb (it sinks instead)
            self.u[0] = min(float(self.u[0]), self.hover_thrust_n)
            o.u_prev[0] = self.u[0]
        self.thrust_ratio = float(self.u[0]) / max(self.hover_thrust_n, 1e-6)  # as applied
        lim = self._outer_angle_limit
        self.outer_saturated = (float(res.u[0]) >= float(o.u_max[0]) * TILT_LIMIT_FRACTION
                                or abs(float(res.u[1])) >= lim * TILT_LIMIT_FRACTION
                                or abs(float(res.u[2])) >= lim * TILT_LIMIT_FRACTION)
        if self.imu_failed:
            self.attitude_ref_rad = np.array([0.0, 0.0, float(nav.euler_rad[2])])
            o.u_prev[1:] = 0.0
        elif self._land_suspected or self.spooling:
            # ground contact suspected / spool-up on the ground: level, nothing to integrate
            self.attitude_ref_rad = np.array([0.0, 0.0, float(nav.euler_rad[2])])
            o.u_prev[1:] = 0.0
        else:
            self.attitude_ref_rad = np.array([res.u[1], res.u[2], self.reference.yaw_rad(t_s)])
        tol = 1e-6
        if any(u < lo - tol or u > hi + tol for u, lo, hi in zip(np.asarray(res.u, float).tolist(), np.asarray(o.u_min, float).tolist(),
                                                  np.asarray(o.u_max, float).tolist())):
            self.counters.input_violations += 1

    def _run_inner(self, nav: NavState) -> None:
        clock = self.clock
        t0 = clock() if clock else 0.0
        e = nav.euler_rad
        if self.imu_failed:
            # no attitude or rate measurement: any torque would be open loop, so none (the
            # rotors turn equally, the vehicle keeps the attitude it had); thrust only
            self.inner.reset()
            self.counters.inner_steps += 1
            self.u[1:] = 0.0
            omega, saturated = self.mixer.mix(self.u)
            self.mixer_saturated = saturated
            self.omega_rad_s = omega
            return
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
        self._inner_step_us = self._last_t_us or 0
        self.u[1:] = cmd.torques_nm
        omega, saturated = self.mixer.mix(self.u)
        self.mixer_saturated = saturated
        if saturated:
            self.counters.mixer_saturations += 1
        self.omega_rad_s = omega
        # |torque| beyond its limit (plain floats: NaN compares false, as with numpy)
        if any(abs(a) > b + 1e-6 for a, b in zip(np.asarray(cmd.torques_nm, float).tolist(), np.asarray(self.inner.u_max, float).tolist())):
            self.counters.input_violations += 1
        if abs(float(e[0])) > self._angle_limit or abs(float(e[1])) > self._angle_limit:
            self.counters.attitude_violations += 1
