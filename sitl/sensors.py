"""Simulated sensors: IMU, position fix, heading, barometer. Pure, seeded, no I/O.

Each sensor samples every ``divider`` plant integration steps (its rate divides the integration
rate; the configuration validates that). The plant calls :meth:`measure` on the steps where
``step % divider == 0`` with the true values at that instant and collects what is delivered.

- IMU (``ImuSensor``): gyro = body rates + bias + white noise; accelerometer = specific force
  R^T (a - g_world) + bias + white noise; both clipped to their ranges. Initial biases are drawn
  N(0, bias_initial) per axis; biases random-walk with ``b += walk sqrt(dt) N(0, 1)`` per sample
  (so their spread grows as walk sqrt(t)). Noise figures are per-sample standard deviations.
- Position (``PositionSensor``): world ENU position + N(0, noise) per axis, delivered
  ``latency_s`` later (rounded to whole plant steps); the sample's ``t_us`` is the measurement
  time.
- Heading (``HeadingSensor``): psi + N(0, noise), wrapped to (-pi, pi].
- Barometer (``BaroSensor``): z + bias + N(0, noise), the bias random-walks per sample; starts at 0
  (altitude relative to the start ground level).

IMU run-time failures (the plant's SIM settings, ``docs/failures.md``): :meth:`ImuSensor.set_noise_scale`
(a factor on both white-noise sigmas), :attr:`ImuSensor.added_gyro_bias` / ``added_accel_bias``
(constant biases on top of the drawn ones, body FLU), :attr:`ImuSensor.fail` (0 ok, 1 off:
gyro and accelerometer read exactly 0, 2 stuck: the last good sample repeated with the current
``t_us``, 3 garbage: uniform in +-range per axis from ``garbage_rng``). A failed IMU still draws
its noise and walks its biases, so the other values of a run stay those of a run without the
failure.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

import numpy as np

from autopilot.frames import wrap_pi
from autopilot.samples import BaroSample, HeadingSample, ImuSample, PositionSample
from sitl.plant_config import BaroConfig, HeadingSensorConfig, ImuConfig, PositionSensorConfig


def divider_for(rate_hz: float, plant_rate_hz: float) -> int:
    """Plant steps per sample (the configuration guarantees an integer >= 1)."""
    return max(1, int(round(plant_rate_hz / rate_hz)))


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class ImuSensor:
    """Gyro + accelerometer with white noise, random-walk bias and saturation."""

    def __init__(self, cfg: ImuConfig, plant_rate_hz: float, rng: np.random.Generator,
                 garbage_rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg
        self.rng = rng
        self.divider = divider_for(cfg.rate_hz, plant_rate_hz)
        dt = self.divider / plant_rate_hz
        self._gw = cfg.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(dt)
        self._aw = cfg.accel_bias_walk_m_s2_sqrt_s * math.sqrt(dt)
        b = rng.standard_normal(6)
        self._nblock: list[float] = []
        self._ni = 0
        self.gyro_bias = b[:3] * cfg.gyro_bias_initial_rad_s
        self.accel_bias = b[3:] * cfg.accel_bias_initial_m_s2
        self._gs, self._as = cfg.gyro_noise_rad_s, cfg.accel_noise_m_s2
        self.added_gyro_bias = [0.0, 0.0, 0.0]
        """Constant gyro bias (rad/s, body FLU) added to every sample (SIM_GYR_BIAS_X/Y/Z)."""
        self.added_accel_bias = [0.0, 0.0, 0.0]
        """Constant accelerometer bias (m/s^2, body FLU) added to every sample (SIM_ACC_BIAS_X/Y/Z)."""
        self.fail = 0
        """0 ok, 1 off (zeros), 2 stuck (last good sample), 3 garbage (SIM_IMU_FAIL)."""
        self.garbage_rng = garbage_rng if garbage_rng is not None else np.random.default_rng(0)
        self._last_good: ImuSample | None = None

    def set_noise_scale(self, factor: float) -> None:
        """Multiply both white-noise sigmas of the configuration by ``factor`` (>= 0)."""
        f = float(factor)
        self._gs, self._as = self.cfg.gyro_noise_rad_s * f, self.cfg.accel_noise_m_s2 * f

    _BLOCK = 12 * 512  # noise drawn in blocks: the same sequence as 12 draws per sample

    def _noise12(self) -> list[float]:
        i = self._ni
        if i + 12 > len(self._nblock):
            self._nblock = self.rng.standard_normal(self._BLOCK).tolist()
            i = 0
        self._ni = i + 12
        return self._nblock[i:i + 12]

    def measure(self, t_us: int, gyro_true: Sequence[float], accel_true: Sequence[float]) -> ImuSample:
        """One sample of the true body rates (rad/s) and specific force (m/s^2), body FLU; then
        the biases walk one step. A failed IMU (:attr:`fail`) returns its failure's sample."""
        cfg = self.cfg
        n = self._noise12()
        gb, ab = self._gb, self._ab
        gx, ax = self.added_gyro_bias, self.added_accel_bias
        gs, as_ = self._gs, self._as
        gl, al = cfg.gyro_range_rad_s, cfg.accel_range_m_s2
        # (true + bias) + 0.0 is exact: without added biases the sums are those of before.
        g0 = gyro_true[0] + gb[0] + gx[0] + gs * n[0]
        g1 = gyro_true[1] + gb[1] + gx[1] + gs * n[1]
        g2 = gyro_true[2] + gb[2] + gx[2] + gs * n[2]
        a0 = accel_true[0] + ab[0] + ax[0] + as_ * n[3]
        a1 = accel_true[1] + ab[1] + ax[1] + as_ * n[4]
        a2 = accel_true[2] + ab[2] + ax[2] + as_ * n[5]
        gyro = np.array((_clip(g0, gl), _clip(g1, gl), _clip(g2, gl)))
        accel = np.array((_clip(a0, al), _clip(a1, al), _clip(a2, al)))
        gw, aw = self._gw, self._aw
        self._gb = [gb[0] + gw * n[6], gb[1] + gw * n[7], gb[2] + gw * n[8]]
        self._ab = [ab[0] + aw * n[9], ab[1] + aw * n[10], ab[2] + aw * n[11]]
        sample = ImuSample(t_us=t_us, gyro_rad_s=gyro, accel_m_s2=accel)
        if self.fail:
            return self._failed(sample)
        self._last_good = sample
        return sample

    def _failed(self, sample: ImuSample) -> ImuSample:
        """What a failed IMU reads instead of ``sample`` (same ``t_us``)."""
        t_us = sample.t_us
        if self.fail == 1:    # off: a dead sensor reads exactly zero
            return ImuSample(t_us=t_us, gyro_rad_s=np.zeros(3), accel_m_s2=np.zeros(3))
        if self.fail == 2:    # stuck: the last good sample, again and again
            if self._last_good is None:  # failed from the start (e.g. kept across a reset)
                self._last_good = sample
            last = self._last_good
            return ImuSample(t_us=t_us, gyro_rad_s=last.gyro_rad_s.copy(), accel_m_s2=last.accel_m_s2.copy())
        # garbage: uniform within the sensor ranges (values a real IMU could report)
        cfg = self.cfg
        r = self.garbage_rng.uniform(-1.0, 1.0, 6)
        return ImuSample(t_us=t_us, gyro_rad_s=r[:3] * cfg.gyro_range_rad_s, accel_m_s2=r[3:] * cfg.accel_range_m_s2)

    @property
    def gyro_bias(self) -> np.ndarray:
        """Current gyro bias (rad/s), body frame."""
        return np.array(self._gb)

    @gyro_bias.setter
    def gyro_bias(self, value: np.ndarray) -> None:
        self._gb = [float(v) for v in value]

    @property
    def accel_bias(self) -> np.ndarray:
        """Current accelerometer bias (m/s^2), body frame."""
        return np.array(self._ab)

    @accel_bias.setter
    def accel_bias(self, value: np.ndarray) -> None:
        self._ab = [float(v) for v in value]


class PositionSensor:
    """World position fix with white noise and a latency of whole plant steps."""

    def __init__(self, cfg: PositionSensorConfig, plant_rate_hz: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.divider = divider_for(cfg.rate_hz, plant_rate_hz)
        self.latency_steps = int(round(cfg.latency_s * plant_rate_hz))
        self._queue: deque[tuple[int, PositionSample]] = deque()

    def measure(self, step: int, t_us: int, pos: Sequence[float]) -> None:
        noisy = np.asarray(pos, dtype=float) + self.cfg.noise_m * self.rng.standard_normal(3)
        self._queue.append((step + self.latency_steps, PositionSample(t_us=t_us, pos_m=noisy)))

    def deliver(self, step: int) -> PositionSample | None:
        """The newest sample due at or before ``step`` (older due ones are superseded)."""
        out = None
        q = self._queue
        while q and q[0][0] <= step:
            out = q.popleft()[1]
        return out


class HeadingSensor:
    def __init__(self, cfg: HeadingSensorConfig, plant_rate_hz: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.divider = divider_for(cfg.rate_hz, plant_rate_hz)

    def measure(self, t_us: int, psi_rad: float) -> HeadingSample:
        n = float(self.rng.standard_normal())
        return HeadingSample(t_us=t_us, psi_rad=wrap_pi(psi_rad + self.cfg.noise_rad * n))


class BaroSensor:
    def __init__(self, cfg: BaroConfig, plant_rate_hz: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.divider = divider_for(cfg.rate_hz, plant_rate_hz)
        self._walk = cfg.bias_walk_m_sqrt_s * math.sqrt(self.divider / plant_rate_hz)
        self.bias_m = 0.0

    def measure(self, t_us: int, z_m: float) -> BaroSample:
        n1, n2 = self.rng.standard_normal(2)
        alt = z_m + self.bias_m + self.cfg.noise_m * float(n1)
        self.bias_m += self._walk * float(n2)
        return BaroSample(t_us=t_us, alt_m=alt)
