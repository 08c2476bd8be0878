"""Closed loop on the EKF: plant + flight core (cascade MPC) flying on the estimator's NavState.

Thresholds, set from measurement (seed 0, 60 s runs, errors over t in [5, 60] s; these tests fly
30 s to stay fast, the figures are similar):

    scenario          compensation  tracking RMS / max (mm)   estimation RMS pos / vel / att
    paper-nominal     on            9.0 / 18.5                6.8 mm / 9.5 mm/s / 4.9 mrad
    paper-disturbed   on            10.3 / 30.4               6.8 mm / 9.5 mm/s / 3.4 mrad
    paper-disturbed   off           386 / 404

Asserted: paper-nominal RMS <= 15 mm (the issue's target), paper-disturbed RMS <= 30 mm with
compensation and at least 5 times smaller than without it (measured ~37x); the filter stays
healthy with no reset, and its position/velocity errors stay near the reported uncertainty.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.estimation import ErrorStateEkf
from autopilot.estimation.jacobians import quat_conj, quat_log, quat_multiply_fast
from autopilot.flight_core import FlightCore
from autopilot.navigation.reference import HelixReference
from sitl.plant import Plant

DURATION_S = 30.0
WINDOW_START_S = 5.0


def fly_on_ekf(scenario: str, compensation: bool = True, seed: int = 0, duration: float = DURATION_S):
    cfg = load_config(scenario, overrides=[f"controller.disturbance_compensation={str(compensation).lower()}"])
    plant = Plant(cfg, seed)
    ekf = ErrorStateEkf(cfg)
    ref = HelixReference()
    core = FlightCore(cfg, ekf, ref)
    frame = plant.initial_frame()
    track, ep, ev, ea, pos_std = [], [], [], [], []
    for _ in range(int(round(duration * 1e6 / plant.frame_period_us))):
        tr = plant.truth()
        cmd = core.step(frame)  # no truth: the core flies on the EKF
        nav = core.nav
        if tr.t_us >= WINDOW_START_S * 1e6:
            track.append(float(np.linalg.norm(tr.pos_m - ref.preview(tr.t_us * 1e-6, 0.0, 1)[0])))
            ep.append(nav.pos_m - tr.pos_m)
            ev.append(nav.vel_m_s - tr.vel_m_s)
            ea.append(quat_log(quat_multiply_fast(quat_conj(nav.quat_wxyz), tr.quat_wxyz)))
            pos_std.append(nav.pos_std_m)
        frame = plant.advance(cmd.omega_rad_s)
    rms = lambda x: float(np.sqrt(np.mean(np.sum(np.square(x), axis=1))))  # noqa: E731
    track = np.array(track)
    return dict(
        rms_m=float(np.sqrt(np.mean(track ** 2))), max_m=float(track.max()),
        est_pos_rms_m=rms(ep), est_vel_rms_m_s=rms(ev), est_att_rms_rad=rms(ea),
        mean_pos_std_m=float(np.mean(pos_std)), health=ekf.health(), counters=core.counters,
    )


@pytest.fixture(scope="module")
def disturbed():
    return {c: fly_on_ekf("paper-disturbed", c) for c in (True, False)}


def _assert_filter_fine(res) -> None:
    h = res["health"]
    assert h.healthy and h.converged and h.reset_count == 0 and h.disturbance_resets == 0
    # the filter's own uncertainty describes its error (3-D RMS vs sqrt(trace P))
    assert 0.5 * res["mean_pos_std_m"] < res["est_pos_rms_m"] < 2.0 * res["mean_pos_std_m"]
    assert res["est_pos_rms_m"] < 0.012 and res["est_vel_rms_m_s"] < 0.02
    assert res["est_att_rms_rad"] < 0.01


def test_paper_nominal_tracked_on_ekf() -> None:
    res = fly_on_ekf("paper-nominal", True)
    assert math.isfinite(res["rms_m"])
    assert res["rms_m"] <= 0.015, res
    assert res["max_m"] <= 0.04, res
    assert res["counters"].solver_fallbacks == 0
    _assert_filter_fine(res)


def test_paper_disturbed_tracked_on_ekf_with_compensation(disturbed) -> None:
    on = disturbed[True]
    assert on["rms_m"] <= 0.03, on
    assert on["max_m"] <= 0.08, on
    _assert_filter_fine(on)


def test_compensation_on_beats_off_on_ekf(disturbed) -> None:
    on, off = disturbed[True], disturbed[False]
    assert off["rms_m"] >= 5.0 * on["rms_m"], (on["rms_m"], off["rms_m"])
    # the estimator is the same in both runs: it does its job without compensation as well
    _assert_filter_fine(off)


def test_evaluate_runs_on_the_ekf() -> None:
    """``python -m sitl.evaluate --estimator ekf`` path (short flight)."""
    from sitl.evaluate import run

    res = run(load_config("paper-nominal"), "ekf", duration_s=8.0, seed=1)
    assert res.estimator == "ekf" and res.finite
    assert res.rms_error_m < 0.03
