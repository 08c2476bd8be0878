"""MAVLink 2 signing against the real processes (``sitl`` lockstep + ``autopilot`` over zenoh on
free localhost ports, real pymavlink clients over TCP, the real ``gcs_tools.signing`` CLI and
MAVProxy's ``signing`` module).

With a key active, commands that would change the vehicle's state (COMMAND_LONG arm,
DO_SET_MODE GUIDED, PARAM_SET NAV_CRUISE_SPEED) are sent unsigned, signed with another key,
signed with a timestamp two minutes old, and replayed byte for byte after the same frames had
been accepted once: none is answered and the vehicle's state (HEARTBEAT armed flag and mode, the
parameter read back over a signed link) stays as it was; the same frames properly signed work.
SETUP_SIGNING is refused while armed and, with a key active, when unsigned. The key and the
timestamp survive an autopilot restart: frames signed before it are refused after it. An endpoint
configured allow-unsigned accepts unsigned traffic. The autopilot logs its signing counters when
it stops; the tests check them exactly (they are the figures docs/mavlink.md reports).

"None is answered" is decided on an event, not a waiting time: after the frames that must be
dropped, a properly signed marker request goes out on the same connection, and everything the
vehicle answered before the marker's reply is what it made of those frames (a link's frames are
handled in order and replies go out as they are produced).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.link import apply_signing, passphrase_to_key, signing_timestamp
from helpers.processes import PYTHON, ProcessManager, free_tcp_port, port_open, wait_until
from sitl.process_group import kill_group, start_group, stop_group

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

PASSPHRASE = "signing e2e passphrase"
KEY = passphrase_to_key(PASSPHRASE)
OTHER = passphrase_to_key("not the vehicle's key")
#: MAVProxy splits its command line at spaces: `signing setup` takes one word.
MP_PASSPHRASE = "mavproxy-e2e-secret"
MP_KEY = passphrase_to_key(MP_PASSPHRASE)
PARAM = "NAV_CRUISE_SPEED"
GUIDED, LOITER = 4, 5
#: Wall-clock bounds (s).
READY_LIMIT_S = 90.0
MARKER_LIMIT_S = 20.0  # bound of the wait for the marker's reply (an event, normally milliseconds)
#: The marker request after frames that must be dropped: another parameter than PARAM.
MARKER_PARAM = "FS_FENCE_ALT"


# ---- processes ----------------------------------------------------------------------------------
def _start_autopilot(processes: ProcessManager, zenoh_ep: str, state_dir: Path, ports: list[int], *extra: str,
                     name: str = "autopilot"):
    # no idle auto-disarm: the test keeps the vehicle armed on the ground while SETUP_SIGNING is
    # tried (10 s of simulated time pass quickly in unpaced lockstep)
    args = ["-m", "autopilot", "--scenario", "ground-start", "--connect", zenoh_ep, "--state-dir", str(state_dir),
            "--set", "failsafe.auto_disarm_idle_s=0"]
    for p in ports:
        args += ["--mavlink", f"tcpin:127.0.0.1:{p}"]
    ap = processes.start(name, args + list(extra))
    wait_until(lambda: all(port_open(p) for p in ports) or ap.poll() is not None, 60, message="autopilot MAVLink ports")
    assert ap.poll() is None, ap.output()
    return ap


def _conn(port: int, key: bytes | None = None, link_id: int = 0, sysid: int = 255):
    """A pymavlink client on the vehicle's tcpin port, signing with ``key`` (None: unsigned; an
    unsigned client still reads the vehicle's signed frames, pymavlink checks nothing then)."""
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=sysid, source_component=190)
    if key is not None:
        apply_signing(m, key, link_id=link_id)
    assert m.wait_heartbeat(timeout=20) is not None, f"no HEARTBEAT on port {port}"
    return m


#: Every STATUSTEXT any client of the test read (the vehicle sends them on every link).
TEXTS: list[str] = []


def _drain(m) -> None:
    while (msg := m.recv_match(blocking=False)) is not None:
        if msg.get_type() == "STATUSTEXT":
            TEXTS.append(msg.text)


def _next(m, mtype: str, pred=lambda msg: True, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            TEXTS.append(msg.text)
        if msg.get_type() == mtype and pred(msg):
            return msg
    raise AssertionError(f"no {mtype} within {timeout} s (texts {TEXTS[-10:]})")


def _state(s) -> tuple[bool, int, float]:
    """(armed, custom_mode, NAV_CRUISE_SPEED) as the vehicle reports them now, over the signed
    link ``s`` (fresh messages only)."""
    _drain(s)
    hb = _next(s, "HEARTBEAT", lambda h: h.get_srcComponent() == 1 and h.type != mavlink.MAV_TYPE_GCS)
    s.mav.param_request_read_send(1, 1, PARAM.encode(), -1)
    pv = _next(s, "PARAM_VALUE", lambda p: p.param_id == PARAM, 5.0)
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), int(hb.custom_mode), round(pv.param_value, 3)


def _packer(key: bytes | None, link_id: int, ts: int | None = None) -> mavlink.MAVLink:
    """A MAVLink packer (system 255) whose frames go out through any socket: the signing stream
    is the (link id, system, component) inside the frame, not the socket."""
    p = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        p.signing.secret_key = key
        p.signing.sign_outgoing = True
        p.signing.link_id = link_id
        p.signing.timestamp = signing_timestamp() if ts is None else ts
    return p


def _attempts(p: mavlink.MAVLink, speed: float = 2.5) -> dict[str, bytes]:
    """The three state-changing frames: PARAM_SET, DO_SET_MODE GUIDED, arm."""
    return {
        "param": p.param_set_encode(1, 1, PARAM.encode(), speed, mavlink.MAV_PARAM_TYPE_REAL32).pack(p),
        "mode": p.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0).pack(p),
        "arm": p.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(p),
    }


def _answers_before_marker(u, s) -> list:
    """Write a marker (PARAM_REQUEST_READ of MARKER_PARAM, signed by the legitimate ground
    station ``s``'s stream: the stream is inside the frame, not the socket) on ``u``; return the
    COMMAND_ACKs and PARAM PARAM_VALUEs ``u`` received before the marker's reply. The vehicle
    handles a link's frames in order, so those are all its answers to what ``u`` sent before."""
    u.write(s.mav.param_request_read_encode(1, 1, MARKER_PARAM.encode(), -1).pack(s.mav))
    out = []
    deadline = time.monotonic() + MARKER_LIMIT_S
    while True:
        assert time.monotonic() < deadline, f"no reply to the marker within {MARKER_LIMIT_S} s (texts {TEXTS[-10:]})"
        msg = u.recv_match(type=["COMMAND_ACK", "PARAM_VALUE"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "PARAM_VALUE" and msg.param_id == MARKER_PARAM:
            return out
        if msg.get_type() == "COMMAND_ACK" or msg.param_id == PARAM:
            out.append(msg)


def _send_dropped(u, frames: list[bytes], s, before: tuple[bool, int, float]) -> None:
    """Send ``frames`` through ``u``; none may be answered and the state must not change."""
    _drain(u)
    for f in frames:
        u.write(f)
    got = _answers_before_marker(u, s)
    assert got == [], f"dropped frames were answered: {got}"
    assert _state(s) == before


def _counters(output: str) -> dict[str, int]:
    m = re.findall(r"MAVLink signing counters: accepted (\d+) signed, (\d+) unsigned allowed; dropped (\d+) unsigned, "
                   r"(\d+) bad signature, (\d+) replayed, (\d+) stale; SETUP_SIGNING (\d+) accepted, (\d+) refused", output)
    assert m, f"no signing counters in the autopilot's log\n{output[-3000:]}"
    keys = ("accepted_signed", "accepted_unsigned", "unsigned", "bad_signature", "replay", "stale",
            "setup_accepted", "setup_refused")
    return dict(zip(keys, map(int, m[-1])))


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]), MAVLINK20="1")
    return subprocess.run([PYTHON, "-m", "gcs_tools.signing", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def _wait_ready(s) -> None:
    _next(s, "SYS_STATUS", lambda st: st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK,
          READY_LIMIT_S)


# ---- the test ---------------------------------------------------------------------------------
def test_signing_drops_forged_replayed_unsigned_and_stale_and_survives_a_restart(processes, tmp_path) -> None:
    state_dir = tmp_path / "state"
    store = state_dir / "mavlink-signing-0.json"
    sitl, zenoh_ep = processes.start_sitl("--lockstep", "--scenario", "ground-start")
    port = free_tcp_port()
    ap = _start_autopilot(processes, zenoh_ep, state_dir, [port])
    assert not store.exists()  # signing off: nothing written

    # provision with the project's CLI (SETUP_SIGNING, unsigned: no key yet)
    r = _cli("--connect", f"tcp:127.0.0.1:{port}", "setup", "--passphrase", PASSPHRASE)
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads(store.read_text())["secret_key"] == KEY.hex()
    assert KEY.hex() not in ap.output()  # never logged

    s = _conn(port, KEY, link_id=1)  # the legitimate, signed ground station
    u = _conn(port)  # a socket for raw frames (reads the vehicle's signed frames unchecked)
    TEXTS.clear()
    _wait_ready(s)
    before = _state(s)
    assert before == (False, LOITER, 1.0)

    # 1. unsigned, wrongly signed and stale-timestamp frames: dropped, nothing changes
    _send_dropped(u, list(_attempts(_packer(None, 0)).values()), s, before)
    _send_dropped(u, list(_attempts(_packer(OTHER, 2)).values()), s, before)
    stale_ts = signing_timestamp() - 120 * 100_000  # two minutes old, on a stream not seen yet
    _send_dropped(u, list(_attempts(_packer(KEY, 9, stale_ts)).values()), s, before)
    # reported: a STATUSTEXT at the first drop of each reason (then rate-limited)
    wait_until(lambda: _drain(s) or sum(t.startswith("Signing: dropped") for t in TEXTS) >= 3, 10.0,
               message="the drop STATUSTEXTs")

    # 2. the same commands properly signed work; the frames are kept for the replay
    good = _attempts(_packer(KEY, 7))
    _drain(u)
    u.write(good["param"])
    _next(u, "PARAM_VALUE", lambda p: p.param_id == PARAM and abs(p.param_value - 2.5) < 1e-6, 5.0)
    u.write(good["mode"])
    ack = _next(u, "COMMAND_ACK", lambda a: a.command == mavlink.MAV_CMD_DO_SET_MODE, 5.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    u.write(good["arm"])
    ack = _next(u, "COMMAND_ACK", lambda a: a.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 5.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, TEXTS
    assert _state(s)[:2] == (True, GUIDED)

    # 3. SETUP_SIGNING while armed: refused even signed; the key stays
    _drain(s)
    s.mav.setup_signing_send(1, 1, list(OTHER), signing_timestamp())
    _next(s, "STATUSTEXT", lambda t: "Signing setup refused: vehicle armed" in t.text, 5.0)
    assert json.loads(store.read_text())["secret_key"] == KEY.hex()
    s.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    _next(s, "COMMAND_ACK", lambda a: a.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
          and a.result == mavlink.MAV_RESULT_ACCEPTED, 5.0)
    s.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
    _next(s, "COMMAND_ACK", lambda a: a.command == mavlink.MAV_CMD_DO_SET_MODE
          and a.result == mavlink.MAV_RESULT_ACCEPTED, 5.0)
    s.mav.param_set_send(1, 1, PARAM.encode(), 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    _next(s, "PARAM_VALUE", lambda p: p.param_id == PARAM and abs(p.param_value - 1.0) < 1e-6, 5.0)
    assert _state(s) == before

    # 4. the accepted frames replayed byte for byte: dropped
    _send_dropped(u, list(good.values()), s, before)

    # 5. SETUP_SIGNING unsigned with a key active: dropped; the key stays
    pu = _packer(None, 0)
    u.write(pu.setup_signing_encode(1, 1, [0] * 32, 0).pack(pu))  # would remove signing
    assert _answers_before_marker(u, s) == []   # handled (dropped) by now
    assert json.loads(store.read_text())["secret_key"] == KEY.hex()
    assert _state(s) == before  # s still understood: the vehicle still signs with KEY

    s.close()
    u.close()
    assert ap.stop(timeout=15.0) == 0, ap.output()
    c1 = _counters(ap.output())
    assert {k: c1[k] for k in ("unsigned", "bad_signature", "replay", "stale", "setup_accepted", "setup_refused")} == {
        "unsigned": 4, "bad_signature": 3, "replay": 3, "stale": 3, "setup_accepted": 1, "setup_refused": 1}, c1
    stored = json.loads(store.read_text())
    assert stored["secret_key"] == KEY.hex()

    # ---- restart: the key and the timestamp survive; one endpoint allows unsigned ----------
    p1, p2 = free_tcp_port(), free_tcp_port()
    while p2 == p1:  # pragma: no cover - unlikely
        p2 = free_tcp_port()
    ap2 = _start_autopilot(processes, zenoh_ep, state_dir, [p1, p2],
                           "--set", f"mavlink.signing.allow_unsigned=tcpin:127.0.0.1:{p2}", name="autopilot2")
    s = _conn(p1, KEY, link_id=1)  # only frames signed with KEY are read here: the key survived
    u = _conn(p1)
    _wait_ready(s)
    assert _state(s) == before
    # frames signed before the restart (their timestamps are within the minute, but older than
    # the stored timestamp) are refused after it: the replayed set and one crafted frame
    _send_dropped(u, list(good.values()), s, before)
    old = _packer(KEY, 11, int(stored["timestamp"]) - 1)
    _send_dropped(u, [_attempts(old)["param"]], s, before)
    _send_dropped(u, [_attempts(_packer(None, 0))["param"]], s, before)  # unsigned still dropped
    # signed ones work after the restart
    s.mav.param_set_send(1, 1, PARAM.encode(), 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    _next(s, "PARAM_VALUE", lambda p: p.param_id == PARAM and abs(p.param_value - 3.0) < 1e-6, 5.0)
    # the allow-unsigned endpoint: an unsigned PARAM_SET works, an unsigned SETUP_SIGNING is refused
    a = _conn(p2)
    a.mav.param_set_send(1, 1, PARAM.encode(), 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    _next(a, "PARAM_VALUE", lambda p: p.param_id == PARAM and abs(p.param_value - 1.0) < 1e-6, 5.0)
    a.mav.setup_signing_send(1, 1, [0] * 32, 0)
    _next(a, "STATUSTEXT", lambda t: "Signing setup refused: not signed" in t.text, 5.0)
    assert _state(s) == before
    a.close()
    # remove signing with the CLI (signed with the current key): unsigned works again
    r = _cli("--connect", f"tcp:127.0.0.1:{p1}", "--signing-passphrase", PASSPHRASE, "remove")
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads(store.read_text())["secret_key"] is None
    _drain(u)
    u.mav.param_set_send(1, 1, PARAM.encode(), 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
    _next(u, "PARAM_VALUE", lambda p: p.param_id == PARAM and abs(p.param_value - 2.0) < 1e-6, 5.0)
    s.close()
    u.close()
    assert ap2.stop(timeout=15.0) == 0, ap2.output()
    c2 = _counters(ap2.output())
    assert {k: c2[k] for k in ("accepted_unsigned", "unsigned", "bad_signature", "replay", "stale",
                                "setup_accepted", "setup_refused")} == {
        "accepted_unsigned": 2, "unsigned": 1, "bad_signature": 0, "replay": 0, "stale": 4,
        "setup_accepted": 1, "setup_refused": 1}, c2
    print(f"\nsigning counters before the restart: {c1}\nafter the restart: {c2}")


# ---- MAVProxy ---------------------------------------------------------------------------------
def _mavproxy_command() -> list[str]:
    try:
        import MAVProxy  # noqa: F401
        import serial  # noqa: F401  (MAVProxy imports pyserial at start)
    except ImportError as exc:
        pytest.skip(f"MAVProxy or pyserial cannot be imported here: {exc}")
    script = Path(sys.executable).parent / "mavproxy.py"
    return [sys.executable, str(script)] if script.exists() else [sys.executable, "-m", "MAVProxy.mavproxy"]


class _MavProxy:
    """``mavproxy.py`` driven through a stdin pipe (as a user types); output to a file."""

    def __init__(self, argv: list[str], work_dir: Path) -> None:
        work_dir.mkdir(parents=True, exist_ok=True)
        self.out_path = work_dir / "mavproxy.out"
        self._out = open(self.out_path, "wb")
        env = dict(os.environ, HOME=str(work_dir), MAVLINK20="1", PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        self.proc = start_group(argv, stdin=subprocess.PIPE, stdout=self._out, stderr=subprocess.STDOUT,
                                cwd=work_dir, env=env)

    def send(self, line: str) -> int:
        assert self.proc.poll() is None, f"MAVProxy exited\n{self.output()}"
        mark = len(self.output())
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()
        return mark

    def output(self) -> str:
        self._out.flush()
        return self.out_path.read_text(errors="replace")

    def wait_output(self, pattern: str, timeout_s: float, since: int = 0) -> None:
        deadline = time.monotonic() + timeout_s
        while not re.search(pattern, self.output()[since:]):
            assert self.proc.poll() is None, f"MAVProxy exited\n{self.output()}"
            assert time.monotonic() < deadline, f"MAVProxy: no {pattern!r}\n{self.output()[-3000:]}"
            time.sleep(0.1)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(b"exit\n")
                self.proc.stdin.close()
            except (OSError, ValueError):
                kill_group(self.proc)  # it cannot be told to exit
            else:
                stop_group(self.proc, signal_first=None, timeout_s=10.0)
        self._out.close()


def test_mavproxy_signing_module_against_the_vehicle(processes, tmp_path) -> None:
    cmd = _mavproxy_command()
    state_dir = tmp_path / "state"
    sitl, zenoh_ep = processes.start_sitl("--lockstep", "--scenario", "ground-start")
    port = free_tcp_port()
    ap = _start_autopilot(processes, zenoh_ep, state_dir, [port])
    mp = _MavProxy(cmd + [f"--master=tcp:127.0.0.1:{port}", f"--state-basedir={tmp_path / 'mp-state'}"],
                   tmp_path / "mavproxy")
    try:
        mp.wait_output(r"online system 1", 60.0)
        mark = mp.send(f"signing setup {MP_PASSPHRASE}")
        mp.wait_output(r"Setup signing key", 10.0, mark)
        wait_until(lambda: (state_dir / "mavlink-signing-0.json").exists(), 10.0, message="the vehicle's key store")
        assert json.loads((state_dir / "mavlink-signing-0.json").read_text())["secret_key"] == MP_KEY.hex()
        s = _conn(port, MP_KEY, link_id=1)  # checks the passphrase hash is MAVProxy's
        _wait_ready(s)
        assert _state(s) == (False, LOITER, 1.0)
        # MAVProxy's signed commands are accepted (its parameter list first: `param set` needs it;
        # the list is fetched over the signed link)
        mp.wait_output(r"Received \d+ parameters", 90.0)
        mp.send(f"param set {PARAM} 2.5")
        wait_until(lambda: _state(s)[2] == 2.5, 20.0, message="MAVProxy's PARAM_SET")
        mp.send("mode guided")
        wait_until(lambda: _state(s)[1] == GUIDED, 20.0, message="MAVProxy's mode change")
        # an unsigned client is not
        u = _conn(port)
        _send_dropped(u, [_attempts(_packer(None, 0), speed=3.0)["param"]], s, (False, GUIDED, 2.5))
        u.close()
        # MAVProxy's `signing remove` (signed with the key) switches signing off
        mark = mp.send("signing remove")
        mp.wait_output(r"Removed signing", 10.0, mark)
        wait_until(lambda: json.loads((state_dir / "mavlink-signing-0.json").read_text())["secret_key"] is None,
                   10.0, message="the key removed")
        s.close()
    finally:
        mp.close()
    assert ap.stop(timeout=15.0) == 0, ap.output()
    c = _counters(ap.output())
    assert c["unsigned"] == 1 and c["setup_accepted"] == 2 and c["bad_signature"] == 0, c
    print(f"\nsigning counters with MAVProxy: {c}")
