"""The pure plant: dynamics + atmosphere + sensors + parameter uncertainty, on simulated time.

No I/O, no clock reads. One :meth:`Plant.advance` call holds a rotor command for one sensor-frame
period (``steps_per_frame`` RK4 steps at ``scenario.plant.integration_rate_hz``) and returns the
next :class:`~autopilot.samples.SensorFrame`.

Time: ``t_us`` is ``frame * frame_period_us``; integration step ``n`` ends at
``n * frame_period_us / steps_per_frame`` (rounded to whole microseconds for sample stamps).

Randomness: ``numpy.random.SeedSequence(seed).spawn(7)`` gives independent streams for, in order,
the parameter draw, the turbulence, the IMU, the position fix, the heading, the barometer and the
IMU's garbage failure (``SIM_IMU_FAIL`` 3; the first six are those of ``spawn(6)``). The same seed
reproduces a run exactly (also after :meth:`Plant.reset`); adding draws to one component does not
change the others.

Run-time settings (SIM, ``docs/failures.md``, names and ranges in
:mod:`autopilot.plant_link.sim_settings`): :meth:`Plant.set_sim` validates and queues a setting;
the queued settings take effect at the start of the next :meth:`Plant.advance` (the frame it
returns is the first one computed with them; :attr:`Plant.sim_event` names them for the truth
log) and are kept across :meth:`Plant.reset`. Effects:

- ``SIM_WIND_SPD`` / ``SIM_WIND_DIR``: the horizontal mean wind, ``SPD`` m/s coming from ``DIR``
  degrees clockwise from north (wind from 0 deg blows towards -y, ENU); its vertical part stays
  the scenario's. ``SIM_WIND_TURB``: one Dryden sigma on every axis (filter states kept).
  ``SIM_GUST_SPD`` > 0: a 1-cosine gust of that peak starting at the frame start, from
  ``SIM_GUST_DIR``, lasting ``SIM_GUST_LEN`` s. ``SIM_DRAG_LIN``: the linear drag on every axis.
- ``SIM_ENGINE_MUL`` on the rotors of the ``SIM_ENGINE_FAIL`` mask (bit 0 = rotor 1): those
  rotors' speed commands are scaled by sqrt(MUL) after clipping, so in steady state their thrust
  b Omega^2 and drag torque d Omega^2 are MUL times the commanded ones (0: the motor stops, through
  the motor lag as a real one spins down; the truth shows the actual rotor speeds).
- ``SIM_MASS_SCALE`` / ``SIM_INERTIA_SCL``: factors on the scenario's (after uncertainty) mass and
  Ixx, Iyy, Izz (``Plant.vehicle`` keeps the scenario's values).
- ``SIM_GPS_DISABLE`` / ``SIM_MAG_DISABLE`` / ``SIM_BARO_DISABLE``: frames stop carrying position /
  heading / baro samples (presence bit clear); the sensors keep measuring (random streams aligned).
- ``SIM_IMU_FAIL``, ``SIM_IMU_NOISE``, ``SIM_GYR_BIAS_*``, ``SIM_ACC_BIAS_*``: see
  :class:`sitl.sensors.ImuSensor`.

Parameter uncertainty (``scenario.uncertainty``): ``scale`` multiplies m, l, b, d, Ixx, Iyy, Izz,
J by the given factors; ``random`` draws each factor uniformly in [1 - p, 1 + p] (p =
``random_percent`` / 100). ``Plant.vehicle`` holds the result; ``config.vehicle`` (the controller's
nominal values) is untouched. The rotor speed limit is a property of the motors, so it stays the
nominal ``config.vehicle.omega_max_rad_s`` (about 1004 rad/s); ``Plant.vehicle.max_total_thrust_n``
is scaled with b accordingly, so ``Plant.vehicle.omega_max_rad_s`` equals that same limit.

Order inside one integration step: the wind at the step start (mean + turbulence + gusts) and the
drag on the air-relative velocity of the step-start state are held over the step (drag time
constants m / c are seconds, the step is 1 ms). Turbulence advances once per frame, at the frame
start (see :mod:`sitl.atmosphere`). Slow sensors measure at the end of steps whose index their
divider divides; the IMU measures at the end of the frame.

Speed: for the rigid-body model the integration loop of one frame (wind, drag, ground contact,
RK4, specific force) runs in the compiled kernel :func:`sitl.kernels.rb_frame` (numba; compiled
or loaded from its cache when the first ``Plant`` is built, never mid-flight); the paper model,
or ``SITL_NO_NUMBA=1``, runs the pure-Python :mod:`sitl.dynamics` models. Both give the same
results to floating-point tolerance (same operation order). ``self.dynamics`` stays the
authoritative state holder either way (its ``x``/``omega``/``on_ground`` are updated after every
frame).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from autopilot.plant_link import sim_settings
from autopilot.samples import SensorFrame, TruthState
from autopilot.vehicle_config import VehicleParams
from sitl import kernels
from sitl.atmosphere import Atmosphere
from sitl.dynamics import QuadrotorDynamics, RigidBodyModel, make_model
from sitl.plant_config import UncertaintyScale
from sitl.sensors import BaroSensor, HeadingSensor, ImuSensor, PositionSensor

if TYPE_CHECKING:  # the composed configuration (autopilot/configuration): its type only
    from autopilot.configuration import Config

_rb_frame = kernels.rb_frame
_UNCERTAINTY_FIELDS = ("mass", "arm_length", "thrust_coeff", "drag_coeff", "ixx", "iyy", "izz", "rotor_inertia")
_N_STREAMS = 7
_IMU_BIAS = {"SIM_GYR_BIAS_X": ("added_gyro_bias", 0), "SIM_GYR_BIAS_Y": ("added_gyro_bias", 1),
             "SIM_GYR_BIAS_Z": ("added_gyro_bias", 2), "SIM_ACC_BIAS_X": ("added_accel_bias", 0),
             "SIM_ACC_BIAS_Y": ("added_accel_bias", 1), "SIM_ACC_BIAS_Z": ("added_accel_bias", 2)}
_NOT_REPEATED_ON_RESET = frozenset({"SIM_GUST_SPD"})  # an event, not a state


def sim_value_text(value: float) -> str:
    """A SIM value as the truth log writes it: whole numbers without a fraction, others in
    Python's shortest round-trip form."""
    v = float(value)
    return str(int(v)) if v.is_integer() else repr(v)


def uncertainty_factors(config: Config, rng: np.random.Generator) -> UncertaintyScale:
    """The factors the scenario applies to the plant's parameters (``rng`` used in random mode)."""
    unc = config.scenario.uncertainty
    if unc.mode == "scale":
        return unc.scale
    if unc.mode == "random":
        p = unc.random_percent / 100.0
        draws = rng.uniform(1.0 - p, 1.0 + p, size=len(_UNCERTAINTY_FIELDS))
        return UncertaintyScale(**{k: float(v) for k, v in zip(_UNCERTAINTY_FIELDS, draws)})
    return UncertaintyScale()


def plant_vehicle(nominal: VehicleParams, factors: UncertaintyScale) -> VehicleParams:
    """Scaled plant parameters; the rotor speed limit stays the nominal motor limit."""
    v = nominal.scaled(factors)
    return replace(v, max_total_thrust_n=nominal.max_total_thrust_n * factors.thrust_coeff)


class Plant:
    """Simulated quadrotor with its environment and sensors (see module docstring)."""

    def __init__(self, config: Config, seed: int = 0) -> None:
        self.config = config
        self.seed = int(seed)
        sc = config.scenario
        streams = np.random.SeedSequence(self.seed).spawn(_N_STREAMS)
        self.uncertainty_factors = uncertainty_factors(config, np.random.default_rng(streams[0]))
        self.vehicle: VehicleParams = plant_vehicle(config.vehicle, self.uncertainty_factors)
        self.omega_max_rad_s = config.vehicle.omega_max_rad_s
        self.plant_rate_hz = sc.plant.integration_rate_hz
        self.dt_s = 1.0 / self.plant_rate_hz
        self.steps_per_frame = max(1, int(round(self.plant_rate_hz / config.sensors.imu.rate_hz)))
        self.frame_period_us: int = int(round(1e6 / config.sensors.imu.rate_hz))
        self._step_us = self.frame_period_us / self.steps_per_frame
        self.model = make_model(self.vehicle, sc.plant, self.omega_max_rad_s)
        self.rejected_commands = 0
        self.use_kernel = kernels.AVAILABLE and isinstance(self.model, RigidBodyModel)
        self.kernel_load_s = kernels.warm_up() if self.use_kernel else 0.0
        m = self.model
        self._base_mass = (m.m, m.ixx, m.iyy, m.izz)  # the scenario's; SIM scales act on these
        self.sim_values: dict[str, float] = sim_settings.scenario_values(config)
        """The current value of every SIM setting (the scenario's until set)."""
        self._sim_applied: dict[str, float] = {}    # settings applied so far (kept across resets)
        self._sim_pending: list[tuple[str, float]] = []
        self.sim_event = ""
        """The SIM settings that took effect in the frame last returned (``NAME=VALUE;...``), or ''."""
        self._motor_gain: tuple | None = None       # per-rotor speed factor (SIM_ENGINE_*), None: all 1
        self._no_position = self._no_heading = self._no_baro = False
        self.reset()

    # ---- lifecycle ------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the scenario's initial state with all random streams re-seeded."""
        cfg = self.config
        sc = cfg.scenario
        streams = np.random.SeedSequence(self.seed).spawn(_N_STREAMS)
        rngs = [np.random.default_rng(s) for s in streams]
        frame_dt = self.frame_period_us * 1e-6
        self.atmosphere = Atmosphere(sc.wind, frame_dt, rngs[1])
        self.imu = ImuSensor(cfg.sensors.imu, self.plant_rate_hz, rngs[2], garbage_rng=rngs[6])
        self.position_sensor = PositionSensor(cfg.sensors.position, self.plant_rate_hz, rngs[3])
        self.heading_sensor = HeadingSensor(cfg.sensors.heading, self.plant_rate_hz, rngs[4])
        self.baro = BaroSensor(cfg.sensors.baro, self.plant_rate_hz, rngs[5]) if cfg.sensors.baro.enabled else None
        # SIM settings survive a reset (the simulated world's, not the session's); pending ones
        # still wait for the next frame. Frame 0's truth-log row names the kept ones.
        kept = [(k, v) for k, v in self._sim_applied.items() if k not in _NOT_REPEATED_ON_RESET]
        for name, value in kept:
            self._apply_sim(name, value, 0.0)
        self.sim_event = ";".join(f"{k}={sim_value_text(v)}" for k, v in kept)

        init = sc.initial
        w0 = self.vehicle.omega_hover_rad_s if init.rotors_spinning else 0.0
        self.dynamics = QuadrotorDynamics(self.model, sc.plant.ground_enabled)
        self.dynamics.set_state(init.position_m, init.velocity_m_s, init.euler_rad, (w0,) * 4)
        self.command = (w0,) * 4
        self.t_us: int = 0
        self.frame: int = 0
        self.step_count = 0
        self.rejected_commands = 0
        self._update_aero()
        self._pending_heading = None
        self._pending_baro = None
        self._sample_slow_sensors()
        if self.use_kernel:
            self._kP = kernels.params_vector(self.model, self.atmosphere, sc.plant.ground_enabled)
            self._kG = kernels.gust_table(self.atmosphere.gusts)
            self._kW = np.zeros(kernels.W_SIZE)
            self._kstates = np.empty((self.steps_per_frame, 13))
            self._kx_ref = None
            self._kom_ref = None
        self._frame0 = self._make_frame()

    def initial_frame(self) -> SensorFrame:
        """Frame 0 at t = 0, before any command (the same object until the next reset)."""
        return self._frame0

    # ---- SIM settings ---------------------------------------------------------------------

    def set_sim(self, name: str, value: float) -> str | None:
        """Queue SIM setting ``name`` = ``value`` (its unit, ``docs/failures.md``) for the next
        :meth:`advance`. Returns None if queued, else why it was refused (unknown name, not
        finite, not whole for an integer setting, out of range); a refused one changes nothing."""
        reason = sim_settings.validate(name, value)
        if reason is None:
            self._sim_pending.append((name, float(value)))
        return reason

    def _apply_pending_sim(self) -> None:
        """Apply the queued SIM settings at the start of a frame (in arrival order)."""
        pending, self._sim_pending = self._sim_pending, []
        t_s = self.step_count * self.dt_s   # the frame start: a gust starts here
        for name, value in pending:
            self._apply_sim(name, value, t_s, start_gust=True)
        self.sim_event = ";".join(f"{k}={sim_value_text(v)}" for k, v in pending)

    def _apply_sim(self, name: str, value: float, t_s: float, start_gust: bool = False) -> None:
        """Set one validated SIM setting now (``t_s``: simulated time, s, for a gust)."""
        sv = self.sim_values
        sv[name] = value
        self._sim_applied[name] = value
        atm, imu = self.atmosphere, self.imu
        if name in ("SIM_WIND_SPD", "SIM_WIND_DIR"):
            atm.set_mean_horizontal(*sim_settings.wind_vector_enu(sv["SIM_WIND_SPD"], sv["SIM_WIND_DIR"]))
        elif name == "SIM_WIND_TURB":
            atm.set_turbulence_sigma(value)
        elif name == "SIM_GUST_SPD":
            if start_gust and value > 0.0:
                e, n = sim_settings.wind_vector_enu(1.0, sv["SIM_GUST_DIR"])
                atm.add_gust(t_s, sv["SIM_GUST_LEN"], value, (e, n, 0.0))
        elif name == "SIM_DRAG_LIN":
            atm.set_linear_drag(value)
        elif name in ("SIM_ENGINE_MUL", "SIM_ENGINE_FAIL"):
            mask, mul = int(sv["SIM_ENGINE_FAIL"]), sv["SIM_ENGINE_MUL"]
            g = math.sqrt(mul)  # speed factor: thrust and drag torque go with Omega^2
            gains = tuple(g if mask & (1 << i) else 1.0 for i in range(4))
            self._motor_gain = None if gains == (1.0, 1.0, 1.0, 1.0) else gains
        elif name in ("SIM_MASS_SCALE", "SIM_INERTIA_SCL"):
            m0, ixx, iyy, izz = self._base_mass
            ks, ki = sv["SIM_MASS_SCALE"], sv["SIM_INERTIA_SCL"]
            model = self.model
            model.m = m0 * ks
            model.ixx, model.iyy, model.izz = ixx * ki, iyy * ki, izz * ki
        elif name == "SIM_GPS_DISABLE":
            self._no_position = value != 0.0
        elif name == "SIM_MAG_DISABLE":
            self._no_heading = value != 0.0
        elif name == "SIM_BARO_DISABLE":
            self._no_baro = value != 0.0
        elif name == "SIM_IMU_FAIL":
            imu.fail = int(value)
        elif name == "SIM_IMU_NOISE":
            imu.set_noise_scale(value)
        elif name in _IMU_BIAS:
            attr, i = _IMU_BIAS[name]
            getattr(imu, attr)[i] = value
        # SIM_GUST_DIR, SIM_GUST_LEN: used by the next gust only.
        if self.use_kernel and hasattr(self, "_kP"):  # the compiled loop reads copies: refresh them
            self._kP = kernels.params_vector(self.model, atm, self.config.scenario.plant.ground_enabled)
            self._kG = kernels.gust_table(atm.gusts)

    # ---- stepping -------------------------------------------------------------------------

    def _update_aero(self) -> None:
        x = self.dynamics.x
        self.wind_m_s = self.atmosphere.wind(self.step_count * self.dt_s)
        self.aero_force_n = self.atmosphere.drag((x[3], x[4], x[5]), self.wind_m_s)

    def _step_t_us(self, step: int) -> int:
        return int(round(step * self._step_us))

    def _sample_slow_sensors(self) -> None:
        n = self.step_count
        x = self.dynamics.x
        ps = self.position_sensor
        if n % ps.divider == 0:
            ps.measure(n, self._step_t_us(n), (x[0], x[1], x[2]))
        hs = self.heading_sensor
        if n % hs.divider == 0:
            self._pending_heading = hs.measure(self._step_t_us(n), self.model.euler(x)[2])
        if self.baro is not None and n % self.baro.divider == 0:
            self._pending_baro = self.baro.measure(self._step_t_us(n), x[2])

    def _make_frame(self) -> SensorFrame:
        dyn = self.dynamics
        imu = self.imu.measure(self.t_us, self.model.body_rates(dyn.x), dyn.specific_force_body(self.aero_force_n))
        pos = self.position_sensor.deliver(self.step_count)
        frame = SensorFrame(frame=self.frame, t_us=self.t_us, imu=imu, position=None if self._no_position else pos,
                            heading=None if self._no_heading else self._pending_heading,
                            baro=None if self._no_baro else self._pending_baro)
        self._pending_heading = None
        self._pending_baro = None
        return frame

    def advance(self, omega_cmd_rad_s: np.ndarray) -> SensorFrame:
        """Hold ``omega_cmd_rad_s`` (4 rotor speeds, rad/s) for one frame period; return the next frame.

        The command is clipped to [0, omega_max]; non-finite entries become 0 and the command is
        counted in ``rejected_commands``. Queued SIM settings take effect first (:meth:`set_sim`);
        a failed motor's command is then scaled (``SIM_ENGINE_*``).
        """
        if self._sim_pending:
            self._apply_pending_sim()
        elif self.sim_event:
            self.sim_event = ""
        cmd = np.asarray(omega_cmd_rad_s, dtype=float).reshape(-1)
        if cmd.shape != (4,):
            raise ValueError(f"rotor command must have 4 entries, got shape {np.shape(omega_cmd_rad_s)}")
        vals = cmd.tolist()
        if not math.isfinite(vals[0] + vals[1] + vals[2] + vals[3]) and not all(math.isfinite(v) for v in vals):
            self.rejected_commands += 1
        self.command = self.model.clip_command(vals)
        if self._motor_gain is not None:  # SIM_ENGINE_MUL on the SIM_ENGINE_FAIL rotors
            g, c = self._motor_gain, self.command
            self.command = (c[0] * g[0], c[1] * g[1], c[2] * g[2], c[3] * g[3])

        if self.use_kernel:
            return self._advance_kernel()
        dyn = self.dynamics
        atm = self.atmosphere
        x = dyn.x
        atm.step_turbulence((x[3], x[4], x[5]))
        self._update_aero()
        pos_div = self.position_sensor.divider
        head_div = self.heading_sensor.divider
        baro_div = self.baro.divider if self.baro is not None else 0
        for _ in range(self.steps_per_frame):
            dyn.step(self.command, self.aero_force_n)
            self.step_count += 1
            self._update_aero()
            n = self.step_count
            if n % pos_div == 0 or n % head_div == 0 or (baro_div and n % baro_div == 0):
                self._sample_slow_sensors()
        self.frame += 1
        self.t_us += self.frame_period_us
        return self._make_frame()

    def _advance_kernel(self) -> SensorFrame:
        """:meth:`advance` with the frame's integration loop in :func:`sitl.kernels.rb_frame`."""
        dyn = self.dynamics
        x = dyn.x
        atm = self.atmosphere
        atm.step_turbulence((x[3], x[4], x[5]))
        W = self._kW
        if x is not self._kx_ref:     # state set from outside (reset, set_state): reload it
            W[0:13] = x
        if dyn.omega is not self._kom_ref:
            W[13:17] = dyn.omega
        W[17:24] = self.command + atm._turb
        n0 = self.step_count
        spf = self.steps_per_frame
        og = _rb_frame(W, self._kP, self._kG, n0, spf, 1 if dyn.on_ground else 0, self._kstates)
        self._kw = w = W.tolist()
        dyn.x = self._kx_ref = xn = tuple(w[0:13])
        dyn.omega = self._kom_ref = tuple(w[13:17])
        dyn.on_ground = og == 1
        self.wind_m_s = tuple(w[24:27])
        self.aero_force_n = tuple(w[27:30])
        ps, hs, baro = self.position_sensor, self.heading_sensor, self.baro
        n1 = n0 + spf
        if n1 // ps.divider != n0 // ps.divider or n1 // hs.divider != n0 // hs.divider or (
                baro is not None and n1 // baro.divider != n0 // baro.divider):
            states = self._kstates.tolist()
            baro_div = baro.divider if baro is not None else 0
            for i in range(spf):
                n = n0 + i + 1
                r = states[i]
                if n % ps.divider == 0:
                    ps.measure(n, self._step_t_us(n), (r[0], r[1], r[2]))
                if n % hs.divider == 0:
                    self._pending_heading = hs.measure(self._step_t_us(n), self.model.euler(r)[2])
                if baro_div and n % baro_div == 0:
                    self._pending_baro = baro.measure(self._step_t_us(n), r[2])
        self.step_count = n1
        self.frame += 1
        self.t_us += self.frame_period_us
        imu = self.imu.measure(self.t_us, (xn[10], xn[11], xn[12]), (w[30], w[31], w[32]))
        pos = ps.deliver(n1)
        if self._no_position or self._no_heading or self._no_baro:  # SIM_*_DISABLE
            frame = SensorFrame(self.frame, self.t_us, imu, None if self._no_position else pos,
                                None if self._no_heading else self._pending_heading,
                                None if self._no_baro else self._pending_baro)
        else:
            frame = SensorFrame(self.frame, self.t_us, imu, pos, self._pending_heading, self._pending_baro)
        self._pending_heading = None
        self._pending_baro = None
        return frame

    # ---- state ----------------------------------------------------------------------------

    @property
    def on_ground(self) -> bool:
        return self.dynamics.on_ground

    def truth_values(self) -> tuple:
        """The truth as one flat float tuple in TRUTH order (pos, vel, quat, euler, body rates,
        euler rates, rotor speeds, wind, aero force; 29 floats), without building arrays."""
        dyn, model = self.dynamics, self.model
        x = dyn.x
        if self.use_kernel and x is self._kx_ref and self.frame > 0:  # as computed by the kernel
            w = self._kw
            return (*x[0:10], *w[33:36], *x[10:13], *w[36:39], *dyn.omega, *self.wind_m_s, *self.aero_force_n)
        return (x[0], x[1], x[2], x[3], x[4], x[5], *model.quat(x), *model.euler(x), *model.body_rates(x),
                *model.euler_rates(x), *dyn.omega, *self.wind_m_s, *self.aero_force_n)

    def truth(self) -> TruthState:
        dyn, model = self.dynamics, self.model
        x = dyn.x
        return TruthState(
            t_us=self.t_us,
            pos_m=np.array(x[0:3]),
            vel_m_s=np.array(x[3:6]),
            quat_wxyz=np.array(model.quat(x)),
            euler_rad=np.array(model.euler(x)),
            body_rates_rad_s=np.array(model.body_rates(x)),
            euler_rates_rad_s=np.array(model.euler_rates(x)),
            omega_rad_s=np.array(dyn.omega),
            wind_m_s=np.array(self.wind_m_s),
            aero_force_n=np.array(self.aero_force_n),
            on_ground=dyn.on_ground,
        )
