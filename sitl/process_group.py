"""Start and stop child processes, each in its own process group: the one place that does it.

Every process the launchers, the ground tools' main job, the benchmarks and the tests start runs
in a new session (:func:`start_group`), so a terminal's Ctrl-C reaches it only through its
parent, and the whole group (the child and whatever it started in its group) can be killed at
once. Stopping is always the same sequence (:func:`stop_group`): a first signal (to the leader
or to the whole group: ``sim-vehicle`` handles SIGINT itself and forwards the stop to its
children, which run in sessions of their own), a bounded wait, then SIGKILL to the whole group
and a bounded reap.

Processes that are not our children (``sim-vehicle``'s ``sitl`` and ``autopilot``, whose pids it
prints at start) are waited for and killed by pid: :func:`wait_pids_gone`, :func:`kill_pids`,
:func:`pid_alive` (a zombie counts as gone).

All durations are wall-clock seconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import psutil

#: Wall-clock bound (s) of the reap after SIGKILL (a killed process is normally gone at once).
KILL_WAIT_S = 5.0

_Stream = int | IO[Any] | None


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM if the parent dies (Linux prctl PR_SET_PDEATHSIG).

    A child in its own session is not reached by a signal to its parent's group, so a SIGKILLed
    parent would otherwise leave it running. A no-op where prctl is unavailable.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_group(argv: Sequence[str], *, env: Mapping[str, str] | None = None, cwd: str | Path | None = None,
                stdout: _Stream = None, stderr: _Stream = None, stdin: _Stream = subprocess.DEVNULL,
                text: bool = False, die_with_parent: bool = False) -> subprocess.Popen:
    """Start ``argv`` as the leader of a new session and process group (``start_new_session``).

    ``stdin``/``stdout``/``stderr`` as for :class:`subprocess.Popen` (stdin defaults to
    ``/dev/null``: a child in its own session has no business reading the terminal). ``text``:
    text-mode pipes. ``die_with_parent``: the child gets SIGTERM when this process dies (Linux
    PR_SET_PDEATHSIG; a SIGKILLed parent would otherwise leave a child in its own session running).
    """
    return subprocess.Popen(list(argv), env=None if env is None else dict(env),
                            cwd=None if cwd is None else str(cwd), stdin=stdin, stdout=stdout, stderr=stderr,
                            text=text, start_new_session=True,
                            preexec_fn=_die_with_parent if die_with_parent else None)


def signal_group(proc: subprocess.Popen, sig: int, *, whole_group: bool = True) -> bool:
    """Send ``sig`` to ``proc``'s process group (``whole_group``) or to ``proc`` alone, if it is
    still running; True if a signal was sent. A process that is already gone is no error."""
    if proc.poll() is not None:
        return False
    try:
        if whole_group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except ProcessLookupError:
        return False
    return True


def _reap(proc: subprocess.Popen, wait_s: float | None) -> int | None:
    try:
        return proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:  # pragma: no cover - a SIGKILLed process stuck in the kernel
        return None


def kill_group(proc: subprocess.Popen, *, wait_s: float | None = KILL_WAIT_S) -> int | None:
    """SIGKILL ``proc``'s whole process group (``proc`` alone if the group cannot be signalled)
    if ``proc`` is still running, then reap it for at most ``wait_s`` s (None: no bound).
    Returns the exit code (None if it was not reaped in time)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            try:
                proc.kill()
            except ProcessLookupError:  # pragma: no cover - reaped meanwhile
                pass
    return _reap(proc, wait_s)


def stop_group(proc: subprocess.Popen, *, signal_first: int | None = signal.SIGINT, timeout_s: float = 10.0,
               whole_group: bool = True, kill_wait_s: float | None = KILL_WAIT_S,
               on_kill: Callable[[], None] | None = None) -> int | None:
    """Stop ``proc``: ``signal_first`` (to its group, or to ``proc`` alone without ``whole_group``;
    None: no signal, e.g. the process was told to stop otherwise), wait at most ``timeout_s`` s,
    then SIGKILL the whole group and reap it (at most ``kill_wait_s`` s; None: no bound).

    ``on_kill`` is called just before the SIGKILL (to report it). A process that has already
    exited is only reaped. Returns the exit code (negative: killed by that signal; None if it
    could not be reaped in time).
    """
    if proc.poll() is not None:
        return proc.returncode
    if signal_first is not None:
        signal_group(proc, signal_first, whole_group=whole_group)
    try:
        return proc.wait(timeout=max(0.0, timeout_s))
    except subprocess.TimeoutExpired:
        pass
    if on_kill is not None:
        on_kill()
    return kill_group(proc, wait_s=kill_wait_s)


def pid_alive(pid: int) -> bool:
    """True if process ``pid`` exists and is not a zombie (exited, not reaped yet: counts as gone)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:  # includes psutil.ZombieProcess
        return False
    except psutil.AccessDenied:  # pragma: no cover - not ours, but it exists
        return True


def wait_pids_gone(pids: Iterable[int], timeout_s: float, interval_s: float = 0.05) -> list[int]:
    """Wait at most ``timeout_s`` s (polling every ``interval_s`` s) for every process in ``pids``
    to be gone (:func:`pid_alive`); return those still alive."""
    deadline = time.monotonic() + timeout_s
    left = [p for p in pids if pid_alive(p)]
    while left and time.monotonic() < deadline:
        time.sleep(interval_s)
        left = [p for p in left if pid_alive(p)]
    return left


def kill_pids(pids: Iterable[int], wait_s: float) -> list[int]:
    """Wait at most ``wait_s`` s for ``pids`` (processes that are not our children, e.g. the ones
    a launcher started) to be gone, SIGKILL the rest; return the pids that had to be killed."""
    left = wait_pids_gone(pids, wait_s)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left
