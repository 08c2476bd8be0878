"""Closed loop on truth: plant and flight-controller core in one process (no IPC).

Thresholds are set from measurement (truth feedback, default rigid-body plant with motor lag,
seed 0, measured on the commit that added this file) with margin, and stated here:

- hover: measured max drift ~0 mm after 3 s; threshold 2 mm over [3, 10] s.
- paper-nominal helix, 20 s: measured RMS over [5, 20] s ~0.2-0.3 mm; threshold 2 mm.
- paper-disturbed, 25 s (gust at 20 s): compensation on ~8-10 mm RMS over [5, 25] s, off ~390 mm;
  required: on < 25 mm and on at least 10x smaller than off.

Wall-clock limits never appear here; benchmarks are ``python -m sitl.evaluate --json``.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.control.truth_estimator import TruthEstimator
from autopilot.flight_core import FlightCore
from autopilot.navigation.reference import HoverReference
from sitl.evaluate import run
from sitl.plant import Plant


def _fly(config, reference, seconds):
    plant = Plant(config, seed=0)
    core = FlightCore(config, TruthEstimator(config), reference)
    frame, truth = plant.initial_frame(), plant.truth()
    rows = []
    for _ in range(int(round(seconds * 1e6 / plant.frame_period_us))):
        cmd = core.step(frame, truth)
        frame = plant.advance(cmd.omega_rad_s)
        truth = plant.truth()
        rows.append((truth.t_us * 1e-6, *truth.pos_m, *truth.euler_rad))
    return core, np.array(rows)


def test_hover_holds_and_schedules_from_timestamps():
    cfg = load_config("paper-nominal", ["scenario.initial.euler_rad=[0,0,0]"])
    core, rows = _fly(cfg, HoverReference((0.0, 0.0, 0.0)), 10.0)
    late = rows[rows[:, 0] >= 3.0]
    err = np.linalg.norm(late[:, 1:4], axis=1)
    assert err.max() < 2e-3
    assert np.abs(late[:, 4:7]).max() < 1e-3
    c = core.counters
    assert c.inner_steps == len(rows)          # 250 Hz: every frame
    assert c.outer_steps == len(rows) // 5     # 50 Hz: every 5th frame
    assert c.solver_fallbacks == 0 and c.constraint_violations == 0


def test_hover_recovers_yaw_offset_the_short_way():
    cfg = load_config("paper-nominal", ["scenario.initial.euler_rad=[0,0,3.0]"])
    core, rows = _fly(cfg, HoverReference((0.0, 0.0, 0.0), yaw_rad=-3.0), 8.0)
    psi = rows[:, 6]
    # -3.0 is 0.28 rad away through +-pi: psi must never pass near 0
    assert np.all(np.abs(psi) > 2.5)
    assert abs(((psi[-1] + 3.0 + np.pi) % (2 * np.pi)) - np.pi) < 0.02
    assert np.linalg.norm(rows[-1, 1:4]) < 0.02


def test_paper_nominal_helix_is_tracked():
    res = run(load_config("paper-nominal"), "truth", duration_s=20.0, seed=0)
    assert res.finite
    assert res.rms_error_m < 2e-3, res
    assert res.solver_fallbacks == 0 and res.constraint_violations == 0


@pytest.fixture(scope="module")
def disturbed_pair():
    on = run(load_config("paper-disturbed", ["controller.disturbance_compensation=true"]), "truth", 25.0, 0)
    off = run(load_config("paper-disturbed", ["controller.disturbance_compensation=false"]), "truth", 25.0, 0)
    return on, off


def test_compensation_on_beats_off_on_paper_disturbed(disturbed_pair):
    on, off = disturbed_pair
    assert on.finite and off.finite
    assert on.rms_error_m < 25e-3, on
    assert on.rms_error_m * 10.0 < off.rms_error_m, (on, off)


def test_log_has_the_documented_columns(tmp_path):
    path = tmp_path / "log.csv"
    run(load_config("paper-nominal"), "truth", duration_s=0.2, seed=0, log_path=str(path))
    header = path.read_text().splitlines()[0].split(",")
    expected = ["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "phi_rad", "theta_rad",
                "psi_rad", "p_rad_s", "q_rad_s", "r_rad_s", "omega1_rad_s", "omega2_rad_s",
                "omega3_rad_s", "omega4_rad_s", "wind_x_m_s", "wind_y_m_s", "wind_z_m_s", "sim_event",
                "ref_x_m", "ref_y_m", "ref_z_m", "u1_n", "u2_nm", "u3_nm", "u4_nm"]
    assert header == expected
    assert len(path.read_text().splitlines()) == 1 + 50
