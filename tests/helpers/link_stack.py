"""Plant-link deployments for the router and security tests: the router, a plant and an
autopilot started as separate processes (optionally in separate network namespaces), generated
certificates, and the flight the tests check (arm, take off to 2 m, hold).

Every process goes through a :class:`helpers.processes.ProcessManager` (killed at the end of the
test); every namespace through :class:`NetnsTopology` (deleted at the end, also on failure).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from helpers.mavlink_verbs import Watch, command, connect_tcp  # noqa: E402
from helpers.processes import PYTHON, ManagedProcess, ProcessManager, free_tcp_port, port_open, wait_until  # noqa: E402

TAKEOFF_M = 2.0
START_LIMIT_S = 90.0     # a process start on a loaded 2-core machine (numba cache load, imports)


# ---- certificates and configuration ---------------------------------------------------------

def make_certs(out: Path, instances: int = 2) -> Path:
    """``python -m sitl.certs --out OUT --instances N`` (the documented way); returns ``out``."""
    proc = subprocess.run([PYTHON, "-m", "sitl.certs", "--out", str(out), "--instances", str(instances)],
                          capture_output=True, text=True, timeout=60,
                          cwd=str(Path(__file__).resolve().parents[2]),
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def tls_overrides(certs: Path, access: bool = True, instances: int = 2) -> list[str]:
    """``--set`` arguments that turn on mutual TLS (and access control) with ``certs``."""
    sets = ["link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem", f"link.tls.cert={certs}/{{name}}.pem",
            f"link.tls.key={certs}/{{name}}.key"]
    if access:
        sets += ["link.access.enabled=true", f"link.access.instances={instances}"]
    return [a for s in sets for a in ("--set", s)]


# ---- processes ------------------------------------------------------------------------------

def _argv(netns: str | None, args: list[str]) -> tuple[list[str], bool]:
    if netns is None:
        return args, True
    return ["ip", "netns", "exec", netns, PYTHON, *args], False


def start_router(processes: ProcessManager, listen: str, *extra: str, netns: str | None = None,
                 name: str = "router") -> ManagedProcess:
    argv, py = _argv(netns, ["-m", "sitl.router", "--listen", listen, *extra])
    r = processes.start(name, argv, python=py)
    r.wait_for_log(r"router listening on", timeout=START_LIMIT_S, stream="stdout")
    return r


def start_sitl(processes: ProcessManager, *args: str, truth_log: Path | None = None, netns: str | None = None,
               name: str = "sitl") -> ManagedProcess:
    extra = ["--truth-log", str(truth_log)] if truth_log else []
    argv, py = _argv(netns, ["-m", "sitl", "--speedup", "max", *extra, *args])
    p = processes.start(name, argv, python=py)
    p.wait_for_log(r"plant epoch", timeout=START_LIMIT_S)
    return p


def start_autopilot(processes: ProcessManager, *args: str, mavlink_host: str = "127.0.0.1",
                    netns: str | None = None, name: str = "autopilot") -> tuple[ManagedProcess, Any]:
    """The autopilot (ground-start scenario, EKF) with a ``tcpin`` MAVLink endpoint on a free port
    of ``mavlink_host``; returns (process, a connected pymavlink link)."""
    port = free_tcp_port()
    argv, py = _argv(netns, ["-m", "autopilot", "--scenario", "ground-start",
                             "--mavlink", f"tcpin:{mavlink_host}:{port}", *args])
    ap = processes.start(name, argv, python=py)
    wait_until(lambda: port_open(port, mavlink_host) or ap.poll() is not None, START_LIMIT_S,
               interval=0.1, message="autopilot MAVLink port")
    assert ap.poll() is None, ap.output()
    m = _connect(mavlink_host, port)
    return ap, m


def _connect(host: str, port: int) -> Any:
    if host == "127.0.0.1":
        return connect_tcp(port)
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(f"tcp:{host}:{port}", source_system=255, source_component=190)
    assert m.wait_heartbeat(timeout=10) is not None, f"no HEARTBEAT on tcp {host}:{port}"
    return m


# ---- the flight -----------------------------------------------------------------------------

@dataclass
class Hover:
    """What the GCS saw of the hold at 2 m."""

    t0_ms: int
    t_end_ms: int
    min_alt_m: float
    max_alt_m: float
    texts: list[str] = field(default_factory=list)


def take_off_and_hold(m: Any, hold_s: float = 4.0) -> tuple[Watch, Hover]:
    """Pre-arm checks, GUIDED, arm, take off to 2 m and hold ``hold_s`` of simulated time (as a
    plain pymavlink GCS, every wait bounded); returns the watch (STATUSTEXTs) and the altitudes
    seen during the hold (LOCAL_POSITION_NED, the autopilot's estimate)."""
    w = Watch(m, heartbeat=True)
    w.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 120)
    m.set_mode("GUIDED")
    ack = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    ack = command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    w.wait("EXTENDED_SYS_STATE", lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 120)
    t0 = w.wait("LOCAL_POSITION_NED", lambda p: -p.z > TAKEOFF_M - 0.15, 120).time_boot_ms
    alts: list[float] = []

    def hold_done(p: Any) -> bool:
        alts.append(-p.z)
        return p.time_boot_ms - t0 > hold_s * 1000

    t_end = w.wait("LOCAL_POSITION_NED", hold_done, 120).time_boot_ms
    return w, Hover(t0, t_end, min(alts), max(alts), w.texts)


def check_truth_hover(truth_csv: Path, hover: Hover, tol_m: float = 0.3) -> float:
    """The plant's own truth log during the last 3 s of the hold: within ``tol_m`` of (0, 0, 2);
    returns the largest distance."""
    import numpy as np

    from helpers.stack import Truth

    t_hi = hover.t_end_ms / 1000.0
    wait_until(lambda: truth_csv.exists() and Truth.read(truth_csv).t_s[-1] >= t_hi, 30,
               interval=0.2, message="the truth log up to the end of the hold")
    tr = Truth.read(truth_csv)
    sel = (tr.t_s >= t_hi - 3.0) & (tr.t_s <= t_hi)
    assert sel.sum() > 0.9 * 3.0 * 250, f"{sel.sum()} truth rows in the checked window"
    dist = float(np.max(np.linalg.norm(tr.pos_m[sel] - np.array([0.0, 0.0, TAKEOFF_M]), axis=1)))
    assert dist < tol_m, f"hover: {dist:.3f} m from (0, 0, {TAKEOFF_M}) in the plant's truth"
    return dist


# ---- network namespaces ---------------------------------------------------------------------

def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here (None if they can): needs ``ip`` and the right
    to create a namespace (root or CAP_SYS_ADMIN); probed by creating and deleting one."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"mqs-probe-{uuid.uuid4().hex[:8]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip() or r.returncode}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=10)
    return None


class NetnsTopology:
    """Three network namespaces, ``router``, ``plant`` and ``autopilot``, and the test's own
    (root) namespace, joined by veth pairs with no forwarding anywhere::

        plant 10.R.1.2 ---- 10.R.1.1 router 10.R.2.1 ---- 10.R.2.2 autopilot 10.R.3.2 ---- 10.R.3.1 root

    so the plant and the autopilot reach each other only through the router's zenoh session
    (there is no IP path between their subnets), and the test reaches only the autopilot's
    MAVLink endpoint. :meth:`close` deletes everything (deleting a namespace removes its veths).
    """

    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ns = {role: f"mqs-{role[:2]}-{tag}" for role in ("router", "plant", "autopilot")}
        self._veth_root = f"mqs{tag}r"
        self.net = 100 + int(tag, 16) % 100   # 10.<net>.x.y, unlikely to clash with anything
        self.router_for_plant = f"10.{self.net}.1.1"
        self.router_for_autopilot = f"10.{self.net}.2.1"
        self.autopilot_for_root = f"10.{self.net}.3.2"
        self.plant_ip = f"10.{self.net}.1.2"
        self._created: list[str] = []
        try:
            self._build(tag)
        except BaseException:
            self.close()
            raise

    def _ip(self, *args: str, ns: str | None = None) -> None:
        argv = ["ip", *(["-n", ns] if ns else []), *args]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=10)
        assert r.returncode == 0, f"{' '.join(argv)}: {r.stderr}"

    def _build(self, tag: str) -> None:
        for ns in self.ns.values():
            self._ip("netns", "add", ns)
            self._created.append(ns)
            self._ip("link", "set", "lo", "up", ns=ns)
        r, p, a = self.ns["router"], self.ns["plant"], self.ns["autopilot"]
        n = self.net
        for (left_ns, left_ip), (right_ns, right_ip), sub in (
                ((r, f"10.{n}.1.1"), (p, f"10.{n}.1.2"), "p"),
                ((r, f"10.{n}.2.1"), (a, f"10.{n}.2.2"), "a")):
            lname, rname = f"mqs{tag}{sub}0", f"mqs{tag}{sub}1"
            self._ip("link", "add", lname, "netns", left_ns, "type", "veth", "peer", "name", rname, "netns", right_ns)
            for ns, dev, ip in ((left_ns, lname, left_ip), (right_ns, rname, right_ip)):
                self._ip("addr", "add", f"{ip}/24", "dev", dev, ns=ns)
                self._ip("link", "set", dev, "up", ns=ns)
        # root <-> autopilot, for the test's MAVLink connection only
        self._ip("link", "add", self._veth_root, "type", "veth", "peer", "name", f"mqs{tag}x1", "netns", a)
        self._created.append(f"dev:{self._veth_root}")
        self._ip("addr", "add", f"10.{n}.3.1/24", "dev", self._veth_root)
        self._ip("link", "set", self._veth_root, "up")
        self._ip("addr", "add", f"10.{n}.3.2/24", "dev", f"mqs{tag}x1", ns=a)
        self._ip("link", "set", f"mqs{tag}x1", "up", ns=a)

    def route_exists(self, ns_role: str, ip: str) -> bool:
        """True if the namespace of ``ns_role`` has a route to ``ip`` (``ip route get``)."""
        r = subprocess.run(["ip", "-n", self.ns[ns_role], "route", "get", ip], capture_output=True, timeout=10)
        return r.returncode == 0

    def close(self) -> None:
        for item in reversed(self._created):
            if item.startswith("dev:"):
                subprocess.run(["ip", "link", "del", item[4:]], capture_output=True, timeout=10)
            else:
                subprocess.run(["ip", "netns", "del", item], capture_output=True, timeout=10)
        self._created.clear()
