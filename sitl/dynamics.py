"""Quadrotor dynamics: the paper's Euler-angle model and the default rigid-body model.

Pure math, no I/O. Both models take rotor speeds Omega_1..4 and use Eq. 4 of the paper for the
collective thrust and body torques::

    U1 = b (O1^2 + O2^2 + O3^2 + O4^2)      thrust along body +z
    U2 = b l (O2^2 - O4^2)                  roll torque about body +x
    U3 = b l (O3^2 - O1^2)                  pitch torque about body +y
    U4 = d (O1^2 - O2^2 + O3^2 - O4^2)      yaw torque about body +z

Rotor layout (FLU body frame): 1 front (+x), 2 left (+y), 3 rear (-x), 4 right (-y). Rotors 1 and
3 spin about -z, 2 and 4 about +z, so the rotors' angular momentum is h = -J Omega_r e3 with
Omega_r = O1 - O2 + O3 - O4, and the gyroscopic torque -omega x h gives the paper's Eq. 3 terms
(+J q Omega_r on roll, -J p Omega_r on pitch).

Models (``scenario.plant.model``):

- ``"paper"``: Eq. 2-3 exactly as printed. State (16 floats in :class:`PaperModel`)::

      x y z  vx vy vz  phi theta psi  dphi dtheta dpsi

  Eq. 3 writes the rotational dynamics directly in the Euler angle rates (valid for small angles).
- ``"rigid-body"`` (default): Newton-Euler with a unit quaternion (w, x, y, z, body -> world) and
  body rates (p, q, r)::

      x y z  vx vy vz  qw qx qy qz  p q r

      m a = R e3 U1 - m g e3 + F_ext
      I w_dot = -w x (I w) - w x h + (U2, U3, U4)

  The reaction torque of accelerating rotors (J dOmega/dt about z) is not modelled, as in the
  paper.

Both models add an external world-frame force ``F_ext`` (aerodynamic drag from
:mod:`sitl.atmosphere`), held constant over one integration step.

Rotors: a first-order lag ``tau dOmega/dt = Omega_cmd - Omega`` (``tau = 0``: Omega = Omega_cmd),
commands clipped to ``[0, omega_max]`` so the speeds stay in that range. The command is held over a
step, so the lag is integrated exactly (the RK4 stages use the exact rotor speeds at 0, h/2, h);
this is unconditionally stable for any ``tau``.

Integration: classical RK4 at ``scenario.plant.integration_rate_hz``; the quaternion is
renormalised after each step.

Ground (``ground_enabled``): a plane at z = 0. On the ground the vehicle rests (z = 0, zero
velocity, level attitude with the yaw kept, zero rates, no sliding) while the vertical force
(thrust + aerodynamic z force) does not exceed the weight; above it, it takes off. A step that
ends below z = 0 is a touchdown: z = 0, velocity and rates zeroed, attitude levelled.

The derivatives are written with Python floats and :mod:`math` (numpy calls on 3-vectors cost
about a microsecond each, too slow at 1 kHz); the rotation and quaternion math are the scalar
variants of :mod:`autopilot.frames` (the same functions the compiled kernel
:mod:`sitl.kernels` calls, compiled).
"""

from __future__ import annotations

import math
from typing import Sequence

from autopilot.frames import (
    body_rates_to_euler_rates_s,
    euler_rates_to_body_rates_s,
    euler_to_quat_s,
    euler_to_rotation_s,
    quat_body_z_s,
    quat_derivative_s,
    quat_normalize_s,
    quat_to_euler_s,
    quat_to_rotation_s,
    rotate_inverse_s,
    wrap_pi,
)
from autopilot.vehicle_config import VehicleParams
from sitl.plant_config import PlantModelConfig

State = tuple  # tuple of floats, layout given by the model


class _Model:
    """Common parts of both models: parameters, Eq. 4, rotor lag, RK4 driver."""

    name = ""
    n_state = 0

    def __init__(self, vehicle: VehicleParams, dt_s: float, motor_time_constant_s: float,
                 omega_max_rad_s: float) -> None:
        self.vehicle = vehicle
        self.dt_s = float(dt_s)
        self.tau_s = float(motor_time_constant_s)
        self.omega_max = float(omega_max_rad_s)
        v = vehicle
        self.m = v.mass_kg
        self.g = v.gravity_m_s2
        self.b = v.thrust_coeff_n_s2
        self.bl = v.thrust_coeff_n_s2 * v.arm_length_m
        self.d = v.drag_coeff_nm_s2
        self.ixx, self.iyy, self.izz = v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2
        self.j = v.rotor_inertia_kg_m2
        self._set_lag()

    def _set_lag(self) -> None:
        h = self.dt_s
        if self.tau_s > 0.0:
            self._e_half = math.exp(-0.5 * h / self.tau_s)
            self._e_full = math.exp(-h / self.tau_s)
        else:
            self._e_half = 0.0
            self._e_full = 0.0

    # ---- rotors ---------------------------------------------------------------------------

    def clip_command(self, cmd: Sequence[float]) -> tuple[float, float, float, float]:
        """Clip a rotor command to [0, omega_max]; non-finite entries become 0."""
        hi = self.omega_max
        out = []
        for c in cmd:
            c = float(c)
            if not math.isfinite(c) or c < 0.0:
                c = 0.0
            elif c > hi:
                c = hi
            out.append(c)
        return tuple(out)  # type: ignore[return-value]

    def rotor_after(self, omega: Sequence[float], cmd: Sequence[float], e: float) -> tuple:
        """Exact first-order lag response after a time with decay factor ``e`` = exp(-t/tau)."""
        o1, o2, o3, o4 = omega
        c1, c2, c3, c4 = cmd
        return (c1 + (o1 - c1) * e, c2 + (o2 - c2) * e, c3 + (o3 - c3) * e, c4 + (o4 - c4) * e)

    def inputs(self, omega: Sequence[float]) -> tuple[float, float, float, float, float]:
        """Eq. 4: (U1, U2, U3, U4, Omega_r) for rotor speeds ``omega``."""
        o1, o2, o3, o4 = omega
        s1, s2, s3, s4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
        return (
            self.b * (s1 + s2 + s3 + s4),
            self.bl * (s2 - s4),
            self.bl * (s3 - s1),
            self.d * (s1 - s2 + s3 - s4),
            o1 - o2 + o3 - o4,
        )

    # ---- integration ----------------------------------------------------------------------

    def deriv(self, x: State, u: tuple, f_ext: Sequence[float]) -> State:  # pragma: no cover
        raise NotImplementedError

    def normalize(self, x: State) -> State:
        return x

    def step(self, x: State, omega: Sequence[float], cmd: Sequence[float],
             f_ext: Sequence[float] = (0.0, 0.0, 0.0), h: float | None = None) -> tuple[State, tuple]:
        """One RK4 step of length ``h`` (default ``dt_s``) with the command held.

        Returns (new state, new rotor speeds). ``cmd`` must already be clipped.
        """
        if h is None:
            h = self.dt_s
            e_half, e_full = self._e_half, self._e_full
        elif self.tau_s > 0.0:
            e_half, e_full = math.exp(-0.5 * h / self.tau_s), math.exp(-h / self.tau_s)
        else:
            e_half = e_full = 0.0
        if self.tau_s <= 0.0 or tuple(omega) == tuple(cmd):
            # no lag, or rotors already at the command: constant rotor speeds over the step
            om_end = tuple(cmd)
            u0 = um = u1 = self.inputs(om_end)
        else:
            om_mid = self.rotor_after(omega, cmd, e_half)
            om_end = self.rotor_after(omega, cmd, e_full)
            u0 = self.inputs(omega)
            um = self.inputs(om_mid)
            u1 = self.inputs(om_end)
        f = self.deriv
        h2 = 0.5 * h
        k1 = f(x, u0, f_ext)
        k2 = f(tuple([a + h2 * b for a, b in zip(x, k1)]), um, f_ext)
        k3 = f(tuple([a + h2 * b for a, b in zip(x, k2)]), um, f_ext)
        k4 = f(tuple([a + h * b for a, b in zip(x, k3)]), u1, f_ext)
        h6 = h / 6.0
        xn = tuple([a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)])
        return self.normalize(xn), om_end

    # ---- state access (overridden) --------------------------------------------------------

    def make_state(self, pos: Sequence[float], vel: Sequence[float], euler: Sequence[float],
                   body_rates: Sequence[float] = (0.0, 0.0, 0.0)) -> State:  # pragma: no cover
        raise NotImplementedError

    def euler(self, x: State) -> tuple[float, float, float]:  # pragma: no cover
        raise NotImplementedError

    def quat(self, x: State) -> tuple[float, float, float, float]:  # pragma: no cover
        raise NotImplementedError

    def body_rates(self, x: State) -> tuple[float, float, float]:  # pragma: no cover
        raise NotImplementedError

    def euler_rates(self, x: State) -> tuple[float, float, float]:  # pragma: no cover
        raise NotImplementedError

    def thrust_axis(self, x: State) -> tuple[float, float, float]:  # pragma: no cover
        """Third column of R (body z axis in world)."""
        raise NotImplementedError

    def world_to_body(self, x: State, v: Sequence[float]) -> tuple[float, float, float]:  # pragma: no cover
        raise NotImplementedError

    def levelled(self, x: State) -> State:
        """The resting state on the ground below ``x``: z = 0, no motion, level, yaw kept."""
        psi = self.euler(x)[2]
        return self.make_state((x[0], x[1], 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, psi))


class PaperModel(_Model):
    """Eq. 2-3 of the paper, exactly as printed, plus ``F_ext / m`` on the translation."""

    name = "paper"
    n_state = 12

    def deriv(self, x: State, u: tuple, f_ext: Sequence[float]) -> State:
        (_, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi) = x
        U1, U2, U3, U4, Or = u
        r = euler_to_rotation_s(phi, th, psi)  # Eq. 2's thrust direction: R's third column
        m = self.m
        a = U1 / m
        ixx, iyy, izz, j = self.ixx, self.iyy, self.izz, self.j
        return (
            vx, vy, vz,
            r[2] * a + f_ext[0] / m,
            r[5] * a + f_ext[1] / m,
            -self.g + r[8] * a + f_ext[2] / m,
            dphi, dth, dpsi,
            ((iyy - izz) * dth * dpsi + j * dth * Or + U2) / ixx,
            ((izz - ixx) * dphi * dpsi - j * dphi * Or + U3) / iyy,
            ((ixx - iyy) * dth * dphi + U4) / izz,
        )

    def make_state(self, pos, vel, euler, body_rates=(0.0, 0.0, 0.0)) -> State:
        phi, th, psi = (float(v) for v in euler)
        p, q, r = (float(v) for v in body_rates)
        rates = body_rates_to_euler_rates_s(phi, th, p, q, r)
        return tuple(float(v) for v in pos) + tuple(float(v) for v in vel) + (phi, th, psi) + rates

    def euler(self, x: State) -> tuple[float, float, float]:
        return (x[6], x[7], wrap_pi(x[8]))

    def quat(self, x: State) -> tuple[float, float, float, float]:
        return euler_to_quat_s(x[6], x[7], x[8])

    def euler_rates(self, x: State) -> tuple[float, float, float]:
        return (x[9], x[10], x[11])

    def body_rates(self, x: State) -> tuple[float, float, float]:
        return euler_rates_to_body_rates_s(x[6], x[7], x[9], x[10], x[11])

    def thrust_axis(self, x: State) -> tuple[float, float, float]:
        r = euler_to_rotation_s(x[6], x[7], x[8])
        return (r[2], r[5], r[8])

    def world_to_body(self, x: State, v: Sequence[float]) -> tuple[float, float, float]:
        return rotate_inverse_s(euler_to_rotation_s(x[6], x[7], x[8]), v[0], v[1], v[2])


class RigidBodyModel(_Model):
    """Newton-Euler rigid body with quaternion attitude and body rates (the default)."""

    name = "rigid-body"
    n_state = 13

    def deriv(self, x: State, u: tuple, f_ext: Sequence[float]) -> State:
        (_, _, _, vx, vy, vz, qw, qx, qy, qz, p, q, r) = x
        U1, U2, U3, U4, Or = u
        m = self.m
        a = U1 / m
        jo = self.j * Or
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        zx, zy, zz = quat_body_z_s(qw, qx, qy, qz)
        dw, dx, dy, dz = quat_derivative_s(qw, qx, qy, qz, p, q, r)
        return (
            vx, vy, vz,
            zx * a + f_ext[0] / m,
            zy * a + f_ext[1] / m,
            zz * a + f_ext[2] / m - self.g,
            dw, dx, dy, dz,
            ((iyy - izz) * q * r + jo * q + U2) / ixx,
            ((izz - ixx) * r * p - jo * p + U3) / iyy,
            ((ixx - iyy) * p * q + U4) / izz,
        )

    def normalize(self, x: State) -> State:
        return x[:6] + quat_normalize_s(x[6], x[7], x[8], x[9]) + x[10:]

    def make_state(self, pos, vel, euler, body_rates=(0.0, 0.0, 0.0)) -> State:
        phi, th, psi = (float(v) for v in euler)
        return (tuple(float(v) for v in pos) + tuple(float(v) for v in vel) + euler_to_quat_s(phi, th, psi)
                + tuple(float(v) for v in body_rates))

    def quat(self, x: State) -> tuple[float, float, float, float]:
        return (x[6], x[7], x[8], x[9])

    def euler(self, x: State) -> tuple[float, float, float]:
        return quat_to_euler_s(x[6], x[7], x[8], x[9])

    def body_rates(self, x: State) -> tuple[float, float, float]:
        return (x[10], x[11], x[12])

    def euler_rates(self, x: State) -> tuple[float, float, float]:
        phi, th, _ = self.euler(x)
        return body_rates_to_euler_rates_s(phi, th, x[10], x[11], x[12])

    def thrust_axis(self, x: State) -> tuple[float, float, float]:
        return quat_body_z_s(x[6], x[7], x[8], x[9])

    def world_to_body(self, x: State, v: Sequence[float]) -> tuple[float, float, float]:
        return rotate_inverse_s(quat_to_rotation_s(x[6], x[7], x[8], x[9]), v[0], v[1], v[2])


MODELS = {PaperModel.name: PaperModel, RigidBodyModel.name: RigidBodyModel}


def make_model(vehicle: VehicleParams, plant: PlantModelConfig, omega_max_rad_s: float | None = None) -> _Model:
    """The model selected by ``plant.model`` for ``vehicle`` at ``plant.integration_rate_hz``."""
    cls = MODELS[plant.model]
    wmax = vehicle.omega_max_rad_s if omega_max_rad_s is None else omega_max_rad_s
    return cls(vehicle, 1.0 / plant.integration_rate_hz, plant.motor_time_constant_s, wmax)


class QuadrotorDynamics:
    """A model plus its state, rotor speeds and ground contact: one ``step()`` per plant step.

    Attributes:
        x: model state tuple (layout of ``model``).
        omega: actual rotor speeds (rad/s), 4-tuple.
        on_ground: resting on the ground plane.
    """

    def __init__(self, model: _Model, ground_enabled: bool) -> None:
        self.model = model
        self.ground_enabled = bool(ground_enabled)
        self.x: State = model.make_state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.omega: tuple = (0.0, 0.0, 0.0, 0.0)
        self.on_ground = False

    def set_state(self, pos: Sequence[float], vel: Sequence[float], euler: Sequence[float],
                  omega: Sequence[float], body_rates: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.x = self.model.make_state(pos, vel, euler, body_rates)
        self.omega = tuple(float(o) for o in omega)
        self.on_ground = False
        if self.ground_enabled and self.x[2] <= 0.0:
            self.x = self.model.levelled(self.x)
            self.on_ground = True

    def thrust_n(self) -> float:
        o1, o2, o3, o4 = self.omega
        return self.model.b * (o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4)

    def step(self, cmd: Sequence[float], f_ext: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Advance one integration step holding the (already clipped) rotor command ``cmd``."""
        model = self.model
        if self.on_ground:
            if self.thrust_n() + f_ext[2] <= model.m * model.g:
                self.omega = model.rotor_after(self.omega, cmd, model._e_full)
                return
            self.on_ground = False  # lift-off: integrate this step in flight
        self.x, self.omega = model.step(self.x, self.omega, cmd, f_ext)
        if self.ground_enabled and self.x[2] < 0.0:
            self.x = model.levelled(self.x)  # touchdown: stop on the ground
            self.on_ground = True

    def specific_force_body(self, f_ext: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """What an ideal accelerometer reads now: R^T (a - g_world) in the body frame."""
        model = self.model
        if self.on_ground:
            return model.world_to_body(self.x, (0.0, 0.0, model.g))
        fb = model.world_to_body(self.x, f_ext)
        m = model.m
        return (fb[0] / m, fb[1] / m, fb[2] / m + self.thrust_n() / m)
