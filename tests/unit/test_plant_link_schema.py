"""The field tables of ``autopilot.plant_link.schema`` against the normative page.

``docs/plant-link.md`` is the specification; the code's tables must say the same thing: every
byte-table row (offset, size, field name, wire type) and the ``struct`` format summary. The
page is parsed as text here, so an edit to either side that makes them disagree fails.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from autopilot import plant_link as pl

DOC = Path(__file__).resolve().parents[2] / "docs" / "plant-link.md"

SECTIONS = {  # the page's section title prefix -> the layout it specifies
    "### SENSORS (type 1, 160 bytes)": pl.SENSORS_LAYOUT,
    "### COMMAND (type 2, 72 bytes)": pl.COMMAND_LAYOUT,
    "### TRUTH (type 3, 272 bytes)": pl.TRUTH_LAYOUT,
    "### CLOCK (type 4, 112 bytes)": pl.CLOCK_LAYOUT,
    "### SIM (type 5, 40 bytes)": pl.SIM_LAYOUT,
}


def _section_rows(title: str) -> list[list[str]]:
    """The rows of the first table after the heading starting with ``title`` (header row and
    the ``|---|`` line dropped), cells stripped."""
    lines = DOC.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(title))
    rows, in_table = [], False
    for line in lines[start + 1:]:
        if line.startswith("|"):
            in_table = True
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif in_table:
            break
    assert rows and rows[1][0].startswith("---"), f"no table under {title}"
    return rows[2:]


def _doc_type(f: pl.Field) -> str:
    """How the page writes the field's type."""
    if f.type == "bytes":
        return f"{f.count} bytes"
    if f.type == "char":
        return f"char[{f.count}]"
    return f"{f.count} x {f.type}" if f.count > 1 else f.type


def _expected_rows(fields, first_offset: int) -> list[tuple[int, int, str, str]]:
    out, off = [], first_offset
    for f in fields:
        out.append((off, f.size, f.name, _doc_type(f)))
        off += f.size
    return out


def test_header_table_matches_the_page():
    rows = [(int(r[0]), int(r[1]), r[2], r[3]) for r in _section_rows("### Header (16 bytes)")]
    assert rows == _expected_rows(pl.HEADER_FIELDS, 0)
    assert pl.HEADER.size == 16


@pytest.mark.parametrize("title", list(SECTIONS))
def test_message_tables_match_the_page(title):
    lay = SECTIONS[title]
    rows = [(int(r[0]), int(r[1]), r[2], r[3]) for r in _section_rows(title)]
    assert rows == _expected_rows(lay.fields, pl.HEADER.size)
    assert rows[-1][0] + rows[-1][1] == lay.size
    assert int(re.search(r"(\d+) bytes\)", title).group(1)) == lay.size
    assert [lay.offsets[f.name] for f in lay.fields] == [r[0] for r in rows]


def _expand(fmt: str) -> str:
    """A ``struct`` format with repeat counts written out (``3d`` -> ``ddd``; ``4s`` stays)."""
    return re.sub(r"(\d+)([^\ds])", lambda m: m.group(2) * int(m.group(1)), fmt.replace("`", "").replace(" ", ""))


def test_struct_format_summary_matches_the_tables():
    rows = {r[0]: r for r in _section_rows("For convenience the Python `struct` formats")}
    assert rows["header"][1:] == ["16", f"`{pl.HEADER.format}`"]
    for lay in pl.LAYOUTS.values():
        name = lay.name.upper()
        assert rows[name][1] == str(lay.size), name
        assert _expand(rows[name][2]) == _expand(lay.struct.format), name
        assert lay.struct.format == pl.HEADER.format + lay.body.format[1:]


def test_header_message_types_and_sizes_match_the_page():
    (row,) = [r for r in _section_rows("### Header (16 bytes)") if r[2] == "size"]
    sizes = [int(s) for s in re.search(r"\(([\d, ]+)\)", row[4]).group(1).split(",")]
    assert sizes == [pl.SIZES[t] for t in (pl.MSG_SENSORS, pl.MSG_COMMAND, pl.MSG_TRUTH, pl.MSG_CLOCK, pl.MSG_SIM)]
    (row,) = [r for r in _section_rows("### Header (16 bytes)") if r[2] == "msg_type"]
    assert row[4] == "1 SENSORS, 2 COMMAND, 3 TRUTH, 4 CLOCK, 5 SIM"
    assert {lay.msg_type: lay.name for lay in pl.LAYOUTS.values()} == pl.MESSAGE_NAMES


def test_bits_and_enums_match_the_page():
    sensors = {r[2]: r[4] for r in _section_rows("### SENSORS (type 1, 160 bytes)")}
    assert sensors["present"].startswith("bit0 position, bit1 heading, bit2 baro")
    assert {g.name: g.bit for g in pl.SENSORS_LAYOUT.groups if g.bit} == {
        "position": pl.HAS_POSITION, "heading": pl.HAS_HEADING, "baro": pl.HAS_BARO}
    assert (pl.HAS_POSITION, pl.HAS_HEADING, pl.HAS_BARO) == (1, 2, 4)
    command = {r[2]: r[4] for r in _section_rows("### COMMAND (type 2, 72 bytes)")}
    assert command["flags"].startswith("bit0 HELLO, bit1 RESET")
    assert (pl.FLAG_HELLO, pl.FLAG_RESET) == (1, 2)
    truth = {r[2]: r[4] for r in _section_rows("### TRUTH (type 3, 272 bytes)")}
    assert truth["flags"].startswith("bit0 on_ground") and pl.TRUTH_ON_GROUND == 1
    clock = {r[2]: r[4] for r in _section_rows("### CLOCK (type 4, 112 bytes)")}
    assert clock["mode"].startswith("0 lockstep, 1 free-running")
    assert [m.value for m in (pl.Mode.LOCKSTEP, pl.Mode.FREE_RUNNING)] == [0, 1]
    assert clock["state"].startswith("0 starting") and "1 running" in clock["state"] and "2 stopping" in clock["state"]
    assert [s.value for s in pl.PlantState] == [0, 1, 2]


def test_the_page_names_the_package_files():
    """The page points readers at the implementation; the files it names exist."""
    text = DOC.read_text()
    root = DOC.parents[1]
    named = set(re.findall(r"`(autopilot/plant_link/[a-z_]+\.py)`", text))
    assert {"autopilot/plant_link/schema.py", "autopilot/plant_link/codec.py"} <= named
    assert all((root / p).is_file() for p in named), named
    assert "autopilot/plant_link.py" not in text
