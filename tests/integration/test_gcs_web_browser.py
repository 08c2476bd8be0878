"""gcs-web end to end in a real browser: headless Chromium (Debian's ``chromium``, driven by
Playwright through its path: nothing downloads a browser build) on the page of a real ``gcs-web``
process.

- against two fake vehicles (``helpers.fake_vehicle``: a made-up helix flight with an exact plan):
  the page loads without a console error, gets telemetry from both, shows the mode, draws the
  plan's five points ahead of the vehicle, sets the weather, injects a failure, lands the second
  vehicle, and replays a .tlog scrubbed to a chosen instant;
- against the live stack (the shared ``sim-vehicle``): the helix mission flown from the page's
  own buttons (take off, start the mission, land), the plan drawn with the number of points the
  vehicle sends, ahead of the vehicle along the helix, and the weather button changing the
  vehicle's ``SIM_WIND_SPD`` (read back over MAVLink). A screenshot of the page during the helix
  goes to the test's directory (the main job writes one with its results).

Without the browser (no ``/usr/bin/chromium`` or no Playwright) the tests skip and say why.
"""

from __future__ import annotations

import math
import os
import threading

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from gcs_tools.api import mavlink
from gcs_tools.helix_mission import build_mission
from gcs_tools.helix_path import Helix, distance_to_helix
from gcs_tools.web import browser
from helpers.fake_vehicle import MODE_LAND, PLAN_POINTS, FakeVehicle, helix_flight, write_tlog

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

WHY_NOT = browser.unavailable()
needs_browser = pytest.mark.skipif(WHY_NOT is not None, reason=f"the gcs-web browser tests cannot run: {WHY_NOT}")

#: Wall-clock bounds (ms, Playwright's unit) of the page's waits: generous, they only catch a hang.
PAGE_MS = 60_000
FLIGHT_MS = 120_000
#: The number of plan points the vehicle sends (docs/mavlink.md "The controller's plan").
VEHICLE_PLAN_POINTS = 5


def start_web(processes, *args: str) -> str:
    """Start ``gcs-web --port 0 ARGS`` (a managed process, killed after the test); its URL."""
    p = processes.start("gcs-web", ["-m", "gcs_tools.web", "--port", "0", *args])
    return p.wait_for_log(r"live view at (http://\S+)", timeout=60, stream="stdout").group(1)


def click_and_wait(page, selector: str) -> dict:
    """Click an action button and wait for the server's answer (``window.gcs.lastResult``)."""
    page.evaluate("window.gcs_last = window.gcs.lastResult")
    page.click(selector)
    page.wait_for_function("window.gcs.lastResult !== window.gcs_last", timeout=PAGE_MS)
    return page.evaluate("window.gcs.lastResult")


def plan_and_vehicle(page, key: str) -> tuple[dict, dict]:
    """The plan as drawn and the vehicle's reported position at the plan's time."""
    plan = page.evaluate(f"window.gcs.plan('{key}')")
    at = page.evaluate(f"window.gcs.rowAt('{key}', {plan['t']})")
    return plan, at


def assert_ahead_along(helix: Helix, plan: dict, vehicle: dict, n_points: int, tol_m: float) -> None:
    """The plan has ``n_points`` points, all near the helix, each further along it than the one
    before and the first ahead of the vehicle (helix time of the nearest helix point)."""
    pts = np.array(plan["points"], dtype=float)
    assert pts.shape == (n_points, 3) and plan["lineVertices"] == n_points, plan
    d, t_pts = distance_to_helix(pts, helix)
    d_v, t_v = distance_to_helix(np.array(vehicle["p"], dtype=float), helix)
    assert np.all(d < tol_m) and d_v < tol_m, (d, d_v)
    assert np.all(np.diff(t_pts) > 0), t_pts
    assert t_pts[0] > float(t_v), (t_pts, t_v)


@needs_browser
def test_page_on_two_fake_vehicles_actions_and_replay(processes, tmp_path):
    helix = Helix(20.0, 1.0)
    with FakeVehicle(helix, sysid=1) as fv1, FakeVehicle(helix, sysid=2) as fv2:
        url = start_web(processes, "--connect", fv1.connect_string, "--connect", fv2.connect_string)
        with browser.chromium_page() as page:
            page.goto(url, timeout=PAGE_MS)
            page.wait_for_function("window.gcs && window.gcs.ready && window.gcs.rows('v0') > 20 "
                                   "&& window.gcs.rows('v1') > 20", timeout=PAGE_MS)
            assert page.evaluate("window.gcs.wsMessages") > 2
            assert page.locator("#status-mode").inner_text() == "AUTO"
            assert page.locator("nav#vehicles button").count() == 2
            assert page.locator("nav#vehicles button .mode").all_inner_texts() == ["AUTO", "AUTO"]
            plan, at = plan_and_vehicle(page, "v0")
            assert_ahead_along(helix, plan, at, PLAN_POINTS, tol_m=1e-3)
            page.fill("#param-SIM_WIND_SPD", "4.5")
            r = click_and_wait(page, "#set-SIM_WIND_SPD")
            assert r["ok"] and fv1.params["SIM_WIND_SPD"] == 4.5, r
            page.select_option("#failure-unit", "gps")
            page.select_option("#failure-type", "off")
            r = click_and_wait(page, "#failure-inject")
            assert r["ok"], r
            assert fv1.params["SYS_FAILURE_EN"] == 1.0  # switched on first
            assert (mavlink.MAV_CMD_INJECT_FAILURE, [mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF, 0.0,
                                                     0.0, 0.0, 0.0, 0.0]) in fv1.commands
            page.click("nav#vehicles button[data-vehicle=v1]")
            r = click_and_wait(page, "#act-land")
            assert r["ok"] and r["vehicle"] == "v1" and fv2.mode == MODE_LAND, r
            page.wait_for_function("window.gcs.status('v1').mode === 'LAND'", timeout=PAGE_MS)
            assert fv1.mode != MODE_LAND
            page.screenshot(path=str(tmp_path / "fake-fleet.png"), full_page=True)

            # replay: a log of the same made-up flight, scrubbed to vehicle time 15 s (helix time 5 s)
            write_tlog(tmp_path / "flight.tlog", helix_flight(helix))
            page.set_input_files("#tlog-file", str(tmp_path / "flight.tlog"))
            page.wait_for_function("window.gcs.view === 'replay' && window.gcs.vehicles().includes('r1')",
                                   timeout=PAGE_MS)
            page.locator("#replay-slider").evaluate(
                "(el) => { el.value = '15.0'; el.dispatchEvent(new Event('input')); }")
            page.wait_for_function("window.gcs.plan('r1') && window.gcs.plan('r1').t === 15", timeout=PAGE_MS)
            plan, at = plan_and_vehicle(page, "r1")
            assert at["t"] == 15.0
            assert_ahead_along(helix, plan, at, PLAN_POINTS, tol_m=1e-3)
            assert page.locator("#replay-time").inner_text() == "t = 15.0 s"
            page.click("#replay-live")
            page.wait_for_function("window.gcs.view === 'live'", timeout=PAGE_MS)
            assert page.console_problems == []


def _pump(v, stop: threading.Event) -> None:
    while not stop.is_set():
        v.recv(0.1)


@needs_browser
def test_live_view_of_the_helix_on_the_stack(shared_vehicle, shared_stack, processes, tmp_path):
    v = shared_vehicle
    helix = Helix(15.0, 1.0)  # the paper's helix at 4x its speed: a short flight
    home = v.home()
    mission = build_mission(helix, home)
    v.mission.upload(mission.items)
    v.set_speed(mission.speed_m_s)
    url = start_web(processes, "--connect", shared_stack.sim.connect_string)
    stop = threading.Event()
    pump = threading.Thread(target=_pump, args=(v, stop), daemon=True)  # the test's link keeps reading
    pump.start()
    try:
        with browser.chromium_page() as page:
            page.goto(url, timeout=PAGE_MS)
            page.wait_for_function("window.gcs && window.gcs.ready && window.gcs.rows('v0') > 5 "
                                   "&& window.gcs.status('v0').link === 'up'", timeout=PAGE_MS)
            assert page.locator("#status-mode").inner_text() != "-"  # the vehicle's mode is shown
            page.fill("#takeoff-alt", str(helix.start_alt_m))
            r = click_and_wait(page, "#act-takeoff")
            assert r["ok"], r
            page.wait_for_function(
                f"window.gcs.rowAt('v0', Infinity) && window.gcs.rowAt('v0', Infinity).p[2] > {helix.start_alt_m - 0.1}",
                timeout=FLIGHT_MS)
            r = click_and_wait(page, "#act-mission_start")
            assert r["ok"], r
            page.wait_for_function("window.gcs.status('v0').mode === 'AUTO' && window.gcs.status('v0').mission_seq >= 8",
                                   timeout=FLIGHT_MS)
            assert page.locator("#status-mode").inner_text() == "AUTO"
            assert page.locator("#status-armed").inner_text() == "ARMED"
            plan, at = plan_and_vehicle(page, "v0")
            assert_ahead_along(helix, plan, at, VEHICLE_PLAN_POINTS, tol_m=0.1)
            page.screenshot(path=str(tmp_path / "live-helix.png"), full_page=True)
            for plot in ("plot-err", "plot-att", "plot-rpm", "plot-dist"):
                assert page.evaluate(f"window.gcs.plotPoints('{plot}')") > 10, plot
            page.fill("#param-SIM_WIND_SPD", "2.5")
            r = click_and_wait(page, "#set-SIM_WIND_SPD")
            assert r["ok"], r
            page.wait_for_function("window.gcs.status('v0').params.SIM_WIND_SPD === 2.5", timeout=PAGE_MS)
            r = click_and_wait(page, "#act-land")
            assert r["ok"], r
            page.wait_for_function("window.gcs.status('v0').armed === false", timeout=FLIGHT_MS)
            assert page.console_problems == []
    finally:
        stop.set()
        pump.join(5.0)
    value, _ = v.params.get("SIM_WIND_SPD")
    assert math.isclose(value, 2.5, abs_tol=1e-6)  # the vehicle's parameter, over MAVLink
