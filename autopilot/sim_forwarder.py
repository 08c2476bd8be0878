"""The vehicle's SIM_ parameters: the plant's run-time settings (weather, motors, mass, sensor
failures), exposed as a parameter group and forwarded to the plant.

The group is built from the plant link's one table (:mod:`autopilot.plant_link.sim_settings`):
names, types, units, ranges and docs; the registry holds the scenario's starting values
(:func:`sim_section`). :class:`SimForwarder` owns the registry's ``sim`` section: it validates a
change, sends it to the plant (message SIM) and re-sends the state settings to a restarted plant.
See ``docs/failures.md``.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable, Protocol

from autopilot.configuration import Config
from autopilot.config_loader import param
from autopilot.plant_link import sim_settings
from autopilot.plant_link.sim_settings import SIM_SETTINGS, scenario_values

log = logging.getLogger("autopilot")


def sim_field(name: str) -> str:
    """The field of :data:`SimParams` that holds SIM setting ``name`` (``SIM_WIND_SPD`` ->
    ``wind_spd``)."""
    return name[len("SIM_"):].lower() if name.startswith("SIM_") else name.lower()


#: The frozen ``sim`` section: one field per SIM setting, typed (int for the integer ones),
#: ranged and documented from the table. Field defaults are the table's; a registry holds the
#: scenario's values (:func:`sim_section`).
SimParams = dataclasses.make_dataclass(
    "SimParams",
    [(sim_field(s.name), int if s.integer else float,
      param(int(s.default) if s.integer else float(s.default), unit="" if s.unit == "-" else s.unit,
            lo=int(s.lo) if s.integer else s.lo, hi=int(s.hi) if s.integer else s.hi, doc=s.doc))
     for s in SIM_SETTINGS],
    frozen=True,
)
SimParams.__doc__ = ("The plant's SIM_ settings (autopilot.plant_link.sim_settings): weather and failures "
                     "changed at run time, forwarded to the plant.")

#: dotted key -> parameter id of the SIM group: the table's names, as given.
SIM_PARAM_IDS: dict[str, str] = {f"sim.{sim_field(s.name)}": s.name for s in SIM_SETTINGS}


def sim_section(config: Config) -> Any:
    """The ``sim`` section with the starting values of ``config``'s scenario."""
    values = scenario_values(config)
    return SimParams(**{sim_field(s.name): int(round(values[s.name])) if s.integer else float(values[s.name])
                        for s in SIM_SETTINGS})


def sim_values(section: Any) -> dict[str, float]:
    """Every SIM setting of a ``sim`` section as ``{name: value}`` (floats)."""
    return {s.name: float(getattr(section, sim_field(s.name))) for s in SIM_SETTINGS}


#: SIM settings whose every set is an event, forwarded even when the value is the one in force
#: (``SIM_GUST_SPD``: each set > 0 starts a gust, docs/failures.md).
SIM_EVENT_SETTINGS = frozenset({"SIM_GUST_SPD"})


class SectionRegistry(Protocol):
    """What :class:`SimForwarder` needs of the parameter registry (``autopilot.param_registry``
    imports this module, so the registry is described here, not imported)."""

    @property
    def config(self) -> Config: ...

    def section(self, name: str) -> Any: ...

    def subscribe(self, section: str, apply: Callable[[Any], None], *,
                  check: Callable[[Any], str | None] | None = None, owner: str = "") -> None: ...


class SimForwarder:
    """Owner of the registry's ``sim`` section (the SIM_ parameters): the plant's settings.

    ``check`` refuses a value the table refuses (:func:`autopilot.plant_link.sim_settings.validate`);
    ``apply`` sends every changed value to the plant (``send_sim`` of the plant link, message SIM)
    while one is connected; :meth:`plant_connected` (the first frame of every plant epoch) sends
    every value that differs from the scenario's, which is where a restarted plant starts from,
    so values set before the plant came up, or before it restarted, reach it. Send errors are
    logged and counted (``send_errors``), never raised: the parameter stays set and is re-sent
    to the next plant epoch.
    """

    def __init__(self, registry: SectionRegistry) -> None:
        self.scenario: dict[str, float] = sim_values(sim_section(registry.config))
        self.values: dict[str, float] = sim_values(registry.section("sim"))
        self.link: Any = None  # the plant link, from the first sensor frame on
        self.sent: list[tuple[str, float]] = []  # the last sends (name, value), newest last
        self.send_errors = 0
        registry.subscribe("sim", self.apply, check=self.check, owner="plant (SIM)")

    def check(self, new: Any) -> str | None:
        """Refusal text for a proposed ``sim`` section (None: accepted)."""
        for name, value in sim_values(new).items():
            if value != self.values.get(name):
                why = sim_settings.validate(name, value)
                if why:
                    return why
        return None

    def apply(self, new: Any) -> None:
        """The committed ``sim`` section: send what changed."""
        values = sim_values(new)
        changed = [(n, v) for n, v in values.items() if v != self.values.get(n)]
        self.values = values
        for name, value in changed:
            self._send(name, value)

    def set_again(self, spec: Any, value: float) -> None:
        """A PARAM_SET of the value in force: an event setting is forwarded anyway."""
        if spec.param_id in SIM_EVENT_SETTINGS and value > 0.0:
            self._send(spec.param_id, value)

    def plant_connected(self, link: Any) -> None:
        """The first frame of a plant epoch: send every value that differs from the scenario's
        (state settings only: an event setting is not repeated to a new plant session, where it
        would start a gust nobody asked for)."""
        self.link = link
        for name, value in self.values.items():
            if value != self.scenario[name] and name not in SIM_EVENT_SETTINGS:
                self._send(name, value)

    def _send(self, name: str, value: float) -> None:
        if self.link is None:
            return  # no plant yet: plant_connected sends it
        try:
            self.link.send_sim(name, float(value))
        except Exception:  # a link problem must not undo the parameter or break the loop
            self.send_errors += 1
            log.exception("SIM %s=%g could not be sent to the plant", name, value)
            return
        log.info("SIM %s=%g sent to the plant", name, value)
        self.sent.append((name, float(value)))
        del self.sent[:-64]
