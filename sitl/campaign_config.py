"""Monte Carlo campaign files and their seeded draws (pure: no I/O beyond reading the file).

A campaign file (``config/campaigns/NAME.toml``) names a base scenario, the number of draws, the
estimator, the duration, the arms (controller settings flown on every draw) and a distribution
for every drawn quantity. Validated like the rest of the configuration: an unknown key, a wrong
type or an out-of-range value stops the tool with an error naming the file (or ``--set``) and the
key.

A draw is a list of ``--set`` overrides plus a plant seed, so every run is reproduced alone by
``python -m sitl.evaluate --scenario S --estimator E --duration T --seed SEED --set ...``
(:func:`reproduce_command`). Draw ``k`` depends only on the campaign seed and ``k``
(``numpy.random.SeedSequence([seed, k])``): not on the number of workers, their order or the
backend.

Drawn quantities (world ENU; directions are the direction the air moves *towards*, degrees
counter-clockwise from east):

- vehicle parameter scales of the plant (the controller keeps the nominal values): ``mass``,
  ``thrust_coeff`` (b), ``drag_coeff`` (d), ``ixx``, ``iyy``, ``izz``, ``rotor_inertia`` (J);
- weather: ``wind_speed_m_s``, ``wind_direction_deg``, ``turbulence_sigma_m_s`` (Dryden, all
  axes), one 1-cosine gust (``gust_peak_m_s``, ``gust_direction_deg``, ``gust_start_s``,
  ``gust_duration_s``), ``drag_linear_n_s_m`` (all axes);
- start: ``initial_offset_m`` (added to x, y and z of the scenario's start, each drawn apart),
  ``initial_yaw_offset_rad``;
- the sensor-noise seed (the plant's ``--seed``), drawn from the same stream.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.configuration import DEFAULT_CONFIG_DIR, ConfigError, load_config
from autopilot.config_loader import apply_overrides, build_section, param, read_toml, section_list

CAMPAIGN_DIR_NAME = "campaigns"


@dataclass(frozen=True)
class Distribution:
    """One drawn quantity: ``uniform`` in [lo, hi], ``normal`` (mean, std) clipped to [lo, hi],
    ``fixed`` at ``value``, or ``corner``: lo or hi by one bit of the draw index (the j-th
    ``corner`` quantity of the file takes bit j, so draws 0 .. 2^n - 1 of n corner quantities
    visit every corner of their box once; later draws repeat them in the same order)."""

    kind: str = param("uniform", choices=("uniform", "normal", "fixed", "corner"), doc="distribution")
    lo: float = param(0.0, lo=-1e6, hi=1e6, doc="lower bound (uniform; clip of normal)")
    hi: float = param(0.0, lo=-1e6, hi=1e6, doc="upper bound (uniform; clip of normal)")
    mean: float = param(0.0, lo=-1e6, hi=1e6, doc="normal: mean")
    std: float = param(0.0, lo=0.0, hi=1e6, doc="normal: standard deviation")
    value: float = param(0.0, lo=-1e6, hi=1e6, doc="fixed: the value")

    def validate(self) -> None:
        if self.kind in ("uniform", "normal", "corner") and self.lo > self.hi:
            raise ConfigError(f"lo = {self.lo} > hi = {self.hi}")

    def draw(self, rng: np.random.Generator, corner_high: bool = False) -> float:
        """One value; always consumes exactly one number from ``rng`` (so adding a ``fixed``
        or ``corner`` quantity does not shift the others' streams). ``corner_high``: the draw
        index's bit for this quantity (``corner`` only)."""
        u = float(rng.random())
        if self.kind == "fixed":
            return float(self.value)
        if self.kind == "corner":
            return float(self.hi if corner_high else self.lo)
        if self.kind == "uniform":
            return self.lo + (self.hi - self.lo) * u
        # inverse-CDF normal from the same uniform (one number per quantity)
        from scipy.special import ndtri

        x = self.mean + self.std * float(ndtri(min(max(u, 1e-12), 1.0 - 1e-12)))
        return min(max(x, self.lo), self.hi)


def _u(lo: float, hi: float) -> Distribution:
    return Distribution("uniform", lo, hi)


@dataclass(frozen=True)
class DrawConfig:
    """The distribution of every drawn quantity (defaults: the ``envelope`` campaign's)."""

    mass: Distribution = _u(0.6, 1.4)
    thrust_coeff: Distribution = _u(0.6, 1.4)
    drag_coeff: Distribution = _u(0.6, 1.4)
    ixx: Distribution = _u(0.6, 1.4)
    iyy: Distribution = _u(0.6, 1.4)
    izz: Distribution = _u(0.6, 1.4)
    rotor_inertia: Distribution = _u(0.6, 1.4)
    wind_speed_m_s: Distribution = _u(0.0, 2.0)
    wind_direction_deg: Distribution = _u(0.0, 360.0)
    turbulence_sigma_m_s: Distribution = _u(0.0, 0.5)
    gust_peak_m_s: Distribution = _u(0.0, 3.0)
    gust_direction_deg: Distribution = _u(0.0, 360.0)
    gust_start_s: Distribution = _u(10.0, 50.0)
    gust_duration_s: Distribution = _u(1.0, 4.0)
    drag_linear_n_s_m: Distribution = _u(0.0, 0.3)
    initial_offset_m: Distribution = _u(-0.1, 0.1)
    initial_yaw_offset_rad: Distribution = _u(-0.2, 0.2)


#: Quantities in drawing order (the order of the random stream: never reorder, only append).
QUANTITIES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(DrawConfig))
SCALE_QUANTITIES = ("mass", "thrust_coeff", "drag_coeff", "ixx", "iyy", "izz", "rotor_inertia")


@dataclass(frozen=True)
class ArmConfig:
    """One controller setting flown on every draw; its overrides are ``set`` (``--set`` strings)."""

    name: str = param("", doc="arm name (letters, digits, - and _)")

    def validate(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ConfigError(f"arm name {self.name!r}: use letters, digits, - and _")


@dataclass(frozen=True)
class CampaignConfig:
    description: str = param("", doc="what the campaign measures")
    scenario: str = param("paper-nominal", doc="base scenario (config/scenarios/)")
    draws: int = param(200, lo=1, hi=1_000_000, doc="number of seeded draws")
    seed: int = param(1, lo=0, hi=2**31 - 1, doc="campaign seed: draw k comes from (seed, k) only")
    estimator: str = param("ekf", choices=("ekf", "truth"), doc="state source of every run")
    duration_s: float = param(60.0, unit="s", lo=1.0, hi=3600.0, doc="simulated length of a run (the helix)")
    floor_z_m: float = param(-1.0, unit="m", lo=-1e4, hi=0.0, doc="below this height the run hit the ground (failed)")
    tumble_tilt_deg: float = param(90.0, unit="deg", lo=10.0, hi=180.0, doc="a tilt beyond this is a tumble (failed)")
    arms: tuple[ArmConfig, ...] = section_list(ArmConfig, doc="controller settings flown on every draw")
    draw: DrawConfig = DrawConfig()


@dataclass(frozen=True)
class CampaignFile:
    campaign: CampaignConfig = CampaignConfig()


@dataclass(frozen=True)
class Arm:
    name: str
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class Campaign:
    """A validated campaign: its config, the arms with their overrides, the file it came from."""

    name: str
    config: CampaignConfig
    arms: tuple[Arm, ...]
    base_overrides: tuple[str, ...]
    source: str
    config_dir: Path


def _string_list(value: Any, key: str, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: key '{key}' must be an array of 'section.key=VALUE' strings")
    return tuple(value)


def load_campaign(name_or_path: str, overrides: list[str] | None = None,
                  config_dir: Path | str | None = None) -> Campaign:
    """Read and validate a campaign (a name in ``config/campaigns/`` or a path), apply
    ``--set campaign.KEY=VALUE`` overrides, and check that the base scenario and every arm's
    overrides build a valid flight configuration."""
    config_dir = Path(config_dir or DEFAULT_CONFIG_DIR)
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = config_dir / CAMPAIGN_DIR_NAME / f"{name_or_path}.toml"
    if not path.exists():
        avail = sorted(p.stem for p in (config_dir / CAMPAIGN_DIR_NAME).glob("*.toml"))
        raise ConfigError(f"{path}: unknown campaign {name_or_path!r}; available: {avail}")
    raw = read_toml(path)
    where = str(path)
    camp = raw.get("campaign", {})
    if not isinstance(camp, dict):
        raise ConfigError(f"{where}: 'campaign' must be a table")
    base = _string_list(camp.pop("set", []), "campaign.set", where)
    arm_sets = []
    for i, arm in enumerate(camp.get("arms", []) or []):
        if isinstance(arm, dict):
            arm_sets.append(_string_list(arm.pop("set", []), f"campaign.arms[{i}].set", where))
    # A nested section is built from its own class defaults: give every quantity the campaign
    # defaults (DrawConfig's) for the keys the file leaves out.
    draw_raw = camp.setdefault("draw", {})
    if isinstance(draw_raw, dict):
        for q in QUANTITIES:
            given = draw_raw.setdefault(q, {})
            if isinstance(given, dict):
                for k, v in dataclasses.asdict(getattr(DrawConfig(), q)).items():
                    given.setdefault(k, v)
    sources: dict[str, str] = {}
    apply_overrides(raw, list(overrides or []), sources)
    cfg = build_section(CampaignFile, raw, "", sources, default_source=where).campaign
    if not cfg.arms:
        arms = (Arm("default", ()),)
    else:
        names = [a.name for a in cfg.arms]
        if len(set(names)) != len(names):
            raise ConfigError(f"{where}: key 'campaign.arms': arm names must be unique, got {names}")
        arms = tuple(Arm(a.name, s) for a, s in zip(cfg.arms, arm_sets + [()] * len(cfg.arms)))
    for arm in arms:  # every arm must give a valid flight configuration (errors name the --set)
        try:
            load_config(cfg.scenario, [*base, *arm.overrides], config_dir)
        except ConfigError as exc:
            raise ConfigError(f"{where}: campaign arm {arm.name!r}: {exc}") from None
    return Campaign(path.stem, cfg, arms, base, where, config_dir)


# ---- draws ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Draw:
    """Draw ``index``: the drawn values by quantity, the plant seed and the ``--set`` overrides."""

    index: int
    values: dict[str, float]
    plant_seed: int
    overrides: tuple[str, ...]


def _vec(v: tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def make_draw(campaign: Campaign, index: int, scenario_config: Any) -> Draw:
    """Draw ``index`` of ``campaign`` (``scenario_config``: the base scenario's Config, for the
    start state the offsets are added to)."""
    cfg = campaign.config
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), int(index)]))
    values: dict[str, float] = {}
    offsets = []
    corner_bit = 0  # the next corner quantity's bit of the draw index
    for q in QUANTITIES:
        dist: Distribution = getattr(cfg.draw, q)
        if q == "initial_offset_m":
            offsets = []
            for _ in range(3):
                offsets.append(dist.draw(rng, bool((int(index) >> corner_bit) & 1)))
                corner_bit += dist.kind == "corner"
            values["initial_offset_x_m"], values["initial_offset_y_m"], values["initial_offset_z_m"] = offsets
        else:
            values[q] = dist.draw(rng, bool((int(index) >> corner_bit) & 1))
            corner_bit += dist.kind == "corner"
    plant_seed = int(rng.integers(0, 2**31 - 1))
    ini = scenario_config.scenario.initial
    wind_dir = math.radians(values["wind_direction_deg"])
    gust_dir = math.radians(values["gust_direction_deg"])
    speed = values["wind_speed_m_s"]
    sig = values["turbulence_sigma_m_s"]
    drag = values["drag_linear_n_s_m"]
    pos = [p + o for p, o in zip(ini.position_m, offsets)]
    euler = [ini.euler_rad[0], ini.euler_rad[1], _wrap_pi(ini.euler_rad[2] + values["initial_yaw_offset_rad"])]
    sets = ["scenario.uncertainty.mode=\"scale\""]
    sets += [f"scenario.uncertainty.scale.{q}={values[q]!r}" for q in SCALE_QUANTITIES]
    sets += [
        f"scenario.wind.mean_m_s={_vec((speed * math.cos(wind_dir), speed * math.sin(wind_dir), 0.0))}",
        f"scenario.wind.turbulence.sigma_m_s={_vec((sig, sig, sig))}",
        "scenario.wind.gusts=[{start_s = %r, duration_s = %r, peak_m_s = %r, direction = %s}]" % (
            values["gust_start_s"], values["gust_duration_s"], values["gust_peak_m_s"],
            _vec((math.cos(gust_dir), math.sin(gust_dir), 0.0))),
        f"scenario.wind.drag.linear_n_s_m={_vec((drag, drag, drag))}",
        f"scenario.initial.position_m={_vec(pos)}",
        f"scenario.initial.euler_rad={_vec(euler)}",
    ]
    return Draw(int(index), values, plant_seed, tuple(sets))


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def run_overrides(campaign: Campaign, draw: Draw, arm: Arm) -> list[str]:
    """Every ``--set`` of one run, in the order they apply: the campaign's, the draw's, the arm's."""
    return [*campaign.base_overrides, *draw.overrides, *arm.overrides]


def reproduce_command(campaign: Campaign, draw: Draw, arm: Arm) -> str:
    """The shell command that flies this run alone with ``sitl.evaluate`` (same figures)."""
    cfg = campaign.config
    argv = ["python", "-m", "sitl.evaluate", "--scenario", cfg.scenario, "--estimator", cfg.estimator,
            "--duration", repr(float(cfg.duration_s)), "--seed", str(draw.plant_seed)]
    if Path(campaign.config_dir).resolve() != Path(DEFAULT_CONFIG_DIR).resolve():
        argv += ["--config", str(campaign.config_dir)]
    for s in run_overrides(campaign, draw, arm):
        argv += ["--set", s]
    return " ".join(shlex.quote(a) for a in argv) + " --json"
