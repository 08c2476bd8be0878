"""Shared pytest fixtures and the two test tiers.

``tests/`` is put on ``sys.path`` so tests can ``from helpers.processes import ...``.

Tiers (README "Tests"): ``--tier default`` (what ``./scripts/run-tests.sh`` and a bare
``pytest`` run: unit, in-process closed loop and a real-process smoke of every user-visible
path, a few minutes), ``--tier soak`` (only the tests marked ``soak``: repeats, full helices,
determinism pairs, campaigns through the stack, network namespaces, router, TLS) and
``--tier all`` (both). A test joins the soak tier with ``@pytest.mark.soak``; the other tier's
tests are deselected, not skipped, so the summary counts only what ran.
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


TIERS = ("default", "soak", "all")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--tier", choices=TIERS, default="default",
                     help="default: unit, closed loop and the end-to-end smoke; soak: the tests marked "
                          "soak; all: both (see README 'Tests')")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    tier = config.getoption("--tier")
    if tier == "all":
        return
    want_soak = tier == "soak"
    keep, drop = [], []
    for item in items:
        (keep if (item.get_closest_marker("soak") is not None) == want_soak else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


@pytest.fixture
def processes(tmp_path):
    """A :class:`helpers.processes.ProcessManager`; every process it started is killed afterwards."""
    with ProcessManager(tmp_path / "proc-logs") as manager:
        yield manager


@pytest.fixture
def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return free_tcp_port()


@pytest.fixture(scope="module")
def shared_stack(tmp_path_factory, request):
    """One ``sim-vehicle`` (lockstep, ``--speedup max``) for the whole module, put back between
    tests (``helpers.shared_stack``). A module picks its scenario with ``SHARED_STACK_SCENARIO``."""
    from helpers.shared_stack import SharedStack

    scenario = getattr(request.module, "SHARED_STACK_SCENARIO", "ground-start")
    stack = SharedStack(tmp_path_factory.mktemp("shared-stack"), scenario=scenario)
    yield stack
    stack.close()


@pytest.fixture
def shared_vehicle(shared_stack):
    """A ground station (``gcs_tools`` Vehicle) on the module's stack: the vehicle is disarmed on
    the ground at home with default parameters when the test starts, and is put back after it."""
    v = shared_stack.begin()
    try:
        yield v
    finally:
        shared_stack.end(v)
