"""A starved control loop on a free-running plant (sitl.starved_loop), in one process.

The plant runs at real time whatever the autopilot does; the autopilot's passes cost simulated
wall time: 1.2 ms a pass, 2.5 times more during a 6 s overload, plus seeded stalls of 5-45 ms in
1 % of the passes (loop p50 ~3 ms, p99 ~15 ms, max 45 ms: what the ground-station flood of the
safety report did to the real process). Measured (seed 0, stall seeds 1, 2):

    policy   max hover error   max estimate error   max tilt   max command age
    fifo     0.41 m            0.03 m               0.84 rad   73 ms   (the old loop: in order)
    newest   0.03 m            0.03 m               0.11 rad   48 ms   (the autopilot's now)

Asserted: the newest-frame loop keeps the hover within 0.1 m, the estimate within 0.1 m and the
tilt within 0.3 rad while frames are really skipped and reported; the old in-order loop under
the same stalls leaves 0.3 m (so the profile is severe enough to tell them apart). A loop that
cannot keep up at all (4x overload: every pass longer than a frame) is declared SUSTAINED by the
overrun monitor, which is what triggers the failsafe.
"""

from __future__ import annotations

import pytest

from autopilot.configuration import load_config
from sitl.starved_loop import StallProfile, run

REALISTIC = dict(control_s=0.0012, estimate_s=0.0003, overload_start_s=2.0, overload_end_s=8.0,
                 overload_factor=2.5, stall_probability=0.01, stall_s=(0.005, 0.045))


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper-nominal")


@pytest.mark.parametrize("stall_seed", [1, 2])
def test_newest_frame_loop_holds_the_hover_under_stalls(cfg, stall_seed) -> None:
    r = run(cfg, "newest", 10.0, 0, StallProfile(**REALISTIC, seed=stall_seed))
    assert r.finite
    assert r.frames_skipped > 50 and r.overrun_reported  # frames really were late, and it said so
    assert r.max_position_error_m < 0.1
    assert r.max_estimate_error_m < 0.1
    assert r.max_tilt_rad < 0.3
    assert r.max_answer_age_s < 0.06  # never more than one stall behind
    assert r.max_command_rad_s <= cfg.vehicle.omega_max_rad_s + 1e-6


def test_in_order_loop_loses_the_hover_under_the_same_stalls(cfg) -> None:
    r = run(cfg, "fifo", 10.0, 0, StallProfile(**REALISTIC, seed=1))
    assert r.max_position_error_m > 0.3 or not r.finite


def test_a_loop_that_cannot_keep_up_is_declared_sustained(cfg) -> None:
    severe = dict(REALISTIC, overload_factor=4.0, stall_probability=0.03)
    r = run(cfg, "newest", 6.0, 0, StallProfile(**severe, seed=1))
    assert r.overrun_sustained
