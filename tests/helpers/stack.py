"""The whole stack for integration tests: ``sim-vehicle`` on free ports (:class:`SimVehicle`)
and the plant's truth log (:class:`Truth`).

Every stack a test starts is stoppable (:meth:`SimVehicle.stop` reaches sim-vehicle's children,
which run in their own sessions) and checked on the way out: clean exit, no child left, ports free.
"""

from __future__ import annotations

import csv
import signal
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from helpers.processes import ProcessManager, free_tcp_port, port_open, wait_until
from sitl.process_group import kill_pids, stop_group

#: Wall-clock bounds (s) of a stack's start (the numba kernels are compiled by setup, so a start
#: is a few seconds; two shared cores and a busy machine can make it much slower) and stop.
STACK_START_LIMIT_S = 60.0
STACK_STOP_LIMIT_S = 15.0
#: Wall-clock bounds (s) for sim-vehicle's children to be gone after it stopped, and for the
#: stack's TCP ports to be free (the kernel may need a moment after the last close).
CHILDREN_GONE_LIMIT_S = 5.0
PORTS_FREE_LIMIT_S = 5.0


def _tcp_port_in_use(port: int) -> bool:
    """True if something still listens on 127.0.0.1:port (bind fails even with SO_REUSEADDR,
    which ignores TIME_WAIT leftovers of closed connections)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
        return False


def busy_ports_after_stop(ports: list[int], timeout_s: float = PORTS_FREE_LIMIT_S) -> list[int]:
    """Wait at most ``timeout_s`` s for every port in ``ports`` to be free; return those still bound."""
    try:
        wait_until(lambda: not any(_tcp_port_in_use(p) for p in ports), timeout_s, interval=0.05,
                   message=f"ports {ports} to be free")
    except TimeoutError:
        return [p for p in ports if _tcp_port_in_use(p)]
    return []


def stop_sim_vehicle(proc: subprocess.Popen, child_pids: list[int]) -> tuple[int | None, list[int]]:
    """SIGINT sim-vehicle (it forwards the stop to its children, which run in their own sessions),
    SIGKILL its group after :data:`STACK_STOP_LIMIT_S`; then give its children
    :data:`CHILDREN_GONE_LIMIT_S` to be gone and SIGKILL the rest. Returns sim-vehicle's exit code
    (None if it had to be killed) and the children that had to be killed."""
    killed = []
    code = stop_group(proc, signal_first=signal.SIGINT, timeout_s=STACK_STOP_LIMIT_S, whole_group=False,
                      on_kill=lambda: killed.append(True))
    leftovers = kill_pids(child_pids, CHILDREN_GONE_LIMIT_S)
    return (None if killed else code), leftovers


class SimVehicle:
    """``sim-vehicle`` on free ports with its logs in ``log_dir``; always stoppable.

    sim-vehicle starts ``sitl`` and ``autopilot`` in their own sessions, so killing sim-vehicle's
    process group would not reach them: :meth:`stop` SIGINTs sim-vehicle (it forwards the stop),
    then kills whichever child is still alive by its pid (printed by sim-vehicle at start).
    """

    def __init__(self, manager: ProcessManager, log_dir: Path, scenario: str = "ground-start",
                 seed: int = 0, speedup: str = "max", name: str = "sim-vehicle",
                 overrides: tuple[str, ...] = (), extra_args: tuple[str, ...] = ()) -> None:
        self.log_dir = Path(log_dir)
        self.mavlink_port = free_tcp_port()
        self.zenoh_port = free_tcp_port()
        while self.zenoh_port == self.mavlink_port:  # pragma: no cover - unlikely
            self.zenoh_port = free_tcp_port()
        self.scenario = scenario
        args = ["-m", "sitl.sim_vehicle", "--scenario", scenario, "--speedup", speedup, "--seed", str(seed),
                "--mavlink", f"tcpin:127.0.0.1:{self.mavlink_port}",
                "--set", f"link.base_port={self.zenoh_port}", "--log", str(self.log_dir)]
        for item in overrides:
            args += ["--set", item]
        args += list(extra_args)
        self.proc = manager.start(name, args, env={"MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"})
        self.child_pids: list[int] = []
        self.stopped = False
        try:
            m = self.proc.wait_for_log(r"sitl pid (\d+), autopilot pid (\d+)", timeout=STACK_START_LIMIT_S,
                                       stream="stdout")
            self.child_pids = [int(m.group(1)), int(m.group(2))]
            wait_until(lambda: port_open(self.mavlink_port) or not self.proc.running(),
                       STACK_START_LIMIT_S, interval=0.1, message="the autopilot's MAVLink TCP port")
            assert self.proc.running(), f"sim-vehicle exited early\n{self.logs()}"
        except BaseException:
            self.stop(check=False)
            raise

    @property
    def connect_string(self) -> str:
        return f"tcp:127.0.0.1:{self.mavlink_port}"

    @property
    def truth_csv(self) -> Path:
        return self.log_dir / "truth.csv"

    def logs(self) -> str:
        parts = [self.proc.output()]
        for name in ("sitl.log", "autopilot.log"):
            p = self.log_dir / name
            if p.exists():
                parts.append(f"--- {name} (tail) ---\n" + "\n".join(p.read_text(errors="replace").splitlines()[-40:]))
        return "\n".join(parts)

    def stop(self, check: bool = True) -> int | None:
        """Stop everything; with ``check``, assert a clean exit, no child left, ports free."""
        if self.stopped:
            return self.proc.poll()
        self.stopped = True
        code, leftovers = stop_sim_vehicle(self.proc.proc, self.child_pids)
        if check:
            assert not leftovers, f"sim-vehicle left children {leftovers} running\n{self.logs()}"
            assert code == 0, f"sim-vehicle exited with {code}\n{self.logs()}"
            busy = busy_ports_after_stop([self.mavlink_port, self.zenoh_port])
            assert not busy, f"ports {busy} still bound after the stack stopped"
        return code


@dataclass
class Truth:
    """The plant's truth log: simulated time (s), ENU position (m), rotor speeds (rad/s)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    omega_rad_s: np.ndarray

    @classmethod
    def read(cls, path: Path) -> "Truth":
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert rows, f"{path} is empty"
        t = np.array([float(r["t_s"]) for r in rows])
        pos = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
        omega = np.array([[float(r[f"omega{i}_rad_s"]) for i in range(1, 5)] for r in rows])
        return cls(t, pos, omega)

    def spin_up_index(self) -> int:
        """First frame with a rotor turning (the frame after arming)."""
        spinning = np.nonzero(np.any(self.omega_rad_s > 0.0, axis=1))[0]
        assert len(spinning), "the rotors never turned"
        return int(spinning[0])
