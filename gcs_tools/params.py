"""Parameter tool (``gcs-params``) over the MAVLink parameter protocol.

::

    gcs-params [--connect STR] list              all parameters, "NAME VALUE" sorted by name
    gcs-params get NAME                          one value
    gcs-params set NAME VALUE                    PARAM_SET, then checks the PARAM_VALUE echo
    gcs-params save FILE                         all parameters to FILE
    gcs-params load FILE                         set every parameter in FILE (checks each echo)

Files are QGC/MAVProxy-style text: one ``NAME VALUE`` per line (whitespace or a comma between),
``#`` starts a comment. ``load`` skips values already equal and reports unknown names; it exits
non-zero if any parameter could not be set. Values travel as float (MAV_PARAM_TYPE kept as the
vehicle reports it; integer parameters are sent C-cast, ArduPilot-style).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.api import GcsError, ParamError, Vehicle, float32_equal, connect  # noqa: E402
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402


def format_value(v: float) -> str:
    """Shortest text that reads back as the same float32 value."""
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    for digits in range(6, 18):
        s = f"{v:.{digits}g}"
        if float32_equal(float(s), v):
            return s
    return repr(v)


def parse_param_file(path: str | Path) -> list[tuple[str, float]]:
    """``NAME VALUE`` lines -> [(name, value)]; raises ValueError naming the bad line."""
    out: list[tuple[str, float]] = []
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        parts = s.replace(",", " ").split()
        if len(parts) < 2:
            raise ValueError(f"{path}:{i}: expected 'NAME VALUE', got {line!r}")
        try:
            out.append((parts[0], float(parts[1])))
        except ValueError:
            raise ValueError(f"{path}:{i}: value {parts[1]!r} is not a number") from None
    return out


def save_params(vehicle: Vehicle, path: str | Path) -> int:
    """Write all parameters to ``path``; returns how many."""
    params = vehicle.params.list()
    lines = [f"{name} {format_value(v)}" for name, (v, _) in sorted(params.items())]
    Path(path).write_text("\n".join(lines) + "\n")
    return len(lines)


def load_params(vehicle: Vehicle, path: str | Path) -> tuple[int, int, list[str]]:
    """Set parameters from ``path``: (set, unchanged, errors)."""
    wanted = parse_param_file(path)
    current = vehicle.params.list()
    n_set = n_same = 0
    errors: list[str] = []
    for name, value in wanted:
        if name not in current:
            errors.append(f"{name}: unknown parameter")
            continue
        v, ptype = current[name]
        if float32_equal(v, value):
            n_same += 1
            continue
        try:
            vehicle.params.set(name, value, ptype)
            n_set += 1
        except ParamError as e:
            errors.append(str(e))
    return n_set, n_same, errors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs-params", description="MAVLink parameter list/get/set/save/load.")
    ap.add_argument("--connect", default="tcp:127.0.0.1:5760", help="pymavlink connection string")
    ap.add_argument("--timeout-s", type=float, default=10.0, help="seconds to wait for the vehicle")
    add_signing_arguments(ap)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="print all parameters")
    g = sub.add_parser("get", help="print one parameter")
    g.add_argument("name")
    s = sub.add_parser("set", help="set one parameter and check the echo")
    s.add_argument("name")
    s.add_argument("value", type=float)
    sv = sub.add_parser("save", help="save all parameters to a file")
    sv.add_argument("file")
    ld = sub.add_parser("load", help="set parameters from a file")
    ld.add_argument("file")
    a = ap.parse_args(argv)
    if a.cmd == "load":
        try:
            parse_param_file(a.file)
        except (OSError, ValueError) as e:
            print(f"gcs-params: error: {e}", file=sys.stderr)
            return 1
    try:
        v = connect(a.connect, timeout_s=a.timeout_s, signing_key=signing_key(a))
    except GcsError as e:
        print(f"gcs-params: error: {e}", file=sys.stderr)
        return 2
    try:
        if a.cmd == "list":
            for name, (val, _) in sorted(v.params.list().items()):
                print(f"{name} {format_value(val)}")
        elif a.cmd == "get":
            val, _ = v.params.get(a.name)
            print(f"{a.name} {format_value(val)}")
        elif a.cmd == "set":
            val = v.params.set(a.name, a.value)
            print(f"{a.name} {format_value(val)}")
        elif a.cmd == "save":
            n = save_params(v, a.file)
            print(f"saved {n} parameters to {a.file}")
        elif a.cmd == "load":
            n_set, n_same, errors = load_params(v, a.file)
            print(f"set {n_set}, unchanged {n_same}, failed {len(errors)}")
            for e in errors:
                print(f"gcs-params: error: {e}", file=sys.stderr)
            return 1 if errors else 0
    except GcsError as e:
        print(f"gcs-params: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. piped into head
        sys.stdout = open(os.devnull, "w")
        return 0
    finally:
        v.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
