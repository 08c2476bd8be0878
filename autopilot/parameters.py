"""The parameter registry: every controller, estimator, navigation and failsafe setting as a
MAVLink REAL32 parameter.

Ids (at most 16 characters, MAVLink's limit) are generated from the dotted configuration keys by
one rule, checked for collisions at import time of the registry, with an explicit override table
for keys whose generated id would be ambiguous or too long:

1. The first segment becomes a prefix: ``controller`` -> ``MPC``, ``estimator`` -> ``EKF``,
   ``navigation`` -> ``NAV``, ``failsafe`` -> ``FS``, ``vehicle`` -> ``VEH``, ``home`` ->
   ``HOME``.
2. Each inner section segment is shortened to its first three letters (``outer`` -> ``OUT``),
   or to ``SECTION_ABBREV`` where listed.
3. The leaf name loses its trailing unit words (``rate_hz`` -> ``rate``, ``mass_kg`` -> ``mass``,
   ``gyro_bias_walk_rad_s_sqrt_s`` -> ``gyro_bias_walk``); its words are written in full joined by
   ``_`` if that fits, else each word cut to 4, then 3, then 2 letters (still joined by ``_``),
   then the same cuts run together, then the initials (``accel_bias_walk`` -> ``ACC_BIA_WAL``),
   whichever first fits in 16 characters with the prefix.
4. A tuple element gets its index appended (``_0``, ``_1``, ...; joined without ``_`` when that is
   needed to fit).
5. ``PARAM_ID_OVERRIDES`` (dotted key -> id) wins over the rule.

Values are REAL32 on the wire: booleans are 0/1, integers must be whole, a string with choices is
the index of the choice (``estimator.kind``: 0 ekf, 1 truth). Free strings are not parameters.

Each parameter has a ``safe_in_flight`` flag: settings that change the size or structure of the
controller or estimator (rates, horizons, model choice), the nominal vehicle model and home are
refused while flying (``UNSAFE_IN_FLIGHT_PATTERNS``); everything else (weights, limits, speeds,
failsafe settings) may be changed in flight.

:meth:`ParameterRegistry.set` returns a new frozen :class:`Config` built with
``dataclasses.replace`` along the key path and re-validated, so consumers re-read their section.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import re
import struct
from dataclasses import dataclass
from typing import Any, Iterator

from autopilot.configuration.loader import ConfigError, iter_leaves
from autopilot.configuration.schema import Config
from autopilot.failsafe_config import FailsafeConfig
from autopilot.navigation.config import NavigationConfig

PARAM_ID_MAX_LEN = 16

#: Config sections exposed as parameters, with their id prefix.
SECTION_PREFIX: dict[str, str] = {
    "controller": "MPC",
    "estimator": "EKF",
    "navigation": "NAV",
    "failsafe": "FS",
    "vehicle": "VEH",
    "home": "HOME",
}

#: Sections the autopilot owns even if ``Config`` does not (yet) have a field for them; their
#: values then live in the registry (``ParameterRegistry.section``).
EXTRA_SECTIONS: dict[str, Any] = {"failsafe": FailsafeConfig(), "navigation": NavigationConfig()}

SECTION_ABBREV: dict[str, str] = {
    "outer": "OUT",
    "inner": "INN",
    "weights": "W",
    "limits": "LIM",
    "process_noise": "PN",
    "measurement_noise": "MN",
    "initial": "INI",
}

#: Explicit ids for keys whose generated id is unclear or collides.
PARAM_ID_OVERRIDES: dict[str, str] = {
    "controller.disturbance_compensation": "MPC_DIST_COMP",
    "controller.inner_rate_hz": "MPC_INN_RATE",
    "controller.outer_rate_hz": "MPC_OUT_RATE",
    "controller.outer.prediction_horizon": "MPC_OUT_HP",
    "controller.outer.control_horizon": "MPC_OUT_HC",
    "controller.inner.prediction_horizon": "MPC_INN_HP",
    "controller.inner.control_horizon": "MPC_INN_HC",
    "vehicle.max_total_thrust_n": "VEH_U1_MAX",
    "vehicle.max_roll_torque_nm": "VEH_U2_MAX",
    "vehicle.max_pitch_torque_nm": "VEH_U3_MAX",
    "vehicle.max_yaw_torque_nm": "VEH_U4_MAX",
    "vehicle.rotor_inertia_kg_m2": "VEH_ROTOR_J",
    "failsafe.estimator_timeout_s": "FS_EKF_TIMEOUT",
    "failsafe.plant_timeout_s": "FS_PLANT_TIMEOUT",
    "failsafe.gcs_action": "FS_GCS_ACT",
    "failsafe.gcs_timeout_s": "FS_GCS_TIMEOUT",
    "failsafe.fence_enabled": "FS_FENCE_EN",
    "failsafe.fence_alt_max_m": "FS_FENCE_ALT",
    "failsafe.fence_radius_m": "FS_FENCE_RAD",
    "failsafe.land_disarm_delay_s": "FS_LAND_DISARM",
    "failsafe.auto_disarm_idle_s": "FS_IDLE_DISARM",
    "failsafe.takeoff_alt_default_m": "FS_TKOFF_ALT",
    "failsafe.overrun_action": "FS_OVR_ACT",
    "failsafe.overrun_max_frac": "FS_OVR_FRAC",
    "failsafe.overrun_timeout_s": "FS_OVR_TIMEOUT",
    "failsafe.overrun_hold_s": "FS_OVR_HOLD",
}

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

#: Trailing words dropped from leaf names because they are units.
UNIT_WORDS = frozenset(
    "m s hz rad kg n nm m2 s2 s3 deg sqrt pct percent ms us mps rps".split()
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
        return f"{self.param_id} = {self.default:g} {self.unit}{rng}{extra}{flight}: {self.doc} ({self.key})"


def _words(name: str) -> list[str]:
    words = [w for w in name.lower().split("_") if w]
    while len(words) > 1 and words[-1] in UNIT_WORDS:
        words.pop()
    return words


def _segment(name: str) -> str:
    if name in SECTION_ABBREV:
        return SECTION_ABBREV[name]
    return name.replace("_", "")[:3].upper()


def generated_id(key: str) -> str:
    """The id the systematic rule gives a dotted key (before overrides)."""
    m = re.fullmatch(r"(.*?)(?:\[(\d+)\])?", key)
    assert m is not None
    base, index = m.group(1), m.group(2)
    parts = base.split(".")
    prefix = SECTION_PREFIX.get(parts[0], parts[0][:4].upper())
    inner = [_segment(p) for p in parts[1:-1]]
    words = _words(parts[-1])
    head = "_".join([prefix, *inner])
    suffixes = [""] if index is None else [f"_{index}", f"{index}"]
    leafs = ["_".join(words)]
    leafs += ["_".join(w[:cut] for w in words) for cut in (4, 3, 2)]
    leafs += ["".join(w[:cut] for w in words) for cut in (4, 3, 2)]
    leafs.append("".join(w[0] for w in words))
    for leaf in leafs:
        for suffix in suffixes:
            candidate = f"{head}_{leaf}{suffix}".upper()
            if len(candidate) <= PARAM_ID_MAX_LEN:
                return candidate
    # Last resort: truncate (a collision check will catch a clash).
    return f"{head}_{''.join(w[0] for w in words)}{suffixes[-1]}".upper()[:PARAM_ID_MAX_LEN]


def param_id_for(key: str) -> str:
    """The parameter id of a dotted key (``[i]`` suffix for tuple elements)."""
    if key in PARAM_ID_OVERRIDES:
        return PARAM_ID_OVERRIDES[key]
    m = re.fullmatch(r"(.*)\[(\d+)\]", key)
    if m and m.group(1) in PARAM_ID_OVERRIDES:
        base = PARAM_ID_OVERRIDES[m.group(1)]
        sep = "_" if len(base) + 1 + len(m.group(2)) <= PARAM_ID_MAX_LEN else ""
        return f"{base}{sep}{m.group(2)}"[:PARAM_ID_MAX_LEN]
    return generated_id(key)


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


class ParameterRegistry:
    """Current parameter values over a frozen Config.

    ``config`` is the current Config; sections in ``EXTRA_SECTIONS`` that the Config has no field
    for are held here and read with :meth:`section`. ``version`` increments on every successful
    set, so consumers can cheaply notice a change.
    """

    def __init__(self, config: Config, extras: dict[str, Any] | None = None) -> None:
        self._config = config
        self._extras = {k: v for k, v in (EXTRA_SECTIONS if extras is None else extras).items()
                        if getattr(config, k, None) is None}
        self._specs = build_specs(config, self._extras)
        self._by_id = {s.param_id: s for s in self._specs}
        self._index = {s.param_id: i for i, s in enumerate(self._specs)}
        self.version = 0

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

    def set(self, param_id: str, value: float, *, flying: bool = False) -> Config:
        """Set one parameter; returns the new Config (also kept as :attr:`config`).

        Raises:
            ParameterError: unknown id, out of range, wrong type, unsafe while flying, or the
                new configuration fails cross-field validation (reason ``invalid``).
        """
        spec = self.spec(param_id)
        leaf = self.check(param_id, value, flying=flying)
        if spec.element is not None:
            old = list(self._raw(spec))
            old[spec.element] = leaf
            leaf = tuple(old)
        root_name = spec.path[0]
        try:
            if root_name in self._extras:
                new_section = _replace_path(self._extras[root_name], spec.path[1:], leaf) if len(spec.path) > 1 else leaf
                self._extras = {**self._extras, root_name: new_section}
            else:
                self._config = _replace_path(self._config, spec.path, leaf)
        except (ConfigError, ValueError) as exc:
            raise ParameterError(f"{param_id}: {exc}", "invalid") from None
        self.version += 1
        return self._config

    def describe(self) -> str:
        """A human-readable table of every parameter (docs/parameters.md is generated from it)."""
        return "\n".join(s.describe() for s in self._specs)


def main() -> None:  # pragma: no cover - documentation helper
    """Print the parameter table: ``python -m autopilot.parameters``."""
    from autopilot.configuration import load_config

    print(ParameterRegistry(load_config()).describe())


if __name__ == "__main__":  # pragma: no cover
    main()
