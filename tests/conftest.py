"""Shared pytest fixtures.

``tests/`` is put on ``sys.path`` so tests can ``from helpers.processes import ...``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

_TESTS = Path(__file__).resolve().parent
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))

import pytest  # noqa: E402

from helpers.processes import ProcessManager, free_tcp_port  # noqa: E402


@pytest.fixture
def processes(tmp_path):
    """A :class:`helpers.processes.ProcessManager`; every process it started is killed afterwards."""
    with ProcessManager(tmp_path / "proc-logs") as manager:
        yield manager


@pytest.fixture
def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return free_tcp_port()
