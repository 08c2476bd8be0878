"""MAVLink verbs the integration tests build on (raw pymavlink, as ArduPilot's autotest builds
every test from reusable verbs): start an autopilot and connect, send a command, watch the
message stream, wait for a message, upload and download a mission.

Tests that fly through the project's own client use ``gcs_tools.api`` instead; these verbs are
for tests that must see the bytes a plain pymavlink ground station would (no retries, no
convenience). Every wait is bounded; a failed wait raises ``AssertionError`` with the vehicle's
STATUSTEXTs so far.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from helpers.processes import ManagedProcess, ProcessManager, free_tcp_port, port_open, wait_until  # noqa: E402

mavlink = mavutil.mavlink

#: The vehicle's MAVLink ids (instance 0).
TARGET_SYSTEM = 1
TARGET_COMPONENT = 1


def connect_tcp(port: int, timeout_s: float = 10.0) -> Any:
    """A pymavlink connection to ``tcp:127.0.0.1:port`` (GCS ids 255/190), after a HEARTBEAT."""
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
    assert m.wait_heartbeat(timeout=timeout_s) is not None, f"no HEARTBEAT on tcp port {port}"
    return m


def start_autopilot(processes: ProcessManager, zenoh_endpoint: str, *extra: str, scenario: str = "ground-start",
                    name: str = "autopilot") -> tuple[ManagedProcess, Any, int]:
    """``python -m autopilot`` connected to the plant at ``zenoh_endpoint`` with a ``tcpin``
    MAVLink endpoint on a free port; returns (process, connected pymavlink link, port)."""
    port = free_tcp_port()
    ap = processes.start(name, ["-m", "autopilot", "--scenario", scenario, "--connect", zenoh_endpoint,
                                "--mavlink", f"tcpin:127.0.0.1:{port}", *extra])
    wait_until(lambda: port_open(port) or ap.poll() is not None, 30, message="autopilot MAVLink port")
    assert ap.poll() is None, ap.output()
    return ap, connect_tcp(port), port


def gcs_heartbeat(m: Any) -> None:
    """One ground-station HEARTBEAT (MAV_TYPE_GCS)."""
    m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def command(m: Any, cmd: int, *params: float, timeout: float = 5.0) -> Any:
    """COMMAND_LONG (confirmation 0, up to 7 params) to the vehicle; its COMMAND_ACK or None."""
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(TARGET_SYSTEM, TARGET_COMPONENT, cmd, 0, *p)
    return m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout, condition=f"COMMAND_ACK.command=={cmd}")


class Watch:
    """Reads every message of a link: keeps the STATUSTEXTs (``texts``), optionally sends a GCS
    HEARTBEAT every 0.5 s (``heartbeat``), and passes every message to :meth:`note` (override
    it to collect more)."""

    def __init__(self, m: Any, heartbeat: bool = False, texts: list[str] | None = None) -> None:
        self.m = m
        self.heartbeat = heartbeat
        self.texts: list[str] = [] if texts is None else texts
        self._last_hb = 0.0

    def note(self, msg: Any) -> None:
        """Called with every message read (after the STATUSTEXT bookkeeping)."""

    def wait(self, mtype: str, pred: Callable[[Any], bool], timeout: float) -> Any:
        """The first ``mtype`` message for which ``pred`` holds, within ``timeout`` s."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.heartbeat and time.time() - self._last_hb > 0.5:
                gcs_heartbeat(self.m)
                self._last_hb = time.time()
            msg = self.m.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            self.note(msg)
            if msg.get_type() == mtype and pred(msg):
                return msg
        raise AssertionError(f"no {mtype} matching within {timeout} s; texts {self.texts}")


def wait_msg(m: Any, mtype: str, pred: Callable[[Any], bool], timeout: float, texts: list[str] | None = None,
             heartbeat: bool = False) -> Any:
    """:meth:`Watch.wait` in one call; STATUSTEXTs are appended to ``texts`` if given."""
    return Watch(m, heartbeat, texts).wait(mtype, pred, timeout)


def upload_items(m: Any, items: list[tuple], timeout: float = 5.0) -> int:
    """Mission upload as a plain ground station does it: MISSION_COUNT, then every requested
    MISSION_ITEM_INT (``items[seq]`` = the message's fields from seq to z); the MISSION_ACK type."""
    m.mav.mission_count_send(TARGET_SYSTEM, TARGET_COMPONENT, len(items), 0)
    while True:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=timeout)
        assert msg is not None, "no MISSION_REQUEST_INT / MISSION_ACK during the upload"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        m.mav.mission_item_int_send(TARGET_SYSTEM, TARGET_COMPONENT, *items[msg.seq], 0)


def download_items(m: Any, timeout: float = 3.0) -> list:
    """The stored mission's MISSION_ITEM_INT messages (request list, each item, final ACK)."""
    m.mav.mission_request_list_send(TARGET_SYSTEM, TARGET_COMPONENT, 0)
    count = m.recv_match(type="MISSION_COUNT", blocking=True, timeout=timeout)
    assert count is not None, "no MISSION_COUNT"
    got = []
    for seq in range(count.count):
        m.mav.mission_request_int_send(TARGET_SYSTEM, TARGET_COMPONENT, seq, 0)
        item = m.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=timeout)
        assert item is not None, f"no MISSION_ITEM_INT {seq}"
        got.append(item)
    m.mav.mission_ack_send(TARGET_SYSTEM, TARGET_COMPONENT, 0, 0)
    return got
