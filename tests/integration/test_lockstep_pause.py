"""A lockstep plant that stops answering for a while (a busy machine, a fleet on two cores, a
debugger) pauses simulated time for the vehicle too: the autopilot reports the pause and waits,
and the flight goes on where it was when the frames resume (ArduPilot and PX4 SITL behave the
same). Before, the 0.5 s wall-clock plant timeout cut the motors of a hovering vehicle, which
then fell at the next frame. The plant is frozen with SIGSTOP for 12 s of wall time in a 2 m
hover, longer than zenoh's session lease (10 s), so its liveliness token expires during the
pause: the plant's own truth log must show the hover held across the pause, and the vehicle
still armed in GUIDED afterwards.

A plant that is gone is not paused (issue 21): the plant declares a zenoh liveliness token
(``<prefix>/<I>/alive``, ``docs/plant-link.md`` "Plant liveliness"); killed (SIGKILL) under a
hovering vehicle, its token goes with its session and the autopilot cuts the motors within 2 s
of wall time instead of waiting ``FS_PLANT_LSTEP`` (20 s). In process: the client's view of the
token (present, gone, a lease expiry after a silence, a plant that declares none)."""

from __future__ import annotations

import os
import signal
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from helpers.link_stack import check_truth_hover, start_autopilot, start_sitl, take_off_and_hold
from helpers.processes import free_tcp_port
from helpers.stack import Truth

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

#: longer than zenoh's default session lease (10 s): the frozen plant's token expires meanwhile
PAUSE_WALL_S = 12.0
#: the target of issue 21: a killed plant disarms the vehicle within this (wall s)
GONE_LIMIT_S = 2.0


def test_frozen_lockstep_plant_pauses_the_flight_instead_of_cutting_the_motors(processes, tmp_path) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    truth = tmp_path / "truth.csv"
    sitl = start_sitl(processes, "--listen", ep, truth_log=truth)
    ap, m = start_autopilot(processes, "--connect", ep)
    w, hover = take_off_and_hold(m, hold_s=3.0)
    check_truth_hover(truth, hover)

    os.kill(sitl.pid, signal.SIGSTOP)
    try:
        t_stop = time.monotonic()
        w.wait("STATUSTEXT", lambda s: "lockstep paused" in s.text, 10)
        time.sleep(max(0.0, PAUSE_WALL_S - (time.monotonic() - t_stop)))
    finally:
        os.kill(sitl.pid, signal.SIGCONT)
    w.wait("STATUSTEXT", lambda s: "lockstep simulation resumed" in s.text, 60)
    # the token expired with the lease while the plant was frozen: logged, and still a pause
    ap.wait_for_log(r"liveliness token is gone after [0-9.]+ s without frames \(a lease expiry", timeout=10)
    # three more seconds of simulated hover after the pause
    t_resume = w.wait("LOCAL_POSITION_NED", lambda p: True, 10).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t_resume > 3000, 60)
    hb = w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS, 10)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, w.texts
    assert not any("motors cut" in t or "Disarmed" in t or "plant gone" in t for t in w.texts), w.texts
    tr = Truth.read(truth)
    sel = tr.t_s >= hover.t_end_ms / 1000.0
    dist = np.linalg.norm(tr.pos_m[sel] - np.array([0.0, 0.0, 2.0]), axis=1)
    print(f"truth after the hold, across the pause: {sel.sum()} rows, max {dist.max():.3f} m from the hover point")
    assert sel.sum() > 3 * 250 and dist.max() < 0.3
    assert sitl.poll() is None and ap.poll() is None


def test_killed_plant_is_lost_at_once_not_waited_for_as_a_pause(processes, tmp_path) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    sitl = start_sitl(processes, "--listen", ep)
    assert "quad/0/alive (liveliness token)" in sitl.stderr(), sitl.stderr()
    ap, m = start_autopilot(processes, "--connect", ep)  # FS_PLANT_LSTEP at its default, 20 s
    w, _hover = take_off_and_hold(m, hold_s=2.0)
    ap.wait_for_log(r"liveliness token quad/0/alive is present", timeout=10)

    t_kill = time.monotonic()
    os.kill(sitl.pid, signal.SIGKILL)
    w.wait("STATUSTEXT", lambda s: "Plant link lost: plant gone" in s.text, 10)
    t_lost = time.monotonic() - t_kill
    hb = w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS
                and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 10)
    t_disarmed = time.monotonic() - t_kill
    print(f"plant killed: loss reported after {t_lost:.2f} s, disarmed HEARTBEAT after {t_disarmed:.2f} s")
    assert t_lost < GONE_LIMIT_S, (t_lost, w.texts)
    # the HEARTBEAT is 1 Hz: the disarm it shows was decided with the loss above
    assert t_disarmed < GONE_LIMIT_S + 1.2, (t_disarmed, w.texts)
    assert hb.system_status == mavlink.MAV_STATE_EMERGENCY, hb  # lost in flight
    assert not any("lockstep paused" in t for t in w.texts), w.texts
    assert ap.poll() is None, ap.output()  # the autopilot keeps running for the next plant


def test_client_tells_a_closed_plant_session_from_a_silent_one_and_a_plant_without_token() -> None:
    """:class:`PlantLinkClient` against plain zenoh sessions standing in for plants."""
    import zenoh

    from autopilot import plant_link as pl
    from autopilot.plant_link.transport import PLANT_GONE_MAX_SILENCE_S
    from helpers.processes import wait_until

    def plant_session(ep: str):  # the plant's zenoh configuration, as sitl.server opens it
        return zenoh.open(pl.plant_zenoh_config(listen=[ep]))

    keys = pl.link_keys("quad", 0)
    # a plant that declares a token and closes its session while its frames arrive: gone
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    plant = plant_session(ep)
    token = plant.liveliness().declare_token(keys.alive)
    with pl.PlantLinkClient(instance=0, connect=[ep], connect_timeout_s=None) as client:  # reconnects
        wait_until(lambda: client.plant_alive is True, 10, interval=0.02, message="token seen")
        assert not client.plant_gone
        client._last_sensor_wall = time.monotonic()  # a frame just now
        plant.close()
        wait_until(lambda: client.plant_alive is False, 5, interval=0.01, message="token gone")
        assert client.plant_gone
        # a new plant on the same endpoint: its token clears the loss
        plant = plant_session(ep)
        token = plant.liveliness().declare_token(keys.alive)  # kept: a dropped token is undeclared
        wait_until(lambda: client.plant_alive is True, 30, interval=0.05, message="new token seen")
        assert not client.plant_gone
        # the token lost after a long silence (a lease expiry of a frozen plant): still a pause
        client._last_sensor_wall = time.monotonic() - PLANT_GONE_MAX_SILENCE_S - 1.0
        plant.close()
        wait_until(lambda: client.plant_alive is False, 5, interval=0.01, message="token gone")
        assert not client.plant_gone
    del token
    # a plant that declares no token (an outside simulator): never "gone", silence is all there is
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    plant = plant_session(ep)
    pub = plant.declare_publisher(keys.clock)
    try:
        with pl.PlantLinkClient(instance=0, connect=[ep], connect_timeout_s=5.0, subscribe_clock=True) as client:
            wait_until(lambda: pub.matching_status.matching, 10, interval=0.02, message="client connected")
            client._last_sensor_wall = time.monotonic()
            plant.close()
            time.sleep(0.3)  # nothing to wait for: no token was ever declared
            assert client.plant_alive is None and not client.plant_gone
    finally:
        try:
            plant.close()
        except Exception:
            pass
