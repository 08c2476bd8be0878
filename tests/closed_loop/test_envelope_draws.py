"""Fixed hard draws of the +-40 % envelope, flown in process as the campaign flies them.

Light vehicles with strong rotors (thrust gain b/m >= 1.5 of Table 1's) were where the cascade
lost its margin: the additive disturbance estimate took the thrust error for a disturbance and
the model's gain stayed Table 1's, so the loop gain rose by the gain and a ~1 Hz pitch
oscillation set in (docs/paper.md, "Robustness across the envelope"). Before the thrust-gain
estimate, envelope draw 53 tumbled (tilt 116 deg) and draw 18 flew 59.5 cm RMS; corner 10
(mass 0.6, b 1.4: thrust gain 2.33, with Ixx 1.4) tumbled (tilt 179 deg), as did all 15 corners
of thrust gain 2.33 with their drawn weather. Each is flown for the campaign's 60 s helix on
the EKF with its own wind, turbulence, gust and drag; figures as ``sitl.evaluate`` gives them
(``python -m sitl.campaign envelope --draws 18,53`` flies the same runs).
"""

from __future__ import annotations

import math

import pytest

from autopilot.configuration import load_config
from sitl import evaluate
from sitl.campaign_config import load_campaign, make_draw, run_overrides


def _fly(campaign_name: str, draw_index: int, overrides: tuple[str, ...] = ()) -> evaluate.EvaluationResult:
    campaign = load_campaign(campaign_name)
    arm = next(a for a in campaign.arms if a.name == "ours")
    base = load_config(campaign.config.scenario, list(campaign.base_overrides))
    draw = make_draw(campaign, draw_index, base)
    cfg = load_config(campaign.config.scenario, [*run_overrides(campaign, draw, arm), *overrides])
    return evaluate.run(cfg, campaign.config.estimator, campaign.config.duration_s, draw.plant_seed)


CASES = [
    pytest.param("envelope", 53, id="envelope-53-tumbled"),
    pytest.param("envelope", 18, id="envelope-18-59cm"),
    # corners draw k: bit j of k is scale j high (mass, b, d, Ixx, Iyy, Izz, J): mass 0.6, b 1.4,
    # d 0.6, Ixx 1.4, Iyy 0.6, Izz 0.6, rotor inertia 0.6 -> 0b0001010 = 10
    pytest.param("corners", 10, id="corner-10-tumbled"),
]


@pytest.mark.parametrize("campaign_name, draw_index", CASES)
def test_hard_draw_tracks_the_helix(campaign_name, draw_index) -> None:
    r = _fly(campaign_name, draw_index)
    assert r.finite
    assert r.max_tilt_rad < math.radians(60.0), f"tilt {math.degrees(r.max_tilt_rad):.0f} deg"
    assert r.rms_error_m < 0.015, f"RMS {100 * r.rms_error_m:.2f} cm"
    assert r.max_error_m < 0.05, f"max {100 * r.max_error_m:.2f} cm"
    assert r.constraint_violations == 0 and r.solver_fallbacks == 0
    # the thrust gain is what the estimator learnt: the plant's b/m over Table 1's, up to the
    # body-z aerodynamic force it takes as thrust by design (the climbing helix's vertical drag,
    # the gust's body-z part: up to 4 % on a corner of gain 2.33)
    assert r.thrust_gain_estimate == pytest.approx(r.thrust_gain_true, rel=0.05)
