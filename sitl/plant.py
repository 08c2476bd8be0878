"""The pure plant: dynamics + atmosphere + sensors + parameter uncertainty, on simulated time.

No I/O, no clock reads. One :meth:`Plant.advance` call holds a rotor command for one sensor-frame
period (``steps_per_frame`` RK4 steps at ``scenario.plant.integration_rate_hz``) and returns the
next :class:`~autopilot.samples.SensorFrame`.

Time: ``t_us`` is ``frame * frame_period_us``; integration step ``n`` ends at
``n * frame_period_us / steps_per_frame`` (rounded to whole microseconds for sample stamps).

Randomness: ``numpy.random.SeedSequence(seed).spawn(6)`` gives independent streams for, in order,
the parameter draw, the turbulence, the IMU, the position fix, the heading and the barometer. The
same seed reproduces a run exactly (also after :meth:`Plant.reset`); adding draws to one component
does not change the others.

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
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from autopilot.configuration.schema import Config, UncertaintyScale, VehicleParams
from autopilot.samples import SensorFrame, TruthState
from sitl.atmosphere import Atmosphere
from sitl.dynamics import QuadrotorDynamics, make_model
from sitl.sensors import BaroSensor, HeadingSensor, ImuSensor, PositionSensor

_UNCERTAINTY_FIELDS = ("mass", "arm_length", "thrust_coeff", "drag_coeff", "ixx", "iyy", "izz", "rotor_inertia")
_N_STREAMS = 6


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
        self.imu = ImuSensor(cfg.sensors.imu, self.plant_rate_hz, rngs[2])
        self.position_sensor = PositionSensor(cfg.sensors.position, self.plant_rate_hz, rngs[3])
        self.heading_sensor = HeadingSensor(cfg.sensors.heading, self.plant_rate_hz, rngs[4])
        self.baro = BaroSensor(cfg.sensors.baro, self.plant_rate_hz, rngs[5]) if cfg.sensors.baro.enabled else None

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
        self._frame0 = self._make_frame()

    def initial_frame(self) -> SensorFrame:
        """Frame 0 at t = 0, before any command (the same object until the next reset)."""
        return self._frame0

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
        frame = SensorFrame(frame=self.frame, t_us=self.t_us, imu=imu, position=pos,
                            heading=self._pending_heading, baro=self._pending_baro)
        self._pending_heading = None
        self._pending_baro = None
        return frame

    def advance(self, omega_cmd_rad_s: np.ndarray) -> SensorFrame:
        """Hold ``omega_cmd_rad_s`` (4 rotor speeds, rad/s) for one frame period; return the next frame.

        The command is clipped to [0, omega_max]; non-finite entries become 0 and the command is
        counted in ``rejected_commands``.
        """
        cmd = np.asarray(omega_cmd_rad_s, dtype=float).reshape(-1)
        if cmd.shape != (4,):
            raise ValueError(f"rotor command must have 4 entries, got shape {np.shape(omega_cmd_rad_s)}")
        vals = cmd.tolist()
        if not all(math.isfinite(v) for v in vals):
            self.rejected_commands += 1
        self.command = self.model.clip_command(vals)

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

    # ---- state ----------------------------------------------------------------------------

    @property
    def on_ground(self) -> bool:
        return self.dynamics.on_ground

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



def benchmark(config: Config, sim_seconds: float = 20.0, seed: int = 0) -> dict[str, float]:
    """Time the plant alone at hover: RK4 dynamics steps per second, and whole frames per second."""
    import time

    plant = Plant(config, seed=seed)
    # the command changes every frame (as from a controller), so the rotor lag is always active
    hover = plant.vehicle.omega_hover_rad_s
    cmds = [np.full(4, hover * 1.0001), np.full(4, hover * 0.9999)]
    n_frames = int(sim_seconds * 1e6 / plant.frame_period_us)
    t0 = time.perf_counter()
    for k in range(n_frames):
        plant.advance(cmds[k & 1])
    frame_s = time.perf_counter() - t0
    dyn = plant.dynamics
    dyn.ground_enabled = False
    dyn.on_ground = False
    cmd_t = [plant.model.clip_command(c.tolist()) for c in cmds]
    spf = plant.steps_per_frame
    n_steps = n_frames * spf
    f_ext = (0.1, 0.0, -0.05)
    t0 = time.perf_counter()
    for k in range(n_steps):
        dyn.step(cmd_t[(k // spf) & 1], f_ext)
    step_s = time.perf_counter() - t0
    return {
        "rk4_steps_per_s": n_steps / step_s,
        "plant_steps_per_s": n_steps / frame_s,
        "frames_per_s": n_frames / frame_s,
        "real_time_factor": sim_seconds / frame_s,
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.plant [--scenario NAME] [--seconds S]``: print the plant benchmark."""
    import argparse

    from autopilot.configuration import load_config

    ap = argparse.ArgumentParser(description="benchmark the pure plant (no I/O, hover command)")
    ap.add_argument("--scenario", default="paper-disturbed")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per model")
    args = ap.parse_args(argv)
    for model in ("rigid-body", "paper"):
        res = benchmark(load_config(args.scenario, [f"scenario.plant.model={model}"]), args.seconds)
        print(f"{args.scenario} {model:10s}: RK4 dynamics {res['rk4_steps_per_s']:8.0f} steps/s | "
              f"full plant (wind, drag, sensors) {res['plant_steps_per_s']:8.0f} steps/s, "
              f"{res['frames_per_s']:7.0f} frames/s, {res['real_time_factor']:5.0f}x real time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
