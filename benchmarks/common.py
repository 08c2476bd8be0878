"""Helpers shared by the benchmarks: repository root, free ports, latency statistics."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stats_us(lat_s: list[float]) -> dict:
    """n, median, p99, max and mean of latencies given in seconds, in microseconds."""
    a = np.asarray(lat_s) * 1e6
    return {"n": int(a.size), "median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "mean_us": float(a.mean())}
