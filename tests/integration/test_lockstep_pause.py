"""A lockstep plant that stops answering for a while (a busy machine, a fleet on two cores, a
debugger) pauses simulated time for the vehicle too: the autopilot reports the pause and waits,
and the flight goes on where it was when the frames resume (ArduPilot and PX4 SITL behave the
same). Before, the 0.5 s wall-clock plant timeout cut the motors of a hovering vehicle, which
then fell at the next frame. The plant is frozen with SIGSTOP for 3 s of wall time in a 2 m
hover; the plant's own truth log must show the hover held across the pause, and the vehicle
still armed in GUIDED afterwards."""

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

PAUSE_WALL_S = 3.0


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
    w.wait("STATUSTEXT", lambda s: "lockstep simulation resumed" in s.text, 30)
    # three more seconds of simulated hover after the pause
    t_resume = w.wait("LOCAL_POSITION_NED", lambda p: True, 10).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t_resume > 3000, 60)
    hb = w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS, 10)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, w.texts
    assert not any("motors cut" in t or "Disarmed" in t for t in w.texts), w.texts
    tr = Truth.read(truth)
    sel = tr.t_s >= hover.t_end_ms / 1000.0
    dist = np.linalg.norm(tr.pos_m[sel] - np.array([0.0, 0.0, 2.0]), axis=1)
    print(f"truth after the hold, across the pause: {sel.sum()} rows, max {dist.max():.3f} m from the hover point")
    assert sel.sum() > 3 * 250 and dist.max() < 0.3
    assert sitl.poll() is None and ap.poll() is None
