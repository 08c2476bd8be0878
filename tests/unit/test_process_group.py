"""sitl.process_group: the one start/stop sequence of child process groups, on real children.

Each child prints ``ready`` once its signal handling is set up and the test waits for that line
(no fixed sleeps); the bounds are short so every test takes well under a second or two.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from sitl.process_group import (kill_group, kill_pids, pid_alive, signal_group, start_group, stop_group,
                                wait_pids_gone)

pytestmark = pytest.mark.timeout(30)

#: Exits with code 3 on SIGINT.
EXITS_ON_SIGINT = ("import signal, sys, time\n"
                   "signal.signal(signal.SIGINT, lambda *a: sys.exit(3))\n"
                   "print('ready', flush=True)\n"
                   "time.sleep(60)\n")
#: Ignores SIGINT and SIGTERM.
IGNORES = ("import signal, time\n"
           "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
           "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
           "print('ready', flush=True)\n"
           "time.sleep(60)\n")
#: Ignores SIGINT, starts a grandchild (in its process group) that ignores it too, prints its pid.
SPAWNS_GRANDCHILD = ("import signal, subprocess, sys, time\n"
                     "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
                     f"g = subprocess.Popen([sys.executable, '-c', {IGNORES!r}], stdout=subprocess.PIPE, text=True)\n"
                     "assert g.stdout.readline().strip() == 'ready'\n"
                     "print('ready', g.pid, flush=True)\n"
                     "time.sleep(60)\n")
#: Exits with code 0 on SIGINT; its grandchild (default SIGINT handling) would die of a group SIGINT.
LEADER_ONLY = ("import signal, subprocess, sys, time\n"
               "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
               "g = subprocess.Popen([sys.executable, '-c', \"print('ready', flush=True); "
               "import time; time.sleep(60)\"], stdout=subprocess.PIPE, text=True)\n"
               "assert g.stdout.readline().strip() == 'ready'\n"
               "print('ready', g.pid, flush=True)\n"
               "time.sleep(60)\n")


def _start(code: str) -> tuple[subprocess.Popen, list[str]]:
    """Start ``python -c code`` in its own group; wait for its ``ready`` line; return it and the line's words."""
    proc = start_group([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    words = proc.stdout.readline().split()
    assert words[:1] == ["ready"], f"child did not start: {words!r} (exit {proc.poll()})"
    return proc, words


def _cleanup(proc: subprocess.Popen) -> None:
    kill_group(proc)
    proc.stdout.close()


def test_stop_group_returns_the_exit_code_of_a_child_that_stops_on_sigint() -> None:
    proc, _ = _start(EXITS_ON_SIGINT)
    killed = []
    try:
        t0 = time.monotonic()
        code = stop_group(proc, signal_first=signal.SIGINT, timeout_s=10.0, on_kill=lambda: killed.append(1))
        assert code == 3
        assert not killed
        assert time.monotonic() - t0 < 5.0
        assert stop_group(proc) == 3  # already stopped: only the code
    finally:
        _cleanup(proc)


@pytest.mark.parametrize("whole_group", [True, False])
def test_stop_group_kills_a_child_that_ignores_the_signal_after_the_bound(whole_group: bool) -> None:
    proc, _ = _start(IGNORES)
    killed = []
    try:
        t0 = time.monotonic()
        code = stop_group(proc, signal_first=signal.SIGTERM, timeout_s=0.3, whole_group=whole_group,
                          on_kill=lambda: killed.append(time.monotonic() - t0))
        elapsed = time.monotonic() - t0
        assert code == -signal.SIGKILL
        assert len(killed) == 1 and killed[0] >= 0.3  # the bound was waited out before the kill
        assert elapsed < 5.0
        assert not pid_alive(proc.pid)
    finally:
        _cleanup(proc)


def test_stop_group_kills_and_the_grandchild_in_the_group_goes_too() -> None:
    proc, words = _start(SPAWNS_GRANDCHILD)
    grandchild = int(words[1])
    try:
        assert pid_alive(grandchild)
        assert os.getpgid(grandchild) == proc.pid  # in the leader's group
        code = stop_group(proc, signal_first=signal.SIGINT, timeout_s=0.3, whole_group=True)
        assert code == -signal.SIGKILL
        # the grandchild was killed with the group (reaped by whoever inherited it; a zombie counts as gone)
        assert wait_pids_gone([grandchild], timeout_s=5.0) == []
    finally:
        _cleanup(proc)
        kill_pids([grandchild], 0.0)


def test_signal_to_the_leader_only_does_not_reach_the_group() -> None:
    proc, words = _start(LEADER_ONLY)
    grandchild = int(words[1])
    try:
        assert stop_group(proc, signal_first=signal.SIGINT, timeout_s=10.0, whole_group=False) == 0
        assert pid_alive(grandchild)  # the leader alone got SIGINT (as sim-vehicle does)
        assert kill_pids([grandchild], 0.0) == [grandchild]
        assert wait_pids_gone([grandchild], timeout_s=5.0) == []
    finally:
        _cleanup(proc)
        kill_pids([grandchild], 0.0)


def test_signal_group_on_an_exited_process_is_no_error() -> None:
    proc = start_group([sys.executable, "-c", "pass"])
    assert proc.wait(timeout=10) == 0
    assert signal_group(proc, signal.SIGINT) is False
    assert signal_group(proc, signal.SIGINT, whole_group=False) is False
    assert stop_group(proc, signal_first=None, timeout_s=0.0) == 0
    assert kill_group(proc) == 0


def test_pid_alive_counts_a_zombie_as_gone() -> None:
    assert pid_alive(os.getpid())
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        deadline = time.monotonic() + 10.0
        while psutil.Process(proc.pid).status() != psutil.STATUS_ZOMBIE:  # exited, not reaped by us yet
            assert time.monotonic() < deadline, "the child did not exit"
            time.sleep(0.01)
        assert not pid_alive(proc.pid)
    finally:
        proc.wait(timeout=10)
    assert not pid_alive(proc.pid)  # reaped: no such process


def test_kill_pids_waits_for_the_ones_that_go_and_kills_the_rest() -> None:
    stubborn, _ = _start(IGNORES)
    going, _ = _start(EXITS_ON_SIGINT)
    try:
        going.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        killed = kill_pids([stubborn.pid, going.pid], wait_s=0.5)
        assert killed == [stubborn.pid]
        assert time.monotonic() - t0 < 5.0
        assert stubborn.wait(timeout=5) == -signal.SIGKILL
        assert going.wait(timeout=5) == 3
    finally:
        _cleanup(stubborn)
        _cleanup(going)
