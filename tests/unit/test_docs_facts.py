"""Documented facts checked against the code (issue 21 "Docs that are true"): the thread table of
``docs/architecture.md`` against the threads the autopilot starts, the default MAVLink ports of
the docs against the endpoint constants, and ``docs/plant-link.md``'s keys and ``[link]``
defaults against the schema."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

from autopilot.configuration.schema import LinkConfig
from autopilot.ports import DEFAULT_ENDPOINTS, DEFAULT_PORT_STEPS, default_endpoints
from autopilot.plant_link.schema import LinkKeys, link_keys

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def _named_threads(package: Path) -> set[str]:
    """``name=`` of every ``threading.Thread(...)`` in the package's sources (string constants)."""
    names: set[str] = set()
    for path in package.rglob("*.py"):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "Thread":
                for kw in node.keywords:
                    if kw.arg == "name" and isinstance(kw.value, ast.Constant):
                        names.add(kw.value.value)
    return names


def _table_after(text: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the first markdown table after ``heading``."""
    rest = text[text.index(heading):]
    rows, started = [], False
    for line in rest.splitlines():
        if line.startswith("|"):
            started = True
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                rows.append(cells)
        elif started:
            break
    return rows[1:]  # without the header row


def test_architecture_thread_table_names_every_thread_the_autopilot_starts() -> None:
    text = (DOCS / "architecture.md").read_text()
    rows = _table_after(text, "## The autopilot process")
    documented = {m.group(1) for r in rows for m in [re.fullmatch(r"`([\w-]+)`", r[0])] if m}
    assert documented == _named_threads(ROOT / "autopilot"), documented


def test_documented_default_mavlink_ports_are_the_endpoint_constants() -> None:
    ports = [int(u.rsplit(":", 1)[1]) for u in DEFAULT_ENDPOINTS]
    assert ports == [14550, 14540, 5760] and DEFAULT_PORT_STEPS == (10, 1, 10)
    assert [int(u.rsplit(":", 1)[1]) for u in default_endpoints(1)] == [14560, 14541, 5770]
    mavlink_md = (DOCS / "mavlink.md").read_text()
    assert "the ground-station and TCP ports add `10 * I`" in mavlink_md and "14540 + I" in mavlink_md
    arch = (DOCS / "architecture.md").read_text()
    assert "udpout 14550 + 14540, tcpin 5760; +10 I, the API port +I" in arch
    readme = (ROOT / "README.md").read_text()
    assert "GCS 14550 + 10 I, API 14540 + I, TCP 5760 + 10 I" in readme
    endpoint_doc = (ROOT / "autopilot" / "ports.py").read_text()  # the port rule (used by endpoint.py)
    assert "14560, 14541, 5770 for instance 1" in endpoint_doc


def test_plant_link_keys_table_lists_every_key() -> None:
    text = (DOCS / "plant-link.md").read_text()
    rows = _table_after(text, "## Keys")
    documented = {r[0].strip("`") for r in rows}
    keys = link_keys("<prefix>", 0)
    expected = {getattr(keys, f.name).replace("<prefix>/0/", "<prefix>/<I>/") for f in dataclasses.fields(LinkKeys)}
    assert documented == expected, documented ^ expected


def test_plant_link_configuration_table_defaults_are_the_schema_defaults() -> None:
    text = (DOCS / "plant-link.md").read_text()
    rows = _table_after(text, "### Configuration (`config/link.toml`")
    table = {r[0].strip("`"): r[1].strip("`") for r in rows}
    cfg = LinkConfig()
    for f in dataclasses.fields(LinkConfig):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            continue
        assert f.name in table, f.name
        shown = table[f.name]
        if isinstance(value, bool):
            assert shown == str(value).lower(), (f.name, shown)
        elif isinstance(value, (int, float)):
            assert float(shown) == value, (f.name, shown)
        else:
            assert shown.strip('"') == value, (f.name, shown)
