"""gcs-web without a browser or a vehicle: the model built from messages, the actions' checks,
replay of a .tlog, the mission placement, and the aiohttp server's routes and WebSocket feed
(aiohttp's test server on a loopback port; the links are stand-ins)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from aiohttp.test_utils import TestClient, TestServer
from pymavlink import mavutil

from gcs_tools.geodesy import enu_to_latlon
from gcs_tools.helix_path import Helix
from gcs_tools.mission_client import MissionItem
from gcs_tools.web import actions
from gcs_tools.web.live import mission_enu
from gcs_tools.web.model import COLUMNS, VehicleModel
from gcs_tools.web.replay import ReplayError, replay_bytes, replay_tlog
from gcs_tools.web.server import STATIC_DIR, WebServer
from helpers.fake_vehicle import HOME, PLAN_POINTS, helix_flight, write_tlog

m = mavutil.mavlink
C = {c: i for i, c in enumerate(COLUMNS)}


def _fed(flight, model: VehicleModel | None = None) -> VehicleModel:
    model = model or VehicleModel("v0", "test")
    for _, msg in flight:
        model.on_message(msg)
    return model


def test_model_rows_plans_and_status_from_a_flight():
    helix = Helix(5.0, 1.0)
    flight = helix_flight(helix)
    model = _fed(flight)
    model.take_update()
    snap = model.snapshot()
    n_pos = sum(1 for _, msg in flight if msg.get_type() == "LOCAL_POSITION_NED")
    assert snap["columns"] == list(COLUMNS) and len(snap["rows"]) == n_pos == 51
    rows = np.array([[np.nan if v is None else v for v in r] for r in snap["rows"]], dtype=float)
    want = helix.position_enu_m(rows[:, C["t"]] - 10.0)
    np.testing.assert_allclose(rows[:, [C["x"], C["y"], C["z"]]], want, atol=1e-4)  # ENU
    np.testing.assert_allclose(rows[:, C["err"]], 0.0, atol=1e-4)  # the reference of the same instant
    assert rows[-1, [C["w1"], C["w4"]]].tolist() == pytest.approx([6000.0, 6030.0], abs=0.1)  # rad/s -> rpm
    # DIST_ACC north 0.1, east -0.2, down 0.05 -> ENU (-0.2, 0.1, -0.05)
    assert rows[-1, [C["de"], C["dn"], C["du"]]].tolist() == pytest.approx([-0.2, 0.1, -0.05], abs=1e-6)
    assert rows[-1, C["gain"]] == pytest.approx(1.02, abs=1e-6)
    assert rows[-1, C["roll"]] == pytest.approx(math.degrees(0.01), abs=1e-3)
    assert len(snap["plans"]) == 51 and all(len(p["p"]) == PLAN_POINTS for p in snap["plans"])
    st = snap["status"]
    assert (st["mode"], st["armed"], st["sysid"], st["landed_state"]) == ("AUTO", True, 1, m.MAV_LANDED_STATE_IN_AIR)
    assert {h["name"] for h in st["health"]} == {"3D_GYRO", "GPS", "PREARM_CHECK"}
    assert all(h["healthy"] for h in st["health"])
    assert st["home"] == pytest.approx(list(HOME), abs=1e-6)
    assert [t["text"] for t in snap["texts"]] == ["Mission started"]
    json.dumps(snap, allow_nan=False)  # JSON without NaN


def test_snapshot_and_updates_give_every_row_once():
    flight = helix_flight(Helix(4.0, 1.0))
    half = len(flight) // 2
    model = _fed(flight[:half])
    first = model.take_update()
    model.on_message(flight[half][1])
    snap = model.snapshot()  # a page connecting now: everything up to the last update
    assert len(snap["rows"]) == len(first["rows"])
    _fed(flight[half + 1:], model)
    later = model.take_update()
    assert later is not None and model.take_update() is None  # nothing new: no message
    t_all = [r[0] for r in snap["rows"] + later["rows"]]
    assert t_all == sorted(set(t_all)) and len(t_all) == 41


class _Sender:
    """Packed messages from one system (the header carries the system id)."""

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def __getattr__(self, name):
        enc = getattr(self.mav, name + "_encode")

        def make(*args):
            msg = enc(*args)
            msg.pack(self.mav)
            return msg
        return make


def test_model_ignores_other_systems_and_joins_statustext_chunks():
    model = VehicleModel("v0")
    a, gcs, other = _Sender(1), _Sender(255, 190), _Sender(2)
    model.on_message(gcs.heartbeat(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    assert model.sysid is None  # a ground station is not the vehicle
    model.on_message(a.heartbeat(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3))
    model.on_message(other.local_position_ned(1000, 1, 2, 3, 0, 0, 0))
    assert model.snapshot()["rows"] == [] and model.take_update()["rows"] == []
    model.on_message(a.statustext(4, b"x" * 50, 7, 0))
    model.on_message(a.statustext(4, b"tail", 7, 1))
    model.on_message(a.statustext(6, b"next", 0, 0))
    texts = model.take_update()["texts"]
    assert [t["text"] for t in texts] == ["x" * 50 + "tail", "next"]
    assert model.snapshot()["status"]["mode"] == "GUIDED"


def test_model_keeps_the_weather_parameters_reported():
    model = VehicleModel("v0")
    a = _Sender(1)
    model.on_message(a.heartbeat(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3))
    model.on_message(a.param_value(b"SIM_WIND_SPD", 4.5, m.MAV_PARAM_TYPE_REAL32, 10, 1))
    model.on_message(a.param_value(b"NAV_CRUISE_SPEED", 1.0, m.MAV_PARAM_TYPE_REAL32, 10, 2))
    assert model.take_update()["status"]["params"] == {"SIM_WIND_SPD": 4.5}


@pytest.mark.parametrize("name, args, error", [
    ("fly_away", {}, "unknown action"),
    ("takeoff", {"alt_m": "high"}, "finite number"),
    ("takeoff", {"alt_m": 0.05}, "within"),
    ("set_params", {"params": {"FS_GCS_ACT": 0}}, "cannot be set"),
    ("set_params", {"params": {}}, "non-empty"),
    ("set_params", {"params": {"SIM_WIND_SPD": float("nan")}}, "finite"),
    ("inject_failure", {"unit": "warp_drive", "type": "off"}, "unknown failure unit"),
    ("inject_failure", {"unit": "gps", "type": "exploded"}, "unknown failure type"),
    ("inject_failure", {"unit": "motor", "type": "off", "instance": 1.5}, "integer"),
])
def test_actions_refuse_bad_requests(name, args, error):
    with pytest.raises(actions.ActionError, match=error):
        actions.check(name, args)


def test_actions_checked_arguments():
    assert actions.check("takeoff", {}) == {"alt_m": 1.0}
    assert actions.check("set_params", {"params": {"SIM_WIND_SPD": 3, "SYS_FAILURE_EN": 1}}) == {
        "params": {"SIM_WIND_SPD": 3.0, "SYS_FAILURE_EN": 1.0}}
    got = actions.check("inject_failure", {"unit": "motor", "type": "slow", "instance": 2})
    assert (got["unit"], got["type"], got["instance"]) == (m.FAILURE_UNIT_SYSTEM_MOTOR, m.FAILURE_TYPE_SLOW, 2)


def test_mission_enu_places_global_and_local_items():
    lat, lon = enu_to_latlon(3.0, -4.0, HOME[0], HOME[1], HOME[2])
    items = [MissionItem(m.MAV_CMD_NAV_TAKEOFF, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=float(lat), y=float(lon), z=2.0),
             MissionItem(m.MAV_CMD_NAV_WAYPOINT, m.MAV_FRAME_GLOBAL_INT, x=float(lat), y=float(lon), z=HOME[2] + 5.0),
             MissionItem(m.MAV_CMD_NAV_WAYPOINT, m.MAV_FRAME_LOCAL_NED, x=1.0, y=2.0, z=-3.0),
             MissionItem(m.MAV_CMD_DO_CHANGE_SPEED, m.MAV_FRAME_MISSION)]
    got = mission_enu(items, list(HOME))
    np.testing.assert_allclose(got, [[3.0, -4.0, 2.0], [3.0, -4.0, 5.0], [2.0, 1.0, 3.0]], atol=1e-3)
    assert mission_enu(items[:2], None) == []  # global items need home


def test_replay_of_a_tlog(tmp_path):
    flight = helix_flight(Helix(6.0, 1.0))
    write_tlog(tmp_path / "f.tlog", flight)
    r = replay_tlog(tmp_path / "f.tlog")
    assert r["name"] == "f.tlog" and list(r["vehicles"]) == ["r1"]
    v = r["vehicles"]["r1"]
    assert len(v["rows"]) == 61 and len(v["plans"]) == 61
    assert [(e["mode"], e["armed"]) for e in v["events"]] == [("AUTO", True)]
    assert v["status"]["link"] == "replay" and v["status"]["offset"] == [0.0, 0.0, 0.0]
    same = replay_bytes((tmp_path / "f.tlog").read_bytes(), "upload.tlog")
    assert same["vehicles"]["r1"]["rows"] == v["rows"]
    json.dumps(r, allow_nan=False)


def test_replay_refuses_a_log_without_a_vehicle(tmp_path):
    # no MAVLink start byte (0xFD, 0xFE) anywhere: nothing parses, so no vehicle
    (tmp_path / "junk.tlog").write_bytes(bytes(range(1, 200)) * 15)
    with pytest.raises(ReplayError, match="no vehicle HEARTBEAT"):
        replay_tlog(tmp_path / "junk.tlog")


@pytest.mark.parametrize("seed", range(20))
def test_replay_of_garbage_is_a_clear_error_never_a_crash(tmp_path, seed):
    # random bytes (start bytes included: pymavlink may fail inside its parser): a ReplayError
    # naming the file, whatever the parser made of them (this test used os.urandom and matched
    # one message only: it failed when the bytes happened to reach pymavlink's own error)
    import random

    data = random.Random(seed).randbytes(3000)
    (tmp_path / "junk.tlog").write_bytes(data)
    with pytest.raises(ReplayError, match="junk.tlog|no vehicle HEARTBEAT"):
        replay_tlog(tmp_path / "junk.tlog")


# -- the server --------------------------------------------------------------------------------
class _StubLink:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []

    def submit(self, name, args):
        self.calls.append((name, args))
        f: concurrent.futures.Future = concurrent.futures.Future()
        f.set_result(f"did {name}")
        return f


class _StubFleet:
    def __init__(self, model: VehicleModel) -> None:
        self.models = {"v0": model}
        self.links = {"v0": _StubLink()}


def _run(coro):
    return asyncio.run(asyncio.wait_for(coro, 30))


def test_server_routes_feed_and_actions(tmp_path):
    flight = helix_flight(Helix(4.0, 1.0))
    model = _fed(flight[: len(flight) // 2])
    fleet = _StubFleet(model)
    write_tlog(tmp_path / "f.tlog", flight)

    async def go():
        # push_hz=0: the test pushes (a background pusher raced it: the update was taken before
        # the test's push_once, 1 run in 5 under load)
        server = WebServer(fleet, push_hz=0.0, replay_path=tmp_path / "f.tlog")
        async with TestClient(TestServer(server.app)) as client:
            r = await client.get("/")
            assert r.status == 200 and "three.module.min.js" in await r.text()
            for path in ("/static/app.js", "/static/vendor/three/three.module.min.js",
                         "/static/vendor/three/three.core.min.js", "/static/vendor/uplot/uPlot.iife.min.js",
                         "/static/vendor/three/addons/controls/OrbitControls.js"):
                assert (await client.get(path)).status == 200, path
            assert (await client.get("/static/../server.py")).status in (403, 404)
            info = await (await client.get("/api/info")).json()
            assert info["vehicles"] == [{"key": "v0", "connect": "test"}] and info["replay"] == "f.tlog"
            ws = await client.ws_connect("/ws")
            snap = json.loads((await ws.receive()).data)
            assert snap["type"] == "snapshot" and snap["vehicles"]["v0"]["rows"] == []  # nothing taken yet
            assert server.push_once() == 1
            upd = json.loads((await ws.receive()).data)
            assert upd["type"] == "update" and len(upd["vehicles"][0]["rows"]) == 21
            await ws.close()
            r = await client.get("/ws", headers={"Origin": "http://evil.example", "Upgrade": "websocket",
                                                  "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                                                  "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
            assert r.status == 403
            ok = await client.post("/api/action", json={"vehicle": "v0", "action": "set_params",
                                                         "args": {"params": {"SIM_WIND_SPD": 4}}})
            assert (await ok.json()) == {"ok": True, "message": "did set_params"}
            assert fleet.links["v0"].calls == [("set_params", {"params": {"SIM_WIND_SPD": 4.0}})]
            bad = await client.post("/api/action", json={"vehicle": "v0", "action": "set_params",
                                                          "args": {"params": {"ARMING_CHECK": 0}}})
            assert bad.status == 400 and "cannot be set" in (await bad.json())["error"]
            assert (await client.post("/api/action", json={"vehicle": "v9", "action": "arm"})).status == 404
            form = await client.post("/api/action", data="vehicle=v0&action=arm",
                                     headers={"Content-Type": "application/x-www-form-urlencoded"})
            assert form.status == 415  # what a foreign page can send without a preflight
            evil = await client.post("/api/action", json={"vehicle": "v0", "action": "arm"},
                                     headers={"Origin": "http://evil.example"})
            assert evil.status == 403
            assert len(fleet.links["v0"].calls) == 1
            rep = await client.post("/api/replay", data=(tmp_path / "f.tlog").read_bytes(),
                                    headers={"Content-Type": "application/octet-stream", "X-Filename": "x.tlog"})
            body = await rep.json()
            assert rep.status == 200 and body["name"] == "x.tlog" and len(body["vehicles"]["r1"]["rows"]) == 41
            pre = await (await client.get("/api/replay")).json()
            assert pre["name"] == "f.tlog"
            junk = await client.post("/api/replay", data=b"\x00" * 100,
                                     headers={"Content-Type": "application/octet-stream"})
            assert junk.status == 400

    _run(go())


def test_static_folder_ships_the_libraries_with_their_licences():
    vendor = STATIC_DIR / "vendor"
    for lib in ("three", "uplot"):
        assert "MIT" in (vendor / lib / "LICENSE").read_text()
    versions = dict(line.split() for line in (vendor / "VERSIONS").read_text().splitlines())
    assert set(versions) == {"three", "uplot"}
    html = (STATIC_DIR / "index.html").read_text()
    assert "http://" not in html and "https://" not in html  # no CDN: everything from /static


# -- the link thread and the actions on a stand-in vehicle ------------------------------------
class _StubVehicle:
    """The verbs :func:`actions.run` uses, recorded."""

    def __init__(self, mode: str = "STABILIZE", armed: bool = False) -> None:
        self.mode, self.armed, self.calls = mode, armed, []
        self.params = self

    def set_mode(self, name):
        self.calls.append(("mode", name))
        self.mode = name

    def arm(self):
        self.calls.append(("arm",))
        self.armed = True

    def takeoff(self, alt):
        self.calls.append(("takeoff", alt))

    def get(self, name):
        self.calls.append(("get", name))
        return 0.0, 9

    def set(self, name, value):
        self.calls.append(("set", name, value))
        return value

    def command_long(self, cmd, params):
        self.calls.append(("command", cmd, list(params)))


def test_actions_run_the_documented_verbs():
    v = _StubVehicle()
    assert actions.run(v, "takeoff", {"alt_m": 1.5}) == "taking off to 1.5 m"
    assert v.calls == [("mode", "GUIDED"), ("arm",), ("takeoff", 1.5)]
    v = _StubVehicle(mode="AUTO")
    actions.run(v, "arm", {})
    assert v.calls == [("arm",)]  # AUTO stays AUTO
    v = _StubVehicle()
    args = actions.check("inject_failure", {"unit": "baro", "type": "off"})
    assert actions.run(v, "inject_failure", args) == "failure injected: baro off (instance 0)"
    assert v.calls == [("get", "SYS_FAILURE_EN"), ("set", "SYS_FAILURE_EN", 1.0),
                       ("command", m.MAV_CMD_INJECT_FAILURE, [m.FAILURE_UNIT_SENSOR_BARO, m.FAILURE_TYPE_OFF, 0])]


def test_live_fleet_signs_its_links_and_reports_no_vehicle():
    from gcs_tools.errors import NoHeartbeat
    from gcs_tools.web.live import LiveFleet

    seen = []
    done = concurrent.futures.Future()

    def factory(conn, timeout_s, signing_key):
        seen.append((conn, signing_key))
        if not done.done():
            done.set_result(True)
        raise NoHeartbeat("nobody there")

    fleet = LiveFleet(["tcp:127.0.0.1:1", "tcp:127.0.0.1:2"], signing_key=b"k" * 32, vehicle_factory=factory)
    assert list(fleet.models) == ["v0", "v1"] and fleet.models["v0"].status["signing"] is True
    fleet.start()
    try:
        done.result(timeout=10)
        fut = fleet.links["v0"].submit("arm", {})
        with pytest.raises(Exception, match="no link to the vehicle"):
            fut.result(timeout=10)  # failed on the next attempt, not left hanging
    finally:
        fleet.stop()
    assert all(key == b"k" * 32 for _, key in seen)
    assert fleet.models["v0"].status["link"] == "no vehicle"
    assert not any(link.is_alive() for link in fleet.links.values())
