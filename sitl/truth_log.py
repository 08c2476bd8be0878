"""Ground-truth CSV log: one row per frame (control period), the paper's world frame (ENU, z up).

Columns (:data:`TRUTH_COLUMNS`), then any ``extra_columns`` the caller declares (the in-process
evaluator adds references, estimates, errors, ...)::

    t_s, x_m, y_m, z_m, vx_m_s, vy_m_s, vz_m_s, phi_rad, theta_rad, psi_rad,
    p_rad_s, q_rad_s, r_rad_s, omega1_rad_s, omega2_rad_s, omega3_rad_s, omega4_rad_s,
    wind_x_m_s, wind_y_m_s, wind_z_m_s, sim_event

``t_s`` is simulated time (``t_us / 1e6``, printed exactly to the microsecond); (p, q, r) are body
rates; omega1..4 the actual rotor speeds (after motor lag); wind the air velocity at the vehicle;
``sim_event`` (text) the SIM settings that took effect in that frame, ``NAME=VALUE;NAME=VALUE``
(``docs/failures.md``), empty on most rows.
Floats are written with Python's shortest round-trip repr, so reading the CSV back gives the exact
values. The file is flushed whenever one simulated second or one wall-clock second has passed since
the last flush (and on :meth:`TruthLogWriter.flush`/``close``), so a crash loses at most one
second of rows.

Usage::

    with TruthLogWriter("truth.csv", extra_columns=["x_ref_m"]) as log:
        log.write(plant.truth(), extra=[x_ref])
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Mapping, Sequence

from autopilot.samples import TruthState

TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m", "y_m", "z_m",
    "vx_m_s", "vy_m_s", "vz_m_s",
    "phi_rad", "theta_rad", "psi_rad",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "omega1_rad_s", "omega2_rad_s", "omega3_rad_s", "omega4_rad_s",
    "wind_x_m_s", "wind_y_m_s", "wind_z_m_s",
    "sim_event",
)

TEXT_COLUMNS = frozenset({"sim_event"})
"""Columns holding text, not numbers (:func:`read_truth_log` keeps them as ``str``)."""


def truth_row(truth: TruthState) -> list[float]:
    """The numeric :data:`TRUTH_COLUMNS` values of one truth state (``t_s`` first; the text
    column ``sim_event`` is not part of the state)."""
    return [
        truth.t_us / 1e6,
        *(float(v) for v in truth.pos_m),
        *(float(v) for v in truth.vel_m_s),
        *(float(v) for v in truth.euler_rad),
        *(float(v) for v in truth.body_rates_rad_s),
        *(float(v) for v in truth.omega_rad_s),
        *(float(v) for v in truth.wind_m_s),
    ]


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        if any(c in v for c in ',"\n\r'):
            return '"' + v.replace('"', '""') + '"'
        return v
    f = float(v)
    return repr(f) if math.isfinite(f) else ("nan" if math.isnan(f) else ("inf" if f > 0 else "-inf"))


class TruthLogWriter:
    """Writes :data:`TRUTH_COLUMNS` (+ ``extra_columns``) rows to a CSV file.

    Args:
        path: output file (parent directories are created; an existing file is replaced).
        extra_columns: names of additional columns appended after the truth columns.
        flush_interval_s: flush when this much simulated or wall-clock time has passed (<= 1 s).
    """

    def __init__(self, path: str | Path, extra_columns: Sequence[str] = (), flush_interval_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.extra_columns = tuple(extra_columns)
        dup = set(self.extra_columns) & set(TRUTH_COLUMNS)
        if dup or len(set(self.extra_columns)) != len(self.extra_columns):
            raise ValueError(f"extra columns repeat existing names: {sorted(dup) or list(self.extra_columns)}")
        self.columns = TRUTH_COLUMNS + self.extra_columns
        self.flush_interval_s = float(flush_interval_s)
        self.rows = 0
        self._fh = open(self.path, "w", encoding="utf-8", newline="")
        self._fh.write(",".join(self.columns) + "\n")
        self._fh.flush()
        self._last_flush_wall = time.monotonic()
        self._last_flush_t_us: int | None = None

    def write(self, truth: TruthState, extra: Sequence | Mapping | None = None, sim_event: str = "") -> None:
        """Append the row of ``truth``; ``extra`` gives the extra columns (sequence in declared
        order, or a mapping by name; missing names are written empty); ``sim_event`` the SIM
        settings that took effect in this frame (``NAME=VALUE;...``, empty if none)."""
        if self._fh is None:
            raise ValueError("truth log is closed")
        values = [_fmt(v) for v in truth_row(truth)]
        values[0] = f"{truth.t_us / 1e6:.6f}"
        values.append(_fmt(str(sim_event)) if sim_event else "")
        if self.extra_columns:
            if extra is None:
                values += [""] * len(self.extra_columns)
            elif isinstance(extra, Mapping):
                unknown = set(extra) - set(self.extra_columns)
                if unknown:
                    raise KeyError(f"unknown extra columns {sorted(unknown)}")
                values += [_fmt(extra[c]) if c in extra else "" for c in self.extra_columns]
            else:
                if len(extra) != len(self.extra_columns):
                    raise ValueError(f"expected {len(self.extra_columns)} extra values, got {len(extra)}")
                values += [_fmt(v) for v in extra]
        elif extra:
            raise ValueError("this log has no extra columns")
        self._fh.write(",".join(values) + "\n")
        self.rows += 1
        if self._last_flush_t_us is None:
            self._last_flush_t_us = truth.t_us
        now = time.monotonic()
        if (truth.t_us - self._last_flush_t_us >= self.flush_interval_s * 1e6
                or now - self._last_flush_wall >= self.flush_interval_s):
            self._flush(truth.t_us, now)

    def _flush(self, t_us: int | None, now: float) -> None:
        self._fh.flush()
        self._last_flush_wall = now
        self._last_flush_t_us = t_us

    def flush(self) -> None:
        """Push buffered rows to the operating system now."""
        if self._fh is not None:
            self._fh.flush()
            self._last_flush_wall = time.monotonic()
            self._last_flush_t_us = None

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None

    @property
    def closed(self) -> bool:
        return self._fh is None

    def __enter__(self) -> "TruthLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_truth_log(path: str | Path) -> tuple[list[str], list[list]]:
    """Read a truth log back: (column names, rows). Numeric cells become floats, empty numeric
    cells NaN; the text columns (:data:`TEXT_COLUMNS`: ``sim_event``) stay ``str`` ('' if empty)."""
    import csv

    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        text = [c in TEXT_COLUMNS for c in header]
        rows = [[c if t else (float(c) if c else math.nan) for c, t in zip(line, text)] for line in reader if line]
    return header, rows
