"""The thrust-gain estimator (autopilot.estimation.thrust_gain) alone and inside the EKF.

The filter: convergence from the wrong prior across the +-40 % envelope (gain 0.43..2.33),
consistency (NEES of a Monte Carlo over the prior and the random walk inside its chi-square
bounds), gating of outliers and re-initialisation after a step, invalid input ignored, reset.
Inside the EKF: nothing is learnt on the ground or at idle, the gain is what the disturbance is
defined against, and a reset (a new plant epoch rebuilds the estimator) restores the prior.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from autopilot.configuration import load_config
from autopilot.estimation import ErrorStateEkf
from autopilot.estimation.thrust_gain import ThrustGainEstimator, ThrustGainSettings
from sitl.plant import Plant

G = 9.81
DT_S = 0.02  # the EKF's pseudo-measurement period (5 IMU samples at 250 Hz)


def _fly_filter(gain_true: float, seconds: float, rng: np.random.Generator, sigma: float = 0.15,
                est: ThrustGainEstimator | None = None) -> tuple[ThrustGainEstimator, list[float]]:
    """Hover-like measurements: U1 / m_nominal near the hover of the true gain, noisy f_z."""
    est = est or ThrustGainEstimator()
    trace = []
    for _ in range(int(round(seconds / DT_S))):
        h = G / gain_true * (1.0 + 0.1 * rng.standard_normal())  # thrust varies as the MPC flies
        est.predict(DT_S)
        est.update(gain_true * h + sigma * rng.standard_normal(), h)
        trace.append(est.gain)
    return est, trace


@pytest.mark.parametrize("gain_true", [0.43, 0.7, 1.0, 1.6, 2.33])
def test_converges_from_the_nominal_prior_across_the_envelope(gain_true) -> None:
    rng = np.random.default_rng(3)
    est, trace = _fly_filter(gain_true, 10.0, rng)
    n_2s = int(2.0 / DT_S)
    # within 10 % after 2 s of flight, within 1 % after 10 s; the posterior sigma says so too
    assert abs(trace[n_2s] / gain_true - 1.0) < 0.10, trace[n_2s]
    assert abs(est.gain / gain_true - 1.0) < 0.01, est.gain
    assert abs(est.gain - gain_true) < 4.0 * est.std
    assert est.updates == len(trace) and est.rejections == 0


def test_nees_inside_chi2_bounds() -> None:
    """Monte Carlo over the filter's own model (prior, walk, noise): the normalised estimation
    error squared, averaged over the runs, lies inside the two-sided 99 % chi-square bounds."""
    s = ThrustGainSettings()
    rng = np.random.default_rng(11)
    n_runs, steps = 200, int(5.0 / DT_S)
    checks = (5, 50, steps - 1)  # 0.1 s, 1 s, 5 s
    nees = {k: [] for k in checks}
    for _ in range(n_runs):
        est = ThrustGainEstimator(s)
        gain = s.initial_gain + s.initial_std * rng.standard_normal()
        gain = max(gain, 0.3)
        for k in range(steps):
            gain += s.walk_per_sqrt_s * math.sqrt(DT_S) * rng.standard_normal()
            h = G / gain * (1.0 + 0.1 * rng.standard_normal())
            est.predict(DT_S)
            est.update(gain * h + s.meas_noise_m_s2 * rng.standard_normal(), h)
            if k in nees:
                nees[k].append((est.gain - gain) ** 2 / est.std ** 2)
    lo, hi = chi2.ppf([0.005, 0.995], n_runs) / n_runs
    for k, values in nees.items():
        assert lo < np.mean(values) < hi, (k, np.mean(values), lo, hi)


def test_an_outlier_is_gated_and_a_step_reinitialises() -> None:
    rng = np.random.default_rng(5)
    est, _ = _fly_filter(1.2, 5.0, rng)
    before = est.gain
    h = G / 1.2
    assert est.update(1.2 * h + 50.0, h) is False  # a 50 m/s^2 spike (a bump, a bad sample)
    assert est.gain == before and est.rejections == 1
    # a payload of +60 % mass dropped onto the vehicle: gain 1.2 -> 0.75, far outside the gate
    # the random walk allows; after the run of rejections it is re-initialised and converges
    est, trace = _fly_filter(0.75, 10.0, rng, est=est)
    assert est.resets >= 1
    assert abs(est.gain / 0.75 - 1.0) < 0.01, est.gain


def test_invalid_measurements_are_ignored() -> None:
    est = ThrustGainEstimator()
    for z, h in ((math.nan, 9.8), (9.8, math.nan), (9.8, 0.0), (9.8, -1.0), (math.inf, 9.8)):
        assert est.update(z, h) is False
    est.predict(math.nan)
    est.predict(-1.0)
    assert est.gain == 1.0 and est.std == pytest.approx(0.5) and est.updates == 0


def test_reset_restores_the_prior() -> None:
    est, _ = _fly_filter(2.0, 5.0, np.random.default_rng(1))
    assert est.gain > 1.9
    est.reset()
    assert est.gain == 1.0 and est.std == pytest.approx(ThrustGainSettings().initial_std)
    assert est.updates == est.rejections == est.resets == 0


def test_gain_clamped_to_its_bounds() -> None:
    s = ThrustGainSettings()
    est = ThrustGainEstimator(s)
    for _ in range(2000):  # a thrust model that is no gain error at all (a vehicle held down)
        est.predict(DT_S)
        est.update(200.0, 9.8)
    assert s.min_gain <= est.gain <= s.max_gain


# ---- inside the EKF ---------------------------------------------------------------------------


def _ground_ekf(overrides=()) -> tuple[ErrorStateEkf, Plant]:
    cfg = load_config("ground-start", overrides=list(overrides))
    return ErrorStateEkf(cfg), Plant(cfg, seed=0)


@pytest.mark.parametrize("u1_fraction", [0.0, 0.2])
def test_ekf_learns_nothing_on_the_ground_or_at_idle(u1_fraction) -> None:
    """Resting on the ground with the motors off (U1 0) or idling below the disturbance's
    minimum thrust fraction: the ground carries the weight, so no thrust gain is learnt."""
    ekf, plant = _ground_ekf(["scenario.uncertainty.mode=\"scale\"", "scenario.uncertainty.scale.mass=0.6"])
    cfg = ekf.cfg
    u1 = u1_fraction * ekf.m_nom * ekf.g
    frame = plant.initial_frame()
    for _ in range(int(5.0 * 250)):
        nav = ekf.update(frame, u1)
        frame = plant.advance(np.zeros(4))
    assert ekf.aligned
    assert nav.thrust_gain == 1.0 and ekf.thrust_gain.updates == 0
    assert cfg.thrust_gain_estimation


def test_ekf_disturbance_is_defined_against_the_gain_and_reset_restores_it() -> None:
    """A light vehicle (gain 1 / 0.6) in a steady hover on the EKF: the gain carries the
    thrust error, the disturbance stays near zero (no wind), and ``reset`` (what a new plant
    epoch does: the estimator is rebuilt) brings back the prior. Without the gain estimate the
    disturbance lumps the thrust error, as before."""
    from autopilot.flight_core import FlightCore
    from autopilot.navigation.reference import HoverReference

    def hover(estimate: bool):
        cfg = load_config("paper-nominal", overrides=[
            "scenario.uncertainty.mode=\"scale\"", "scenario.uncertainty.scale.mass=0.6",
            f"estimator.thrust_gain_estimation={'true' if estimate else 'false'}"])
        plant = Plant(cfg, seed=0)
        ekf = ErrorStateEkf(cfg)
        core = FlightCore(cfg, ekf, HoverReference(np.array(cfg.scenario.initial.position_m)))
        frame = plant.initial_frame()
        for _ in range(int(8.0 * 250)):
            frame = plant.advance(core.step(frame).omega_rad_s)
        return core.nav, ekf

    nav, ekf = hover(True)
    assert nav.thrust_gain == pytest.approx(1.0 / 0.6, rel=0.03)
    assert float(np.linalg.norm(nav.disturbance_accel_m_s2)) < 0.3
    ekf.reset()
    assert ekf.thrust_gain.gain == 1.0 and ekf.thrust_gain.updates == 0
    nav_off, _ = hover(False)
    assert nav_off.thrust_gain == 1.0
    # d = (gain - 1) U1 / m_nom along body z ~ g (1 - 0.6) = 3.9 m/s^2 up
    assert float(nav_off.disturbance_accel_m_s2[2]) == pytest.approx(G * 0.4, abs=0.4)


def test_a_new_plant_epoch_starts_from_the_prior() -> None:
    """The autopilot process rebuilds its estimator on a new plant epoch (a restarted plant may
    be another vehicle): a gain learnt on the old plant is not carried over."""
    from autopilot.plant_link import SensorMessage
    from param_rig import EPOCH, Rig

    rig = Rig()
    rig.step(5)
    old = rig.proc.core.estimator
    old.thrust_gain._reinitialise(1.7)  # as if learnt in flight on the old plant
    rig.plant = Plant(rig.config, seed=1)
    rig.frame = rig.plant.initial_frame()
    rig.proc._serve(rig.link, [SensorMessage(EPOCH + 1, 0, rig.frame)])
    assert rig.proc.stats.plant_restarts == 1
    est = rig.proc.core.estimator
    assert est is not old and est.thrust_gain.gain == 1.0 and est.thrust_gain.updates == 0
