"""Reference sources: the paper's timed helix (Eq. 19) with preview."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.navigation.reference import HelixReference, HoverReference, ReferenceSource


def test_helix_is_eq19():
    ref = HelixReference()
    for t in (0.0, 1.3, 7.0, 42.5):
        np.testing.assert_allclose(ref.position(t), [math.cos(t / 2), math.sin(t / 2), t / 10], atol=1e-15)
    assert ref.yaw_rad(3.0) == 0.0


def test_preview_samples_the_future_on_the_grid():
    ref = HelixReference()
    pv = ref.preview(2.0, 0.02, 30)
    assert pv.shape == (30, 3)
    for i in (0, 1, 17, 29):
        np.testing.assert_allclose(pv[i], ref.position(2.0 + 0.02 * i), atol=1e-15)


def test_helix_speed_matches_paper_timing():
    ref = HelixReference()
    speed = np.linalg.norm(ref.velocity(5.0))
    assert speed == pytest.approx(math.sqrt(0.5 ** 2 + 0.1 ** 2))
    dt = 1e-6
    np.testing.assert_allclose((ref.position(5.0 + dt) - ref.position(5.0)) / dt, ref.velocity(5.0), atol=1e-5)


def test_generalised_helix_parameters():
    ref = HelixReference(radius_m=2.0, angular_rate_rad_s=1.0, climb_rate_m_s=0.0, center_m=(1, 2, 3),
                         yaw_rad=0.5, start_time_s=10.0)
    np.testing.assert_allclose(ref.position(10.0), [3.0, 2.0, 3.0])
    assert ref.yaw_rad(0.0) == 0.5


def test_sources_implement_the_protocol():
    def use(src: ReferenceSource) -> np.ndarray:
        return src.preview(0.0, 0.1, 3)

    assert use(HelixReference()).shape == (3, 3)
    np.testing.assert_allclose(use(HoverReference((1.0, 2.0, 3.0))), np.tile([1.0, 2.0, 3.0], (3, 1)))
