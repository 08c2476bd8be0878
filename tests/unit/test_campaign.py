"""Monte Carlo campaigns (``sitl.campaign``): seeded draws, validation, failure rows, resume,
the report, and the reproduce command."""

from __future__ import annotations

import csv
import json
import math
import shlex
from pathlib import Path

import numpy as np
import pytest

from autopilot.configuration import ConfigError, load_config
from sitl import campaign as camp
from sitl.campaign_config import (
    QUANTITIES,
    Distribution,
    load_campaign,
    make_draw,
    reproduce_command,
    run_overrides,
)

REPO = Path(__file__).resolve().parents[2]


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


TINY = """
[campaign]
scenario = "paper-nominal"
draws = 3
seed = 5
estimator = "truth"
duration_s = 6.0
[[campaign.arms]]
name = "ours"
set = ["controller.disturbance_compensation=true"]
[[campaign.arms]]
name = "paper"
set = ["controller.disturbance_compensation=false"]
"""


def test_draw_depends_only_on_the_campaign_seed_and_its_index(tmp_path) -> None:
    c = load_campaign(str(_write(tmp_path, TINY)))
    base = load_config(c.config.scenario)
    forward = [make_draw(c, k, base) for k in range(3)]
    backward = [make_draw(c, k, base) for k in (2, 1, 0)][::-1]
    assert [d.values for d in forward] == [d.values for d in backward]
    assert [d.plant_seed for d in forward] == [d.plant_seed for d in backward]
    assert forward[0].values != forward[1].values
    other = load_campaign(str(_write(tmp_path, TINY)), ["campaign.seed=6"])
    assert make_draw(other, 0, base).values != forward[0].values


def test_envelope_defaults_cover_the_40_percent_envelope() -> None:
    c = load_campaign("envelope")
    assert c.config.draws == 200 and c.config.estimator == "ekf" and c.config.duration_s == 60.0
    assert [a.name for a in c.arms] == ["ours", "paper"]
    base = load_config(c.config.scenario)
    vals = np.array([[make_draw(c, k, base).values[q] for q in ("mass", "thrust_coeff", "ixx", "rotor_inertia")]
                     for k in range(300)])
    assert vals.min() >= 0.6 and vals.max() <= 1.4
    assert vals.min() < 0.62 and vals.max() > 1.38  # the whole +-40 %, not a corner of it
    w = np.array([make_draw(c, k, base).values["wind_speed_m_s"] for k in range(100)])
    assert w.min() >= 0.0 and w.max() <= 2.0


def test_corners_visit_every_corner_of_the_seven_scales_once() -> None:
    c = load_campaign("corners")
    assert c.config.draws == 128 and [a.name for a in c.arms] == ["ours", "paper"]
    base = load_config(c.config.scenario)
    scales = ("mass", "thrust_coeff", "drag_coeff", "ixx", "iyy", "izz", "rotor_inertia")
    draws = [make_draw(c, k, base) for k in range(128)]
    corners = {tuple(d.values[q] for q in scales) for d in draws}
    assert len(corners) == 128 and {v for cnr in corners for v in cnr} == {0.6, 1.4}
    # bit j of the index is scale j high; the weather is still drawn per draw
    assert [draws[58].values[q] for q in scales] == [0.6, 1.4, 0.6, 1.4, 1.4, 1.4, 0.6]
    assert len({d.values["wind_speed_m_s"] for d in draws}) == 128
    assert make_draw(c, 128, base).values["mass"] == draws[0].values["mass"]  # repeats in order


def test_draws_option_takes_ranges_and_lists() -> None:
    assert camp.parse_draws("16,18,50:53", 200) == [16, 18, 50, 51, 52]
    assert camp.parse_draws(":3", 200) == [0, 1, 2] and camp.parse_draws("198:", 200) == [198, 199]
    assert camp.parse_draws("5,5,4", 200) == [5, 4]
    for bad in ("200", "-1", "a", ",", "3:1x"):
        with pytest.raises(ValueError):
            camp.parse_draws(bad, 200)


def test_distributions() -> None:
    rng = np.random.default_rng(0)
    assert Distribution("fixed", value=3.5).draw(rng) == 3.5
    xs = [Distribution("normal", lo=-1.0, hi=1.0, mean=0.0, std=10.0).draw(rng) for _ in range(200)]
    assert min(xs) == -1.0 and max(xs) == 1.0  # clipped
    ys = np.array([Distribution("normal", lo=-100, hi=100, mean=2.0, std=0.5).draw(rng) for _ in range(4000)])
    assert abs(ys.mean() - 2.0) < 0.05 and abs(ys.std() - 0.5) < 0.05
    # every quantity consumes one number: a fixed one does not shift the others
    c1 = Distribution("uniform", lo=0, hi=1)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    Distribution("fixed", value=1.0).draw(r1)
    c1.draw(r2)
    assert c1.draw(r1) == c1.draw(r2)
    corner = Distribution("corner", lo=0.6, hi=1.4)
    assert corner.draw(rng, False) == 0.6 and corner.draw(rng, True) == 1.4


@pytest.mark.parametrize("text,needle", [
    (TINY.replace("draws = 3", "draws = 0"), "campaign.draws"),
    (TINY.replace("draws = 3", "drawz = 3"), "unknown key 'campaign.drawz'"),
    (TINY + "[campaign.draw.mass]\nkind = \"uniform\"\nlo = 2.0\nhi = 1.0\n", "campaign.draw.mass"),
    (TINY + "[campaign.draw.mass]\nkind = \"gauss\"\n", "campaign.draw.mass.kind"),
    (TINY.replace("controller.disturbance_compensation=false", "controller.no_such_key=1"), "controller.no_such_key"),
    (TINY.replace('name = "paper"', 'name = "ours"'), "unique"),
])
def test_bad_campaign_files_name_the_file_and_key(tmp_path, text, needle) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_campaign(str(p))
    assert str(p) in str(e.value) and needle in str(e.value)


def test_unknown_campaign_lists_the_available_ones() -> None:
    with pytest.raises(ConfigError, match="envelope"):
        load_campaign("no-such-campaign")


def test_reproduce_command_carries_every_override(tmp_path) -> None:
    c = load_campaign(str(_write(tmp_path, TINY)))
    d = make_draw(c, 1, load_config(c.config.scenario))
    argv = shlex.split(reproduce_command(c, d, c.arms[1]))
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == run_overrides(c, d, c.arms[1])
    assert argv[argv.index("--seed") + 1] == str(d.plant_seed)
    assert argv[argv.index("--estimator") + 1] == "truth"
    cfg = load_config(c.config.scenario, sets)  # the overrides build a valid flight
    assert cfg.scenario.uncertainty.scale.mass == pytest.approx(d.values["mass"])
    assert not cfg.controller.disturbance_compensation
    assert len(cfg.scenario.wind.gusts) == 1


def test_a_failing_run_is_a_row_with_its_reason(tmp_path) -> None:
    c = load_campaign(str(_write(tmp_path, TINY)))
    task = next(camp.tasks_for(c, [0]))
    bad = camp.RunTask(**{**task.__dict__, "overrides": (*task.overrides, "scenario.initial.position_m=[0, 0]")})
    row = camp.fly(bad)
    assert row["outcome"] == "failed" and "ConfigError" in row["reason"] and row["command"] == task.command
    heavy = camp.RunTask(**{**task.__dict__, "duration_s": 6.0,
                            "overrides": (*task.overrides, "scenario.uncertainty.scale.mass=9.0")})
    row = camp.fly(heavy)  # nine times the mass: the rotors cannot hold it
    assert row["outcome"] == "failed" and "hit the ground" in row["reason"], row


def test_campaign_writes_rows_resumes_and_reports(tmp_path) -> None:
    p = _write(tmp_path, TINY)
    out = tmp_path / "out"
    assert camp.main([str(p), "--workers", "1", "--out", str(out), "--no-progress", "--draws", "0:2"]) == 0
    rows = camp.read_results(out / "results.csv")
    assert sorted((r["draw"], r["arm"]) for r in rows) == [(0, "ours"), (0, "paper"), (1, "ours"), (1, "paper")]
    assert all(r["outcome"] == "ok" for r in rows)
    # an interrupted write leaves a torn last line: dropped, and the run is flown again
    with open(out / "results.csv", "a") as fh:
        fh.write("2,ours,123,0.9")
    assert camp.main([str(p), "--workers", "1", "--out", str(out), "--no-progress"]) == 0
    rows2 = camp.read_results(out / "results.csv")
    assert sorted((r["draw"], r["arm"]) for r in rows2) == sorted(
        [(k, a) for k in range(3) for a in ("ours", "paper")])
    by = {(r["draw"], r["arm"]): r for r in rows2}
    for r in rows:  # the first run's rows are kept as they were, not flown again
        assert by[(r["draw"], r["arm"])]["wall_s"] == r["wall_s"]
    pd = pytest.importorskip("pandas")
    df = pd.read_csv(out / "results.csv")
    assert len(df) == 6 and set(df["outcome"]) == {"ok"} and "command" in df.columns
    assert set(QUANTITIES) - {"initial_offset_m"} <= set(df.columns)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 6 and summary["arms"]["ours"]["ok"] == 3
    assert summary["paired"]["n"] == 3 and math.isfinite(summary["paired"]["median"])
    assert len(summary["arms"]["ours"]["worst"]) == 3
    html = (out / "report.html").read_text()
    for name in ("cdf.png", "histogram.png", "paired_ratio.png", "quantities.png"):
        assert (out / name).stat().st_size > 1000 and name in html
    assert "python -m sitl.evaluate" in html


def test_results_of_another_layout_are_refused(tmp_path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    with open(out / "results.csv", "w", newline="") as fh:
        csv.writer(fh).writerow(["draw", "arm", "something"])
    assert camp.main([str(_write(tmp_path, TINY)), "--workers", "1", "--out", str(out), "--no-progress"]) == 2
