"""Project configuration: TOML files in ``config/`` loaded into frozen, validated dataclasses.

Typical use::

    cfg = load_config(scenario="paper-nominal", overrides=["controller.disturbance_compensation=false"])
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autopilot.config_loader import (
    ConfigError,
    apply_overrides,
    build_section,
    merge_into,
    read_toml,
)
from autopilot.configuration.schema import Config

DEFAULT_CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
BASE_FILES = ("vehicle.toml", "sensors.toml", "controller.toml", "estimator.toml", "link.toml", "home.toml", "navigation.toml", "failsafe.toml", "mavlink.toml")


def available_scenarios(config_dir: Path | None = None) -> list[str]:
    """Names of the scenario files in ``<config_dir>/scenarios``."""
    config_dir = Path(config_dir or DEFAULT_CONFIG_DIR)
    return sorted(p.stem for p in (config_dir / "scenarios").glob("*.toml"))


def load_config(
    scenario: str | None = None,
    overrides: list[str] | None = None,
    config_dir: Path | str | None = None,
) -> Config:
    """Load the base files, then the scenario file, then ``--set`` overrides, and validate.

    Raises:
        ConfigError: naming the file (or ``--set``), the dotted key and the allowed range.
    """
    config_dir = Path(config_dir or DEFAULT_CONFIG_DIR)
    if not config_dir.is_dir():
        raise ConfigError(f"{config_dir}: configuration directory not found")
    raw: dict = {}
    sources: dict[str, str] = {}
    for name in BASE_FILES:
        path = config_dir / name
        if path.exists():
            merge_into(raw, read_toml(path), str(path), sources)
    if scenario:
        path = config_dir / "scenarios" / f"{scenario}.toml"
        if not path.exists():
            raise ConfigError(
                f"{path}: unknown scenario {scenario!r}; available: {available_scenarios(config_dir)}"
            )
        merge_into(raw, read_toml(path), str(path), sources)
        raw.setdefault("scenario", {})["name"] = scenario
        sources["scenario.name"] = str(path)
    apply_overrides(raw, list(overrides or []), sources)
    return build_section(Config, raw, "", sources, default_source=str(config_dir))


def add_config_arguments(parser: argparse.ArgumentParser, scenario_default: str | None = None) -> None:
    """Add the ``--config DIR``, ``--set KEY=VALUE`` and ``--scenario NAME`` options shared by every tool."""
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG_DIR,
                        help="configuration directory (default: the project's config/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one configuration value (repeatable), e.g. controller.disturbance_compensation=false")
    parser.add_argument("--scenario", default=scenario_default,
                        help="scenario name from config/scenarios/ (e.g. paper-nominal, ground-start)")


def config_from_args(args: argparse.Namespace) -> Config:
    """Build the Config from parsed :func:`add_config_arguments` options."""
    return load_config(scenario=args.scenario, overrides=args.overrides, config_dir=args.config)


__all__ = [
    "Config",
    "ConfigError",
    "DEFAULT_CONFIG_DIR",
    "add_config_arguments",
    "available_scenarios",
    "config_from_args",
    "load_config",
]
