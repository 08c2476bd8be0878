"""The live side of ``gcs-web``: one thread per vehicle link, and the fleet they make.

:class:`VehicleLink` is a thread that owns one ground-station connection
(:func:`gcs_tools.api.connect`: pymavlink, MAVLink 2, signed when a key is given): it feeds every
message to the vehicle's :class:`~gcs_tools.web.model.VehicleModel`, downloads the mission when
the vehicle's mission count changes, runs the page's actions (:mod:`gcs_tools.web.actions`) one at
a time on the same thread (the API is single-threaded: every wait pumps the link, so telemetry
keeps flowing during an action), and reconnects after a lost link. Nothing here touches the
vehicle's control loop: this is a separate process talking MAVLink like any ground station.

:class:`LiveFleet` holds the links and places every vehicle's home relative to the first home
seen (``status.offset``, ENU metres by WGS-84), so a fleet shares one 3-D scene.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
from typing import Any, Callable

from gcs_tools.errors import GcsError, mavlink
from gcs_tools.geodesy import latlon_to_enu
from gcs_tools.mission_client import GLOBAL_FRAMES, LOCAL_FRAMES
from gcs_tools.vehicle import Vehicle, connect
from gcs_tools.web import actions
from gcs_tools.web.model import VehicleModel

#: Seconds between reconnection attempts after a lost link or a failed connect.
RECONNECT_S = 2.0
#: Seconds between mission downloads while the vehicle refuses them (an upload in progress).
MISSION_RETRY_S = 3.0
#: Parameters read once per connection, so the page shows the weather before anyone changes it
#: (changes arrive as PARAM_VALUE on every link); a vehicle without them just does not answer.
SHOWN_AT_CONNECT = ("SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_GUST_SPD", "SYS_FAILURE_EN")
_RELATIVE_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}


def mission_enu(items: list[Any], home: list[float] | None) -> list[list[float]]:
    """ENU metres around home of the mission's position items (global frames need ``home``:
    [lat deg, lon deg, alt m AMSL]; local NED and ENU frames are taken as home-relative)."""
    out: list[list[float]] = []
    for it in items:
        if it.command not in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF,
                              mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LAND):
            continue
        if it.frame in GLOBAL_FRAMES:
            if home is None or (it.x == 0 and it.y == 0):
                continue
            e, n = latlon_to_enu(it.x, it.y, home[0], home[1], home[2])
            up = it.z if it.frame in _RELATIVE_FRAMES else it.z - home[2]
            out.append([round(float(e), 4), round(float(n), 4), round(float(up), 4)])
        elif it.frame == mavlink.MAV_FRAME_LOCAL_NED:
            out.append([round(it.y, 4), round(it.x, 4), round(-it.z, 4)])
        elif it.frame in LOCAL_FRAMES:
            out.append([round(it.x, 4), round(it.y, 4), round(it.z, 4)])
    return out


class VehicleLink(threading.Thread):
    """One vehicle's link thread (see the module docstring). ``on_home`` is called (on this
    thread) when the vehicle's home changes."""

    def __init__(self, model: VehicleModel, conn_str: str, signing_key: bytes | None = None,
                 connect_timeout_s: float = 10.0, on_home: Callable[[VehicleModel], None] | None = None,
                 vehicle_factory: Callable[..., Vehicle] = connect) -> None:
        super().__init__(name=f"gcs-web-{model.key}", daemon=True)
        self.model = model
        self.conn_str = conn_str
        self.signing_key = signing_key
        self.connect_timeout_s = connect_timeout_s
        self.on_home = on_home
        self._factory = vehicle_factory
        self._actions: queue.Queue[tuple[str, dict[str, Any], concurrent.futures.Future]] = queue.Queue()
        self._stopping = threading.Event()
        self.vehicle: Vehicle | None = None
        self._mission_total: int | None = None
        self._mission_next_s = 0.0
        self._home: list[float] | None = None
        model.set_status(signing=signing_key is not None)

    # -- the page's side -----------------------------------------------------------------------
    def submit(self, name: str, args: dict[str, Any]) -> concurrent.futures.Future:
        """Queue a checked action; the future's result is its one-line report (or the error)."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._actions.put((name, args, fut))
        return fut

    def request_stop(self) -> None:
        """Ask the thread to stop (it wakes every 0.1 s)."""
        self._stopping.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the thread to stop and wait for it (at most ``timeout_s``)."""
        self._stopping.set()
        if self.is_alive():
            self.join(timeout_s)

    # -- the thread ----------------------------------------------------------------------------
    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                v = self._factory(self.conn_str, timeout_s=self.connect_timeout_s, signing_key=self.signing_key)
            except GcsError as e:
                self.model.set_status(link="no vehicle", link_error=str(e))
                self._fail_pending(e)
                self._stopping.wait(RECONNECT_S)
                continue
            self.vehicle = v
            self.model.set_status(link="up", link_error=None)
            try:
                self._serve(v)
            except GcsError as e:
                self.model.set_status(link="lost", link_error=str(e))
                self._fail_pending(e)
            finally:
                v.close()
                self.vehicle = None
            self._stopping.wait(RECONNECT_S)

    def _serve(self, v: Vehicle) -> None:
        # the HEARTBEAT that connect() consumed is in the cache: give it to the model first
        hb = v.last("HEARTBEAT")
        if hb is not None:
            self.model.on_message(hb)
        v.add_listener(self.model.on_message)
        try:
            for name in SHOWN_AT_CONNECT:  # the PARAM_VALUE answers reach the model as they arrive
                try:
                    v.params.get(name, timeout_s=0.5, retries=0)
                except GcsError:
                    pass
            while not self._stopping.is_set():
                v.recv(0.1)
                v.check_link()
                self._home_changed(v)
                self._sync_mission(v)
                self._run_actions(v)
        finally:
            v.remove_listener(self.model.on_message)

    def _home_changed(self, v: Vehicle) -> None:
        home = self.model.status.get("home")
        if home is not None and home != self._home:
            self._home = list(home)
            self._mission_total = None  # global items move with home: download again
            if self.on_home is not None:
                self.on_home(self.model)

    def _sync_mission(self, v: Vehicle) -> None:
        mc = v.mission_current()
        if mc is None or mc.total == self._mission_total or time.monotonic() < self._mission_next_s:
            return
        if mc.total <= 0:
            self._mission_total = mc.total
            self.model.set_status(mission=[])
            return
        try:
            items = v.mission.download(timeout_s=1.0, retries=2)
        except GcsError:
            self._mission_next_s = time.monotonic() + MISSION_RETRY_S  # busy (an upload) or silent
            return
        self._mission_total = mc.total
        self.model.set_status(mission=mission_enu(items, self.model.status.get("home")))

    def _run_actions(self, v: Vehicle) -> None:
        while True:
            try:
                name, args, fut = self._actions.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(actions.run(v, name, args))
            except GcsError as e:
                fut.set_exception(e)
            except Exception as e:  # noqa: BLE001 - the page gets every failure as a message
                fut.set_exception(e)

    def _fail_pending(self, err: Exception) -> None:
        while True:
            try:
                _, _, fut = self._actions.get_nowait()
            except queue.Empty:
                return
            if fut.set_running_or_notify_cancel():
                fut.set_exception(GcsError(f"no link to the vehicle: {err}"))


class LiveFleet:
    """The vehicles ``gcs-web`` connects to: ``connects`` (connection strings), one
    :class:`VehicleLink` and :class:`VehicleModel` each, keys ``v0``, ``v1``, ..."""

    def __init__(self, connects: list[str], signing_key: bytes | None = None, connect_timeout_s: float = 10.0,
                 vehicle_factory: Callable[..., Vehicle] = connect) -> None:
        self.models: dict[str, VehicleModel] = {}
        self.links: dict[str, VehicleLink] = {}
        self._origin: list[float] | None = None
        self._lock = threading.Lock()
        for i, c in enumerate(connects):
            key = f"v{i}"
            self.models[key] = VehicleModel(key, c)
            self.links[key] = VehicleLink(self.models[key], c, signing_key, connect_timeout_s,
                                          on_home=self._place, vehicle_factory=vehicle_factory)

    def _place(self, model: VehicleModel) -> None:
        home = model.status.get("home")
        if home is None:
            return
        with self._lock:
            if self._origin is None:
                self._origin = list(home)
            o = self._origin
        e, n = latlon_to_enu(home[0], home[1], o[0], o[1], o[2])
        model.set_status(offset=[round(float(e), 4), round(float(n), 4), round(home[2] - o[2], 4)])

    def start(self) -> None:
        for link in self.links.values():
            link.start()

    def stop(self) -> None:
        for link in self.links.values():
            link.request_stop()
        for link in self.links.values():
            link.stop()
