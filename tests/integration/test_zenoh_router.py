"""The plant link through a zenoh router (``python -m sitl.router``, ``docs/plant-link.md``
"Across hosts (router)").

(a) Router-only reachability on loopback: the plant listens nowhere (``sitl --router``), plant
    and autopilot are zenoh clients of the router; a pymavlink GCS arms, takes off to 2 m and
    holds (checked on the plant's truth log). Killing the router loses the link (the autopilot
    reports it and cuts the motors); a new router on the same endpoint restores it.
(b) The same flight with router, plant and autopilot in three network namespaces joined by veth
    pairs, with no IP route between the plant's and the autopilot's subnets (only the router
    joins them). Skipped, with the reason, where namespaces cannot be created.

Bounded time; every process and namespace is removed afterwards.
"""

from __future__ import annotations

import signal
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from helpers.link_stack import (
    NetnsTopology,
    check_truth_hover,
    netns_unavailable,
    start_autopilot,
    start_router,
    start_sitl,
    take_off_and_hold,
)
from helpers.processes import free_tcp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(480)]


def test_stack_flies_through_the_router_only_and_loses_the_link_without_it(processes, tmp_path) -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    # the plant first: it waits for the router (either side may start first)
    sitl = processes.start("sitl", ["-m", "sitl", "--speedup", "max", "--router", ep,
                                    "--truth-log", str(tmp_path / "truth.csv")])
    router = start_router(processes, ep)
    sitl.wait_for_log(r"plant epoch", timeout=90)
    assert "zenoh client: listen [], connect ['" + ep + "']" in sitl.stderr(), sitl.stderr()
    # a silent lockstep plant is waited for FS_PLANT_LSTEP (2 s here) before it counts as lost
    ap, m = start_autopilot(processes, "--router", ep, "--set", "failsafe.plant_lockstep_timeout_s=2")

    w, hover = take_off_and_hold(m, hold_s=4.0)
    dist = check_truth_hover(tmp_path / "truth.csv", hover)
    log = router.stderr()
    # the autopilot's connection is logged (the plant's too, unless it connected in the instant
    # between the router's open and its event listeners, see sitl/router.py)
    assert log.count("connected: tcp/127.0.0.1:") >= 1, log

    # no router, no link: the armed autopilot reports the loss and cuts the motors
    router.kill()
    w.wait("STATUSTEXT", lambda s: "lockstep paused" in s.text, 30)
    w.wait("STATUSTEXT", lambda s: "Plant link lost" in s.text, 30)
    w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS
           and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 30)
    # a router on the same endpoint: the clients reconnect by themselves
    router2 = start_router(processes, ep, name="router2")
    w.wait("STATUSTEXT", lambda s: "Plant link restored" in s.text, 60)
    assert sitl.poll() is None and ap.poll() is None, sitl.output() + ap.output()
    # a client leaving is logged by the router
    assert ap.stop(timeout=20) == 0, ap.output()
    deadline = time.monotonic() + 20
    while "disconnected:" not in router2.stderr() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "disconnected:" in router2.stderr(), router2.stderr()
    assert sitl.stop(timeout=20) == 0, sitl.output()
    assert router2.stop(timeout=20, sig=signal.SIGINT) == 0, router2.output()
    assert "router stopped" in router2.stderr()
    summary = [ln for ln in sitl.stderr().splitlines() if "stopped at frame" in ln][-1]
    assert "malformed=0" in summary, summary
    print(f"through the router: hover within {dist:.3f} m of (0, 0, 2); {summary}")


@pytest.fixture
def netns():
    why = netns_unavailable()
    if why is not None:
        pytest.skip(f"network namespaces unavailable: {why}")
    topo = NetnsTopology()
    try:
        yield topo
    finally:
        topo.close()


def test_stack_flies_with_router_plant_and_autopilot_in_separate_network_namespaces(
        processes, tmp_path, netns: NetnsTopology) -> None:
    # the plant's namespace has no route to the autopilot's, nor the test's: only the router joins them
    assert not netns.route_exists("plant", "10.%d.2.2" % netns.net)
    assert not netns.route_exists("plant", netns.autopilot_for_root)
    assert not netns.route_exists("autopilot", netns.plant_ip)
    router = start_router(processes, "tcp/0.0.0.0:7446", netns=netns.ns["router"])
    sitl = start_sitl(processes, "--router", f"tcp/{netns.router_for_plant}:7446", truth_log=tmp_path / "truth.csv",
                      netns=netns.ns["plant"])
    ap, m = start_autopilot(processes, "--router", f"tcp/{netns.router_for_autopilot}:7446",
                            mavlink_host=netns.autopilot_for_root, netns=netns.ns["autopilot"])

    _, hover = take_off_and_hold(m, hold_s=4.0)
    dist = check_truth_hover(tmp_path / "truth.csv", hover)
    log = router.stderr()
    assert f"connected: tcp/{netns.plant_ip}:" in log and f"connected: tcp/10.{netns.net}.2.2:" in log, log
    assert ap.stop(timeout=20) == 0, ap.output()
    assert sitl.stop(timeout=20) == 0, sitl.output()
    assert router.stop(timeout=20) == 0, router.output()
    print(f"three namespaces: hover within {dist:.3f} m of (0, 0, 2)")
