"""The compiled trajectory-leg kernel (``autopilot.navigation.kernels``) against the numpy
reference it replaces (``SpeedProfile.evaluate`` then ``HermitePath.evaluate``), and the
timeline's leg split against a per-time evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.navigation import kernels
from autopilot.navigation.paths import HermitePath
from autopilot.navigation.speed_profile import SpeedProfile
from autopilot.navigation.timeline import leg_states_compiled
from autopilot.navigation.trajectory import takeoff_trajectory

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not available")


def _helix_points(n: int = 40) -> np.ndarray:
    th = np.linspace(0.0, 4.0 * np.pi, n)
    return np.stack([np.cos(th), np.sin(th), 0.1 * th], axis=1)


@pytest.mark.parametrize("v_start", [0.0, 0.4])
def test_kernel_matches_numpy_reference(v_start: float) -> None:
    path = HermitePath.catmull_rom(_helix_points())
    profile = SpeedProfile(path.segment_lengths_m, [0.5] * path.n_segments, 0.5, v_start)
    tau = np.concatenate([[-1.0, 0.0], np.linspace(0.0, profile.duration_s, 997), [profile.duration_s + 2.0]])
    ref = path.evaluate(*profile.evaluate(tau))
    got = leg_states_compiled(profile, path, tau)
    for r, g, name in zip(ref, got, ("pos", "vel", "acc")):
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-9, err_msg=name)
    # at rest at and after the end, at the end point
    assert np.all(got[1][-1] == 0.0) and np.all(got[2][-1] == 0.0)
    np.testing.assert_allclose(got[0][-1], path.points[-1], atol=1e-9)


def test_straight_line_kernel() -> None:
    path = HermitePath.line(np.zeros(3), np.array([3.0, 4.0, 0.0]))
    profile = SpeedProfile(path.segment_lengths_m, [1.0], 1.0)
    tau = np.linspace(0.0, profile.duration_s, 50)
    p, v, a = leg_states_compiled(profile, path, tau)
    s, sv, sa = profile.evaluate(tau)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), s, atol=1e-9)
    np.testing.assert_allclose(v, np.outer(sv, [0.6, 0.8, 0.0]), atol=1e-12)
    np.testing.assert_allclose(a, np.outer(sa, [0.6, 0.8, 0.0]), atol=1e-12)


def test_timeline_split_matches_per_time_evaluation() -> None:
    """Previews across leg boundaries (takeoff: spool/climb/hold) equal one-time evaluations,
    sorted or not."""
    nav = load_config().navigation
    tr = takeoff_trajectory(nav, 0.0, [0.0, 0.0, 0.0], 0.3, 3.0)
    times = np.linspace(0.0, 15.0, 301)
    batch = tr._tl.evaluate(times)
    single = [tr._tl.evaluate(np.array([t])) for t in times]
    for i, name in enumerate(("pos", "vel", "acc")):
        np.testing.assert_allclose(batch[i], np.vstack([s[i] for s in single]), atol=1e-12, err_msg=name)
    perm = np.random.default_rng(1).permutation(times.size)
    shuffled = tr._tl.evaluate(times[perm])
    for i in range(3):
        np.testing.assert_allclose(shuffled[i], batch[i][perm], atol=1e-12)
