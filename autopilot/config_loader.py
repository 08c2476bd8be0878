"""Generic TOML -> frozen dataclass loader with validation.

Every configuration section is a frozen dataclass whose fields are declared with :func:`param`
(scalar, tuple or string leaf with unit, range and description) or with a nested section
dataclass. :func:`build_section` turns a plain dict (parsed TOML) into such a dataclass and fails
with a :class:`ConfigError` that names the file, the dotted key and the allowed range or type.

Values may come from several sources (base files, a scenario file, ``--set`` overrides). The
caller passes a ``sources`` mapping from dotted key to the name of the source that set it, so the
error names the right file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    ``key`` optionally names the dotted key at fault (used by cross-field ``validate`` checks so
    the loader can name the file that set that key).
    """

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


def param(
    default: Any,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    doc: str = "",
    choices: tuple[str, ...] | None = None,
    length: int | None = None,
) -> Any:
    """Declare a leaf configuration field.

    Args:
        default: default value (float, int, bool, str or tuple of numbers).
        unit: SI unit of the value, shown in errors and parameter listings.
        lo, hi: inclusive allowed range for numbers (applied element-wise to tuples).
        doc: one-line description.
        choices: allowed values of a string field.
        length: required length of a tuple field (defaults to the default's length).
    """
    meta = {"unit": unit, "lo": lo, "hi": hi, "doc": doc, "choices": choices}
    if isinstance(default, tuple):
        meta["length"] = length if length is not None else len(default)
        return dataclasses.field(default=default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section_list(item_type: type, doc: str = "") -> Any:
    """Declare a field holding an array of tables (a tuple of section dataclasses)."""
    return dataclasses.field(default=(), metadata={"item_type": item_type, "doc": doc})


def _describe_range(meta: Mapping[str, Any]) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if lo is not None and hi is not None:
        return f"[{lo:g}, {hi:g}]{unit}"
    if lo is not None:
        return f">= {lo:g}{unit}"
    if hi is not None:
        return f"<= {hi:g}{unit}"
    return f"any finite number{unit}"


def _where(key: str, sources: Mapping[str, str], default_source: str) -> str:
    src = sources.get(key)
    if src is None:
        # A key inside a table set by one source: look for the nearest parent.
        parts = key.split(".")
        while parts and src is None:
            parts.pop()
            src = sources.get(".".join(parts))
    return src or default_source


def _check_number(value: Any, kind: type, key: str, meta: Mapping[str, Any], where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(
            f"{where}: key '{key}' must be a {kind.__name__} in {_describe_range(meta)}, "
            f"got {value!r} ({type(value).__name__})"
        )
    if kind is int and not isinstance(value, int):
        if float(value).is_integer():
            value = int(value)
        else:
            raise ConfigError(f"{where}: key '{key}' must be an integer, got {value!r}")
    value = kind(value)
    if not math.isfinite(value):
        raise ConfigError(f"{where}: key '{key}' must be finite, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(
            f"{where}: key '{key}' = {value!r} is out of range; allowed {_describe_range(meta)}"
        )
    return value


def _convert_leaf(f: dataclasses.Field, value: Any, key: str, where: str) -> Any:
    meta = f.metadata
    default = f.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: key '{key}' must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: key '{key}' must be a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(
                f"{where}: key '{key}' = {value!r} is not allowed; choose one of {list(choices)}"
            )
        return value
    if isinstance(default, tuple):
        length = meta.get("length")
        if not isinstance(value, (list, tuple)):
            raise ConfigError(
                f"{where}: key '{key}' must be an array of {length} numbers, got {value!r}"
            )
        if length is not None and len(value) != length:
            raise ConfigError(
                f"{where}: key '{key}' must have {length} elements, got {len(value)}"
            )
        kind = int if default and all(isinstance(v, int) and not isinstance(v, bool) for v in default) else float
        return tuple(_check_number(v, kind, f"{key}[{i}]", meta, where) for i, v in enumerate(value))
    if isinstance(default, int):
        return _check_number(value, int, key, meta, where)
    if isinstance(default, float):
        return _check_number(value, float, key, meta, where)
    raise TypeError(f"unsupported config field type for {key}: {type(default)}")


def _is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def build_section(
    cls: type,
    data: Mapping[str, Any],
    prefix: str,
    sources: Mapping[str, str] | None = None,
    default_source: str = "config",
) -> Any:
    """Build the section dataclass ``cls`` from ``data``, validating every key.

    Args:
        cls: a frozen dataclass made of :func:`param` leaves and nested sections.
        data: the parsed table for this section (missing keys take their defaults).
        prefix: dotted key of this section, used in error messages (e.g. ``"sensors.imu"``).
        sources: dotted key -> source name (file path or ``--set``) that set it.
        default_source: source named when a key has no entry in ``sources``.
    """
    sources = sources or {}
    if not isinstance(data, Mapping):
        where = _where(prefix, sources, default_source)
        raise ConfigError(f"{where}: key '{prefix}' must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in data:
        if name not in fields:
            key = f"{prefix}.{name}" if prefix else name
            where = _where(key, sources, default_source)
            raise ConfigError(
                f"{where}: unknown key '{key}'; allowed keys of '{prefix}': {sorted(fields)}"
            )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        tp = hints[name]
        if _is_section(tp):
            kwargs[name] = build_section(tp, data.get(name, {}), key, sources, default_source)
        elif "item_type" in f.metadata:
            items = data.get(name, [])
            where = _where(key, sources, default_source)
            if not isinstance(items, list):
                raise ConfigError(f"{where}: key '{key}' must be an array of tables")
            kwargs[name] = tuple(
                build_section(f.metadata["item_type"], item, f"{key}[{i}]", sources, default_source)
                for i, item in enumerate(items)
            )
        elif name in data:
            kwargs[name] = _convert_leaf(f, data[name], key, _where(key, sources, default_source))
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as exc:
            key = exc.key or prefix
            raise ConfigError(f"{_where(key, sources, default_source)}: key '{key}': {exc}", key) from None
    return obj


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning syntax errors into a ConfigError naming the file."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None


def merge_into(
    target: dict[str, Any], data: Mapping[str, Any], source: str, sources: dict[str, str], prefix: str = ""
) -> None:
    """Deep-merge ``data`` into ``target``, recording ``source`` for every leaf key set."""
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, Mapping):
            existing = target.get(name)
            if not isinstance(existing, dict):
                existing = {}
                target[name] = existing
            sources.setdefault(key, source)
            merge_into(existing, value, source, sources, key)
        else:
            target[name] = value
            sources[key] = source


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse one ``--set section.key=VALUE`` argument.

    VALUE is read as a TOML value (``false``, ``0.3``, ``[2, 0, 0]``, ``"rigid-body"``); anything
    that is not valid TOML is taken as a bare string.
    """
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=VALUE")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: bad key {key!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(target: dict[str, Any], overrides: list[str], sources: dict[str, str]) -> None:
    """Apply ``--set`` overrides to the merged raw configuration dict."""
    for text in overrides:
        path, value = parse_override(text)
        node = target
        for part in path[:-1]:
            nxt = node.get(part)
            if not isinstance(nxt, dict):
                nxt = {}
                node[part] = nxt
            node = nxt
        node[path[-1]] = value
        sources[".".join(path)] = f"--set {text}"


def iter_leaves(obj: Any, prefix: str = "") -> typing.Iterator[tuple[str, Any, dataclasses.Field]]:
    """Yield (dotted key, value, field) for every leaf of a section dataclass tree."""
    for f in dataclasses.fields(obj):
        key = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from iter_leaves(value, key)
        elif "item_type" in f.metadata:
            for i, item in enumerate(value):
                yield from iter_leaves(item, f"{key}[{i}]")
        else:
            yield key, value, f

