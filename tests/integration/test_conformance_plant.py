"""The real ``autopilot`` process flies ``tests/conformance/plant.py``, a plant written from
``docs/plant-link.md`` alone (its own struct codec, rigid body, rotor layout and lockstep; nothing
from ``sitl`` or ``autopilot.plant_link``). If the page leaves out or misstates something a
simulator author needs (rotor layout, mixer signs, frames, sensor timing, lockstep rules), this
flight fails.

A pymavlink client over TCP: wait for the pre-arm checks, GUIDED, arm, take off to 2 m, hold 6 s
of simulated time, LAND, disarm. Checked on the conformance plant's own state log (not on the
autopilot's estimate): during the last 4 s of the hold within 0.3 m of the hover point (0, 0, 2)
and level (tilt < 5 deg); after the landing resting on the ground near home with the rotors
stopped. Both processes must report no malformed message. Bounded time; every process is
stopped afterwards.
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from helpers.mavlink_verbs import Watch, command, start_autopilot
from helpers.processes import free_tcp_port, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(420)]

PLANT = Path(__file__).resolve().parents[1] / "conformance" / "plant.py"
TAKEOFF_M = 2.0
HOLD_S = 6.0            # simulated seconds at 2 m before LAND
CHECK_S = 4.0           # the last CHECK_S of the hold are checked
HOVER_TOL_M = 0.3
TILT_TOL_RAD = math.radians(5.0)


def _state_rows(path: Path) -> list[dict[str, float]]:
    rows = []
    with open(path) as fh:
        for r in csv.DictReader(fh):
            try:
                rows.append({k: float(v) for k, v in r.items()})
            except (TypeError, ValueError):  # a line still being written
                break
    return rows


def _tilt(r: dict[str, float]) -> float:
    return math.acos(max(-1.0, min(1.0, math.cos(r["phi"]) * math.cos(r["theta"]))))


def test_autopilot_flies_the_conformance_plant(processes, tmp_path) -> None:
    state_log = tmp_path / "conformance-state.csv"
    zenoh_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    plant = processes.start("conformance-plant", [str(PLANT), "--listen", zenoh_ep, "--state-log", str(state_log),
                                                  "--seed", "7"])
    plant.wait_for_log("listening on", timeout=30)
    ap, m, _ = start_autopilot(processes, zenoh_ep, "--estimator", "ekf", scenario="ground-start")
    w = Watch(m, heartbeat=True)

    # on the ground: the estimator aligns from the plant's IMU, position and heading
    w.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 90)
    m.set_mode("GUIDED")
    assert command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    ack = command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    w.wait("EXTENDED_SYS_STATE", lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 90)
    t0_ms = w.wait("LOCAL_POSITION_NED", lambda p: -p.z > TAKEOFF_M - 0.15, 90).time_boot_ms
    t_end_ms = w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t0_ms > HOLD_S * 1000, 120).time_boot_ms

    # the plant's own state over the last CHECK_S of the hold
    t_hi = t_end_ms / 1000.0
    t_lo = t_hi - CHECK_S
    wait_until(lambda: (r := _state_rows(state_log)) and r[-1]["t_s"] >= t_hi, 20,
               message="conformance plant state log up to the end of the hold")
    rows = [r for r in _state_rows(state_log) if t_lo <= r["t_s"] <= t_hi]
    assert len(rows) > 0.9 * CHECK_S * 250, f"{len(rows)} state rows in the hold window"
    dist = max(math.dist((r["x"], r["y"], r["z"]), (0.0, 0.0, TAKEOFF_M)) for r in rows)
    tilt = max(_tilt(r) for r in rows)
    assert dist < HOVER_TOL_M, f"hover: {dist:.3f} m from (0, 0, {TAKEOFF_M}) on the conformance plant"
    assert tilt < TILT_TOL_RAD, f"hover: tilt {math.degrees(tilt):.1f} deg on the conformance plant"

    # land and disarm
    m.set_mode("LAND")
    w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS
           and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 150)
    t_dis_ms = w.wait("LOCAL_POSITION_NED", lambda p: True, 10).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t_dis_ms > 1000, 30)
    assert ap.poll() is None and plant.poll() is None, ap.output() + plant.output()
    assert ap.stop(timeout=15) == 0, ap.output()
    assert plant.stop(timeout=15) == 0, plant.output()

    final = _state_rows(state_log)[-1]
    assert final["on_ground"] == 1.0 and final["z"] == 0.0, final
    assert math.hypot(final["x"], final["y"]) < HOVER_TOL_M, final
    assert max(final[f"om{i}"] for i in range(1, 5)) < 1.0, "rotors still spinning after the disarm"
    assert "Landed" in w.texts and any("Disarmed" in t for t in w.texts), w.texts

    # the link stayed clean: nothing malformed either way, nothing of the plant's ignored as stale
    assert "malformed" not in ap.stderr(), ap.stderr()[-4000:]
    summary = plant.stderr().strip().splitlines()[-1]
    assert "malformed=0" in summary and "stopped at frame" in summary, plant.stderr()[-4000:]
    print(f"hover on the conformance plant: max {dist:.3f} m from the hover point, max tilt "
          f"{math.degrees(tilt):.2f} deg; {summary}")


# ---- the other direction: the real sitl, probed with the page's byte layouts ------------------


def _load_page_codec():
    import importlib.util

    spec = importlib.util.spec_from_file_location("conformance_plant", PLANT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.timeout(120)
def test_sitl_speaks_the_page(processes) -> None:
    """Lockstep rules of the page on the real ``sitl``, with a peer that packs bytes from the
    page's tables (the conformance plant's structs) and uses zenoh directly: re-sends repeat the
    SENSORS bytes without TRUTH, HELLO brings SENSORS and CLOCK, an answer advances exactly one
    frame (TRUTH follows, same frame and t_us), duplicate / future / wrong-epoch answers and a
    malformed command change nothing and are counted in CLOCK, 50 Hz fixes come in every 5th
    frame stamped with the frame time, RESET starts frame 0 with a new epoch."""
    import json
    import queue as _queue

    import zenoh

    pc = _load_page_codec()
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "ground-start", "--set", "link.lockstep_resend_s=0.2")
    sitl.wait_for_log("plant epoch", timeout=30)
    got: _queue.Queue = _queue.Queue()
    cfg = {"mode": "peer", "connect": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
           "transport": {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    try:
        for key in ("sensors", "truth", "clock"):
            session.declare_subscriber(f"quad/0/{key}", lambda s, k=key: got.put((k, s.payload.to_bytes())))
        pub = session.declare_publisher("quad/0/command", express=True)
        my_epoch = 0x1234ABCD

        def next_msg(kind: str, timeout: float = 5.0, skip=()):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                try:
                    k, data = got.get(timeout=0.05)
                except _queue.Empty:
                    continue
                if k == kind:
                    return data
                assert k in skip, f"unexpected {k} message while waiting for {kind}"
            raise AssertionError(f"no {kind} within {timeout} s")

        def command(plant_epoch: int, frame: int, omega=(0.0,) * 4, flags: int = 0, version: int = 2) -> None:
            pub.put(pc.COMMAND.pack(pc.MAGIC, version, pc.T_COMMAND, 0, 72, 0, my_epoch, plant_epoch, flags, frame,
                                    frame * 4000, *omega))

        def sensors(data: bytes):
            v = pc.SENSORS.unpack(data)
            assert v[:6] == (pc.MAGIC, 2, pc.T_SENSORS, 0, 160, 0) and len(data) == 160
            return v  # v[6] epoch, v[7] frame, v[8] t_us, v[9] present, v[11] imu t_us, v[18] position t_us

        # frame 0 re-sent every 0.2 s, the same bytes each time, never with a TRUTH
        first = next_msg("sensors", 10, skip=("clock",))
        again = next_msg("sensors", 1.0, skip=("clock",))
        assert again == first
        s0 = sensors(first)
        epoch, frame, t_us, present = s0[6], s0[7], s0[8], s0[9]
        assert epoch != 0 and frame == 0 and t_us == 0 and s0[11] == 0
        assert present == pc.HAS_POSITION | pc.HAS_HEADING and s0[18] == 0 and s0[22] == 0
        assert abs(s0[17] - 9.81) < 0.5, "at rest the accelerometer reads (0, 0, +g)"
        # HELLO: the same frame again at once (the plant says so in its log: not the periodic
        # re-send), and a CLOCK
        while not got.empty():
            got.get_nowait()
        command(0, 0, flags=pc.HELLO)
        sitl.wait_for_log(r"hello from autopilot epoch 1234abcd: re-publishing frame 0", timeout=10)
        assert next_msg("sensors", 5, skip=("clock",)) == first
        c = pc.CLOCK.unpack(next_msg("clock", 5, skip=("sensors",)))
        assert c[6] == epoch and c[7] == 0 and c[9] == 4000 and c[10] == pc.MODE_LOCKSTEP
        assert c[11] == pc.STATE_STARTING and c[13] == 0.0 and c[14] == my_epoch
        # answer frame 0: exactly frame 1, then its TRUTH
        while not got.empty():
            got.get_nowait()
        command(epoch, 0)
        # the plant publishes SENSORS then TRUTH, but each key's subscriber gets its samples on
        # its own thread here, so the two may be read in either order
        both: dict[str, bytes] = {}
        while len(both) < 2:
            k, data = got.get(timeout=5)
            assert k in ("sensors", "truth", "clock"), k
            if k == "sensors" and data == first:
                continue  # a re-send of frame 0 still in flight when the answer went out
            if k != "clock":
                assert both.setdefault(k, data) == data, f"a different {k} before the other of frame 1"
        s1 = sensors(both["sensors"])
        assert (s1[6], s1[7], s1[8], s1[11], s1[9]) == (epoch, 1, 4000, 4000, 0)
        t1 = pc.TRUTH.unpack(both["truth"])
        assert (t1[6], t1[7], t1[8], t1[9] & 1) == (epoch, 1, 4000, 1)  # resting on the ground
        # duplicate, future, wrong epoch and a malformed (version 1) answer: nothing advances
        command(epoch, 0)
        command(epoch, 7)
        command(epoch ^ 0xFFFF, 1)
        command(epoch, 1, version=1)
        with pytest.raises(AssertionError):
            next_msg("truth", 0.5, skip=("sensors", "clock"))  # only re-sends of frame 1 come
        # frames 2..5: the 50 Hz fixes in frame 5, stamped with its time
        for k in range(1, 5):
            command(epoch, k)
            s = sensors(next_msg("sensors", 2, skip=("clock", "truth")))
            assert s[7] == k + 1
        assert s[9] == pc.HAS_POSITION | pc.HAS_HEADING and s[18] == s[22] == s[8] == 20000
        # the counters, asked for with a HELLO
        command(epoch, 0, flags=pc.HELLO)
        c = pc.CLOCK.unpack(next_msg("clock", 2, skip=("sensors", "truth")))
        assert c[7] == 5 and c[11] == pc.STATE_RUNNING
        assert c[16] == 5, c           # commands_accepted
        assert c[17] == 3, c           # duplicate + future + wrong epoch
        assert c[18] == 1, c           # malformed
        # RESET: frame 0 of a new session
        while not got.empty():
            got.get_nowait()
        command(epoch, 0, flags=pc.RESET)
        # a periodic re-send of frame 5 may have left before the RESET was handled (a race on
        # the wire, not a fault): skip the old epoch's frame 5 until the new session's first
        # frame, and after that nothing of the old session may come
        r0 = sensors(next_msg("sensors", 5, skip=("clock", "truth")))
        while r0[6] == epoch:
            assert r0[7] == 5, f"old session frame {r0[7]} after the RESET"
            r0 = sensors(next_msg("sensors", 5, skip=("clock", "truth")))
        assert r0[7] == 0 and r0[8] == 0 and r0[6] not in (0, epoch)
        command(r0[6], 0, flags=pc.HELLO)  # one more round trip: still the new session only
        wait_until(lambda: sitl.stderr().count("re-publishing frame 0") >= 2, 10,
                   message="the plant to answer the second HELLO")
        next_msg("sensors", 5, skip=("clock", "truth"))
        while not got.empty():
            k, data = got.get_nowait()
            if k == "sensors":
                assert sensors(data)[6] == r0[6], "an old-session frame after the new session's first"
    finally:
        session.close()
    assert sitl.stop(timeout=10) == 0, sitl.output()
