"""Start project processes for tests: free ports, captured logs, time bounds, guaranteed cleanup.

Usage (with the ``processes`` fixture from ``tests/conftest.py``)::

    def test_x(processes, tmp_path):
        port = free_tcp_port()
        sitl = processes.start("sitl", ["-m", "sitl", "--lockstep", "--listen", f"tcp/127.0.0.1:{port}"])
        sitl.wait_for_log("plant epoch", timeout=10)
        ...
        assert sitl.stop(timeout=1.0) == 0

Every process gets its own process group and ``OPENBLAS_NUM_THREADS=1``; stdout and stderr go
to files in the test's temporary directory (no pipe can fill up and block the child), and the
fixture kills whatever is still running at the end of the test.
"""

from __future__ import annotations

import os
import re
import signal as _signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from sitl.process_group import kill_group, start_group, stop_group

REPO_ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, 0))
        return s.getsockname()[1]


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    """True if a TCP server accepts connections on ``host:port``."""
    try:
        socket.create_connection((host, port), timeout=0.2).close()
        return True
    except OSError:
        return False


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float, interval: float = 0.01, message: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value (returned) or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {message}")
        time.sleep(interval)


class ManagedProcess:
    """A child process with logs in files and bounded stop/wait helpers."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict | None = None,
                 cwd: Path | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f"{name}.stdout.log"
        self.stderr_path = log_dir / f"{name}.stderr.log"
        full_env = dict(os.environ)
        full_env.setdefault("OPENBLAS_NUM_THREADS", "1")
        full_env["PYTHONUNBUFFERED"] = "1"
        full_env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), full_env.get("PYTHONPATH")]))
        if env:
            full_env.update(env)
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        self.started_at = time.monotonic()
        self.proc = start_group(self.argv, stdout=self._out, stderr=self._err, env=full_env, cwd=cwd or REPO_ROOT)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def running(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        self._err.flush()
        return self.stderr_path.read_text(errors="replace")

    def stdout(self) -> str:
        self._out.flush()
        return self.stdout_path.read_text(errors="replace")

    def output(self) -> str:
        """stdout and stderr (for assertion messages)."""
        return f"--- {self.name} stdout ---\n{self.stdout()}\n--- {self.name} stderr ---\n{self.stderr()}"

    def wait_for_log(self, pattern: str, timeout: float = 10.0, stream: str = "stderr") -> re.Match:
        """Wait until ``pattern`` (regex) appears in the process's stderr (or stdout)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            text = self.stderr() if stream == "stderr" else self.stdout()
            m = rx.search(text)
            if m:
                return m
            if not self.running():
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode} before logging "
                                   f"{pattern!r}\n{self.output()}")
            if time.monotonic() >= deadline:
                raise TimeoutError(f"{self.name}: no {pattern!r} within {timeout:.1f} s\n{self.output()}")
            time.sleep(0.02)

    def wait(self, timeout: float) -> int:
        """Wait for exit at most ``timeout`` s; raises TimeoutError (process left running)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{self.name} still running after {timeout:.1f} s\n{self.output()}") from None

    def send_signal(self, sig: int = _signal.SIGTERM) -> None:
        if self.running():
            self.proc.send_signal(sig)

    def stop(self, timeout: float = 5.0, sig: int = _signal.SIGTERM) -> int:
        """Send ``sig`` and wait for exit (``timeout`` s); if it does not exit in time, kill the
        process group and raise TimeoutError."""
        killed = []
        code = stop_group(self.proc, signal_first=sig, timeout_s=timeout, whole_group=False,
                          on_kill=lambda: killed.append(True))
        if killed:
            raise TimeoutError(f"{self.name} did not exit within {timeout:.1f} s of {sig!r}; killed\n"
                               f"{self.output()}")
        return code

    def kill(self) -> None:
        """Kill the process's whole group (children included), then reap it (at most 5 s)."""
        kill_group(self.proc)

    def close(self) -> None:
        self.kill()
        for fh in (self._out, self._err):
            if not fh.closed:
                fh.close()


class ProcessManager:
    """Starts :class:`ManagedProcess` es and cleans all of them up (the ``processes`` fixture)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.procs: list[ManagedProcess] = []

    def start(self, name: str, args: list[str], *, python: bool = True, env: dict | None = None,
              cwd: Path | None = None) -> ManagedProcess:
        """Start ``python args...`` (or ``args`` as is when ``python=False``)."""
        argv = [PYTHON, *args] if python else list(args)
        p = ManagedProcess(name, argv, self.log_dir, env=env, cwd=cwd)
        self.procs.append(p)
        return p

    def start_sitl(self, *args: str, port: int | None = None, name: str = "sitl",
                   env: dict | None = None) -> tuple[ManagedProcess, str]:
        """Start ``python -m sitl ARGS --listen tcp/127.0.0.1:<free port>``; returns (process, endpoint)."""
        port = port or free_tcp_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        p = self.start(name, ["-m", "sitl", *args, "--listen", endpoint], env=env)
        return p, endpoint

    def cleanup(self) -> None:
        for p in reversed(self.procs):
            p.close()
        self.procs.clear()

    def __enter__(self) -> "ProcessManager":
        return self

    def __exit__(self, *exc) -> None:
        self.cleanup()
