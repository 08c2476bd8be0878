"""The parameter registry: every controller, estimator, navigation, failsafe, vehicle-model and
home setting as a MAVLink REAL32 parameter.

Names
-----
Ids are a public interface; the rule that makes them from the dotted configuration keys and the
explicit names are :mod:`autopilot.param_ids`.

Values are REAL32 on the wire: booleans are 0/1, integers must be whole, a string with choices is
the index of the choice (``estimator.kind``: 0 ekf, 1 truth). Free strings are not parameters.

Each parameter has a ``safe_in_flight`` flag: settings that change the size or structure of the
controller or estimator (rates, horizons, model choice), the nominal vehicle model and home are
refused while flying (``UNSAFE_IN_FLIGHT_PATTERNS``); everything else (weights, limits, speeds,
failsafe settings) may be changed in flight.

The SIM_ group
--------------
The ``SIM_`` parameters are the plant's run-time weather and failures (``docs/failures.md``). They
are not configuration keys: the one table of them is
:data:`autopilot.plant_link.sim_settings.SIM_SETTINGS` (name, unit, range, integer or float,
meaning), from which this module builds a frozen section dataclass (:data:`SimParams`, held by
the registry as the section ``sim``; field ``wind_spd`` is ``SIM_WIND_SPD``) whose starting values
are the loaded scenario's (:func:`~autopilot.plant_link.sim_settings.scenario_values`). So they
are listed, range-checked, refused and subscribed to like every other section; the ids are the
table's names (``SIM_PARAM_IDS``), never the rule's. Every SIM_ parameter may change in flight.
The autopilot process forwards changes to the plant (:mod:`autopilot.process`).

Ownership
---------
:meth:`ParameterRegistry.set` builds a new frozen :class:`Config` with ``dataclasses.replace``
along the key path, re-validated. The registry does not know what a section means: each consumer
owns its section and subscribes to it (:meth:`ParameterRegistry.subscribe`, as PX4 modules own
their parameters). A subscriber may refuse a proposed section (``check``; e.g. the home while
armed, a navigation limit the stored mission breaks, an estimator kind the loop cannot feed) --
then nothing changes and the ground station gets the unchanged value back with a STATUSTEXT
(:mod:`autopilot.mavlink.param_protocol`) -- and applies the committed one (``apply``). So a parameter
either takes effect everywhere it matters or is refused. The subscribers of the autopilot
process are listed in :mod:`autopilot.process`.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import logging
import math
import re
import struct
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from autopilot.config_loader import ConfigError, iter_leaves
from autopilot.configuration import load_config
from autopilot.configuration.schema import Config
from autopilot.failsafe_config import FailsafeConfig
from autopilot.navigation.config import NavigationConfig
from autopilot.param_ids import PARAM_ID_MAX_LEN, SECTION_PREFIX, naming_table, param_id_for
from autopilot.sim_forwarder import SIM_PARAM_IDS, sim_field, sim_section, sim_values  # noqa: F401  (the SIM_ group)

log = logging.getLogger("autopilot.param_registry")

#: Sections the autopilot owns even if ``Config`` does not (yet) have a field for them; their
#: values then live in the registry (``ParameterRegistry.section``).
EXTRA_SECTIONS: dict[str, Any] = {"failsafe": FailsafeConfig(), "navigation": NavigationConfig()}

#: Keys (fnmatch patterns on the dotted key) refused while flying.
UNSAFE_IN_FLIGHT_PATTERNS: tuple[str, ...] = (
    "*rate_hz",
    "*horizon*",
    "*.kind",
    "*.model",
    "*.solver*",
    "vehicle.*",
    "home.*",
    "estimator.initial*",
    "estimator.init_*",
)

class ParameterError(ValueError):
    """A parameter set was refused; ``reason`` is one of ``unknown``, ``range``, ``type``,
    ``in_flight``, ``invalid`` (cross-field validation)."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One REAL32 parameter."""

    param_id: str
    key: str  # dotted config key, with [i] for a tuple element
    path: tuple[str, ...]  # attribute path from Config to the leaf
    element: int | None  # tuple index, or None for a scalar leaf
    kind: str  # "float", "int", "bool", "choice"
    unit: str
    lo: float | None
    hi: float | None
    default: float
    doc: str
    safe_in_flight: bool
    choices: tuple[str, ...] | None = None

    def describe(self) -> str:
        rng = ""
        if self.lo is not None or self.hi is not None:
            rng = f" [{'' if self.lo is None else f'{self.lo:g}'}, {'' if self.hi is None else f'{self.hi:g}'}]"
        extra = f" choices {list(self.choices)}" if self.choices else ""
        flight = "" if self.safe_in_flight else " (not in flight)"
        # a SIM_ parameter is no configuration key: it is the plant's, starting from the scenario
        where = "plant setting, starts from the scenario" if self.path[0] == "sim" else self.key
        return f"{self.param_id} = {self.default:g} {self.unit}{rng}{extra}{flight}: {self.doc} ({where})"


def _is_unsafe(key: str) -> bool:
    base = re.sub(r"\[\d+\]$", "", key)
    return any(fnmatch.fnmatchcase(base, pat) for pat in UNSAFE_IN_FLIGHT_PATTERNS)


def to_real32(value: float) -> float:
    """Round a float to what survives a MAVLink REAL32 round trip."""
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def _leaf_specs(section_name: str, section: Any) -> Iterator[ParamSpec]:
    for key, value, f in iter_leaves(section, section_name):
        if "[" in key:  # arrays of tables (lists of sections) are not parameters
            continue
        meta = f.metadata
        path = tuple(key.split("."))
        doc = meta.get("doc", "")
        unit = meta.get("unit", "")
        lo, hi = meta.get("lo"), meta.get("hi")
        safe = bool(meta.get("safe_in_flight", not _is_unsafe(key)))
        if isinstance(value, bool):
            yield ParamSpec(param_id_for(key), key, path, None, "bool", "", 0.0, 1.0, float(value), doc, safe)
        elif isinstance(value, str):
            choices = meta.get("choices")
            if not choices:
                continue
            yield ParamSpec(param_id_for(key), key, path, None, "choice", "", 0.0, float(len(choices) - 1),
                            float(choices.index(value)), doc + " (" + ", ".join(f"{i} {c}" for i, c in enumerate(choices)) + ")",
                            False if meta.get("safe_in_flight") is None else safe, tuple(choices))
        elif isinstance(value, tuple):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                continue
            kind = "int" if value and all(isinstance(v, int) for v in value) else "float"
            for i, v in enumerate(value):
                k = f"{key}[{i}]"
                yield ParamSpec(param_id_for(k), k, path, i, kind, unit, lo, hi, float(v), doc, safe)
        elif isinstance(value, int):
            yield ParamSpec(param_id_for(key), key, path, None, "int", unit, lo, hi, float(value), doc, safe)
        elif isinstance(value, float):
            yield ParamSpec(param_id_for(key), key, path, None, "float", unit, lo, hi, float(value), doc, safe)


def build_specs(config: Config, extras: dict[str, Any] | None = None) -> list[ParamSpec]:
    """Every parameter of ``config`` (plus extra sections), sorted by id; raises on a collision."""
    extras = EXTRA_SECTIONS if extras is None else extras
    specs: list[ParamSpec] = []
    for name in SECTION_PREFIX:
        section = getattr(config, name, None)
        if section is None:
            section = extras.get(name)
        if section is None:
            continue
        specs.extend(_leaf_specs(name, section))
    seen: dict[str, str] = {}
    for s in specs:
        if len(s.param_id) > PARAM_ID_MAX_LEN:
            raise ValueError(f"parameter id {s.param_id!r} of {s.key} is longer than 16 characters")
        if s.param_id in seen:
            raise ValueError(
                f"parameter id collision: {s.param_id!r} for {seen[s.param_id]} and {s.key}; "
                "add an entry to PARAM_ID_OVERRIDES"
            )
        seen[s.param_id] = s.key
    specs.sort(key=lambda s: s.param_id)
    return specs


def _replace_path(obj: Any, path: tuple[str, ...], value: Any) -> Any:
    """dataclasses.replace along ``path``, re-running each touched section's ``validate``."""
    head = path[0]
    if len(path) == 1:
        new = dataclasses.replace(obj, **{head: value})
    else:
        new = dataclasses.replace(obj, **{head: _replace_path(getattr(obj, head), path[1:], value)})
    validate = getattr(new, "validate", None)
    if validate is not None:
        validate()
    return new


@dataclass(frozen=True, slots=True)
class _Subscriber:
    apply: Callable[[Any], None]
    check: Callable[[Any], str | None] | None
    owner: str


class ParameterRegistry:
    """Current parameter values over a frozen Config.

    ``config`` is the current Config; sections in ``EXTRA_SECTIONS`` that the Config has no field
    for, and the ``sim`` section (the SIM_ group, starting from ``config``'s scenario), are held
    here and read with :meth:`section`. ``version`` increments on every successful
    set, so consumers can cheaply notice a change.
    """

    def __init__(self, config: Config, extras: dict[str, Any] | None = None) -> None:
        self._config = config
        self._extras = {k: v for k, v in (EXTRA_SECTIONS if extras is None else extras).items()
                        if getattr(config, k, None) is None}
        # the SIM_ group is no configuration key: it starts from the scenario (module docstring)
        self._extras.setdefault("sim", sim_section(config))
        self._specs = build_specs(config, self._extras)
        self._by_id = {s.param_id: s for s in self._specs}
        self._index = {s.param_id: i for i, s in enumerate(self._specs)}
        self.version = 0
        self._section_versions: dict[str, int] = {}
        self._subscribers: dict[str, list[_Subscriber]] = {}

    # ---- reading ------------------------------------------------------------------------
    @property
    def config(self) -> Config:
        return self._config

    def section(self, name: str) -> Any:
        """A top-level section by name, from the Config or from the registry's extras."""
        value = getattr(self._config, name, None)
        return value if value is not None else self._extras[name]

    @property
    def specs(self) -> list[ParamSpec]:
        return list(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, param_id: str) -> bool:
        return param_id in self._by_id

    def spec(self, param_id: str) -> ParamSpec:
        try:
            return self._by_id[param_id]
        except KeyError:
            raise ParameterError(f"unknown parameter {param_id!r}", "unknown") from None

    def index_of(self, param_id: str) -> int:
        return self._index[self.spec(param_id).param_id]

    def by_index(self, index: int) -> ParamSpec:
        if not 0 <= index < len(self._specs):
            raise ParameterError(f"parameter index {index} out of range 0..{len(self._specs) - 1}", "unknown")
        return self._specs[index]

    def _root(self, spec: ParamSpec) -> Any:
        return self.section(spec.path[0])

    def _raw(self, spec: ParamSpec) -> Any:
        obj = self._root(spec)
        for part in spec.path[1:]:
            obj = getattr(obj, part)
        return obj

    def get(self, param_id: str) -> float:
        """Current value as a float (what goes on the wire, before REAL32 rounding)."""
        spec = self.spec(param_id)
        raw = self._raw(spec)
        if spec.element is not None:
            raw = raw[spec.element]
        if spec.kind == "choice":
            return float(spec.choices.index(raw))  # type: ignore[union-attr]
        return float(raw)

    def items(self) -> Iterator[tuple[ParamSpec, float]]:
        for s in self._specs:
            yield s, self.get(s.param_id)

    # ---- writing ------------------------------------------------------------------------
    def check(self, param_id: str, value: float, *, flying: bool = False) -> Any:
        """Validate a new value; return the typed leaf value (raises ParameterError)."""
        spec = self.spec(param_id)
        if not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            raise ParameterError(f"{param_id}: value {value!r} is not a finite number", "type")
        value = float(value)
        if flying and not spec.safe_in_flight:
            raise ParameterError(f"{param_id} cannot be changed while flying", "in_flight")
        # REAL32 tolerance on the range: a value typed as 0.1 arrives as 0.100000001.
        tol = 1e-6 * max(1.0, abs(value))
        if (spec.lo is not None and value < spec.lo - tol) or (spec.hi is not None and value > spec.hi + tol):
            lo = "-inf" if spec.lo is None else f"{spec.lo:g}"
            hi = "inf" if spec.hi is None else f"{spec.hi:g}"
            raise ParameterError(f"{param_id}={value:g} out of range [{lo}, {hi}]", "range")
        if spec.lo is not None:
            value = max(value, spec.lo)
        if spec.hi is not None:
            value = min(value, spec.hi)
        if spec.kind == "bool":
            if value not in (0.0, 1.0):
                raise ParameterError(f"{param_id}: boolean parameter must be 0 or 1, got {value:g}", "type")
            return bool(value)
        if spec.kind in ("int", "choice"):
            if abs(value - round(value)) > 1e-6:
                raise ParameterError(f"{param_id}: integer parameter, got {value:g}", "type")
            if spec.kind == "choice":
                return spec.choices[int(round(value))]  # type: ignore[index]
            return int(round(value))
        # Keep the configured (float64) value when the wire value is its REAL32 image.
        current = self._raw(spec)
        if spec.element is not None:
            current = current[spec.element]
        if to_real32(current) == to_real32(value):
            return float(current)
        return value

    def subscribe(self, section: str, apply: Callable[[Any], None], *,
                  check: Callable[[Any], str | None] | None = None, owner: str = "") -> None:
        """Register a consumer of one top-level section (PX4-style: the module owns its settings).

        On every :meth:`set` that changes ``section``, first every subscriber's ``check(new)``
        runs (before anything is committed): a returned string refuses the set (ParameterError
        reason ``refused``, the text says why, e.g. "armed"). Then the new value is committed and
        every ``apply(new)`` runs, in subscription order, with the new section object. ``apply``
        must not fail; if one raises, the old value is restored, the subscribers already applied
        are given the old section again, and the set is refused (reason ``failed``).

        Args:
            section: top-level section name (``SECTION_PREFIX`` key).
            apply: takes the new (frozen) section.
            check: takes the proposed section; returns None to accept or a refusal text.
            owner: a name for log messages.
        """
        if section not in SECTION_PREFIX:
            raise ValueError(f"unknown parameter section {section!r}")
        self._subscribers.setdefault(section, []).append(_Subscriber(apply, check, owner or getattr(apply, "__qualname__", "?")))

    def section_version(self, name: str) -> int:
        """How many committed changes section ``name`` has had (for consumers that poll)."""
        return self._section_versions.get(name, 0)

    def set(self, param_id: str, value: float, *, flying: bool = False) -> Config:
        """Set one parameter; returns the new Config (also kept as :attr:`config`).

        A value equal to the one in force is accepted without notifying anyone (ground stations
        re-send values they read). Otherwise the section's subscribers check and then apply the
        change (:meth:`subscribe`).

        Raises:
            ParameterError: unknown id, out of range, wrong type, unsafe while flying, the new
                configuration fails cross-field validation (reason ``invalid``), a subscriber
                refused it (``refused``) or failed to apply it (``failed``).
        """
        spec = self.spec(param_id)
        leaf = self.check(param_id, value, flying=flying)
        if spec.element is not None:
            old = list(self._raw(spec))
            old[spec.element] = leaf
            leaf = tuple(old)
        root_name = spec.path[0]
        old_config, old_extras = self._config, self._extras
        old_section = self.section(root_name)
        try:
            if root_name in self._extras:
                new_section = _replace_path(self._extras[root_name], spec.path[1:], leaf) if len(spec.path) > 1 else leaf
                new_config, new_extras = old_config, {**old_extras, root_name: new_section}
            else:
                new_config, new_extras = _replace_path(old_config, spec.path, leaf), old_extras
                new_section = getattr(new_config, root_name)
        except (ConfigError, ValueError) as exc:
            raise ParameterError(f"{param_id}: {exc}", "invalid") from None
        if new_section == old_section:
            return self._config
        subscribers = self._subscribers.get(root_name, [])
        for sub in subscribers:
            if sub.check is None:
                continue
            try:
                refusal = sub.check(new_section)
            except Exception as exc:  # a consumer's check must not break the protocol
                log.exception("parameter check of %s failed", sub.owner)
                refusal = f"check failed ({type(exc).__name__}: {exc})"
            if refusal:
                raise ParameterError(f"{param_id} refused: {refusal}", "refused")
        self._commit(root_name, new_config, new_extras)
        applied: list[_Subscriber] = []
        for sub in subscribers:
            applied.append(sub)
            try:
                sub.apply(new_section)
            except Exception as exc:
                log.exception("parameter %s: %s could not apply it; restoring the old value", param_id, sub.owner)
                self._commit(root_name, old_config, old_extras)
                for done in applied:
                    try:
                        done.apply(old_section)
                    except Exception:  # pragma: no cover - nothing better to do than log
                        log.exception("parameter %s: %s could not restore the old value", param_id, done.owner)
                raise ParameterError(f"{param_id}: could not be applied ({type(exc).__name__}: {exc})",
                                     "failed") from None
        return self._config

    def restore(self, section: str, value: Any) -> None:
        """Put ``section`` back to ``value`` without checks: a consumer could not apply a change
        it had deferred (e.g. a controller change made in flight, built at disarm). Every
        subscriber's ``apply`` is called with it; failures are logged."""
        if section in self._extras:
            self._commit(section, self._config, {**self._extras, section: value})
        else:
            self._commit(section, dataclasses.replace(self._config, **{section: value}), self._extras)
        for sub in self._subscribers.get(section, []):
            try:
                sub.apply(value)
            except Exception:
                log.exception("parameter section %s: %s could not apply the restored value", section, sub.owner)

    def _commit(self, section: str, config: Config, extras: dict[str, Any]) -> None:
        self._config, self._extras = config, extras
        self.version += 1
        self._section_versions[section] = self._section_versions.get(section, 0) + 1

    def describe(self) -> str:
        """A human-readable table of every parameter (``python -m autopilot.param_registry``)."""
        return "\n".join(s.describe() for s in self._specs)


def main(argv: list[str] | None = None) -> None:  # pragma: no cover - documentation helper
    """Print the parameter table: ``python -m autopilot.param_registry [--names]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m autopilot.param_registry", description=main.__doc__)
    p.add_argument("--names", action="store_true", help="how each id is formed (rule or explicit name)")
    args = p.parse_args(argv)
    registry = ParameterRegistry(load_config())
    print(naming_table(registry.specs) if args.names else registry.describe())


if __name__ == "__main__":  # pragma: no cover
    main()
