"""``gcs-web``: a live view of the vehicles in the browser, and replay of a .tlog in the same page.

::

    gcs-web                                        # the vehicle on tcp:127.0.0.1:5760
    gcs-web --connect tcp:127.0.0.1:5760 --connect tcp:127.0.0.1:5770   # two vehicles
    gcs-web --count 3                              # sim-vehicle --count 3: instances 0..2
    gcs-web --replay output/helix-.../helix.tlog --no-live               # a log only
    gcs-web --port 0                               # any free port (the URL is printed)

It is a ground station like any other: its own process, MAVLink through :mod:`gcs_tools.api`
(one connection and thread per vehicle, :mod:`gcs_tools.web.live`), so it works against any
vehicle that sends the messages (``docs/mavlink.md``) and its load never reaches the vehicle's
control loop. It serves on loopback (``--host 127.0.0.1``, ``--port 8080``) with aiohttp:

============================ =====================================================================
route                        what
============================ =====================================================================
``GET /``                    the page (``static/index.html``, ``app.js``; three.js and uPlot from
                             ``static/vendor/``, shipped with the project: no CDN)
``GET /ws``                  WebSocket feed, JSON text frames: first ``{"type": "snapshot",
                             "vehicles": {key: snapshot}}``, then ``{"type": "update",
                             "vehicles": [update, ...]}`` at ``--push-hz`` (10) while anything is
                             new (:mod:`gcs_tools.web.model` defines both)
``GET /api/state``           the snapshots, as JSON (for scripts)
``GET /api/status``          each vehicle's status with its row and plan counts, no history
                             (cheap to poll: the main job waits on it for its screenshot)
``POST /api/action``         ``{"vehicle": key, "action": name, "args": {...}}`` (JSON):
                             :mod:`gcs_tools.web.actions`; answers ``{"ok": true, "message"}`` or
                             ``{"ok": false, "error"}`` once the vehicle answered
``POST /api/replay``         a .tlog's bytes (``X-Filename`` header: its name) -> its replay
                             (:mod:`gcs_tools.web.replay`)
``GET /api/replay``          the replay of ``--replay FILE`` (404 without one)
``GET /api/info``            the vehicles' keys and connection strings, the replay file's name
============================ =====================================================================

Requests from another site's page are refused (an ``Origin`` header must name this server; the
POSTs must be JSON or a .tlog body, which a foreign page cannot send without a CORS preflight
that this server never grants). Signing: ``--signing-key`` / ``--signing-passphrase`` sign
every frame the links send (the page's actions included) and accept only signed frames.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")

from aiohttp import WSMsgType, web  # noqa: E402

from gcs_tools.errors import GcsError  # noqa: E402
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402
from gcs_tools.web import actions  # noqa: E402
from gcs_tools.web.live import LiveFleet  # noqa: E402
from gcs_tools.web.replay import MAX_TLOG_BYTES, ReplayError, replay_bytes, replay_tlog  # noqa: E402

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: Seconds an action may take before the page is told it timed out (arming waits up to ~35 s).
ACTION_TIMEOUT_S = 60.0
#: Messages queued for one page before it is dropped as too slow (it reconnects and resyncs).
CLIENT_QUEUE = 200
DEFAULT_PORT = 8080


def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class WebServer:
    """The aiohttp application of ``gcs-web`` over a :class:`LiveFleet` (None: replay only).

    ``push_hz``: updates per second to the pages (at least 0.5); 0: no periodic push, the
    owner calls :meth:`push_once` (tests, which must not race a background pusher)."""

    def __init__(self, fleet: LiveFleet | None, push_hz: float = 10.0, replay_path: Path | None = None,
                 static_dir: Path = STATIC_DIR) -> None:
        self.fleet = fleet
        self.push_period_s: float | None = 1.0 / max(0.5, push_hz) if push_hz > 0 else None
        self.replay_path = replay_path
        self.static_dir = static_dir
        self._clients: set[asyncio.Queue[str | None]] = set()
        self._pusher: asyncio.Task | None = None
        self.app = web.Application(client_max_size=MAX_TLOG_BYTES)
        self.app.add_routes([
            web.get("/", self._index),
            web.get("/ws", self._ws),
            web.get("/api/state", self._state),
            web.get("/api/status", self._status),
            web.get("/api/info", self._info),
            web.post("/api/action", self._action),
            web.post("/api/replay", self._replay_upload),
            web.get("/api/replay", self._replay_file),
            web.static("/static", static_dir, follow_symlinks=False),
        ])
        self.app.on_startup.append(self._on_startup)
        self.app.on_shutdown.append(self._on_shutdown)

    @property
    def models(self) -> dict[str, Any]:
        return {} if self.fleet is None else self.fleet.models

    # -- lifecycle -----------------------------------------------------------------------------
    async def _on_startup(self, _app: web.Application) -> None:
        if self.push_period_s is not None:
            self._pusher = asyncio.create_task(self._push_loop())

    async def _on_shutdown(self, _app: web.Application) -> None:
        if self._pusher is not None:
            self._pusher.cancel()
        for q in list(self._clients):
            q.put_nowait(None)

    async def _push_loop(self) -> None:
        period = self.push_period_s or 0.1
        while True:
            await asyncio.sleep(period)
            self.push_once()

    def push_once(self) -> int:
        """Send what is new to every page; returns how many vehicles had news."""
        updates = [u for u in (m.take_update() for m in self.models.values()) if u is not None]
        if updates:
            self._broadcast(_dumps({"type": "update", "vehicles": updates}))
        return len(updates)

    def _broadcast(self, text: str) -> None:
        for q in list(self._clients):
            try:
                q.put_nowait(text)
            except asyncio.QueueFull:  # a page that does not keep up: drop it, it resyncs
                self._clients.discard(q)
                while not q.empty():
                    q.get_nowait()
                q.put_nowait(None)

    # -- checks --------------------------------------------------------------------------------
    @staticmethod
    def _same_origin(request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        return origin is None or origin in (f"http://{request.host}", f"https://{request.host}")

    def _refuse_foreign(self, request: web.Request) -> None:
        if not self._same_origin(request):
            raise web.HTTPForbidden(text="requests from another site are refused")

    # -- routes --------------------------------------------------------------------------------
    async def _index(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(self.static_dir / "index.html", headers={"Cache-Control": "no-cache"})

    async def _info(self, _request: web.Request) -> web.Response:
        return web.json_response({
            "vehicles": [{"key": k, "connect": m.connect} for k, m in self.models.items()],
            "replay": None if self.replay_path is None else self.replay_path.name,
            "push_hz": round(1.0 / self.push_period_s, 3) if self.push_period_s else 0.0,
        }, dumps=_dumps)

    async def _state(self, _request: web.Request) -> web.Response:
        return web.json_response({k: m.snapshot() for k, m in self.models.items()}, dumps=_dumps)

    async def _status(self, _request: web.Request) -> web.Response:
        return web.json_response({k: m.status_brief() for k, m in self.models.items()}, dumps=_dumps)

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        self._refuse_foreign(request)
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        q: asyncio.Queue[str | None] = asyncio.Queue(CLIENT_QUEUE)
        # no await between the snapshot and joining the broadcast: snapshot + updates = every row once
        q.put_nowait(_dumps({"type": "snapshot", "vehicles": {k: m.snapshot() for k, m in self.models.items()}}))
        self._clients.add(q)
        sender = asyncio.create_task(self._send_queue(ws, q))
        try:
            async for msg in ws:  # the page sends nothing but pings; read to see it close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(q)
            sender.cancel()
        return ws

    @staticmethod
    async def _send_queue(ws: web.WebSocketResponse, q: asyncio.Queue[str | None]) -> None:
        while True:
            text = await q.get()
            if text is None or ws.closed:
                await ws.close()
                return
            try:
                await ws.send_str(text)
            except (ConnectionError, RuntimeError):
                return

    async def _action(self, request: web.Request) -> web.Response:
        self._refuse_foreign(request)
        if request.content_type != "application/json":
            raise web.HTTPUnsupportedMediaType(text="send the action as application/json")
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            raise web.HTTPBadRequest(text="the body is not JSON") from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text="the body must be a JSON object")
        key = body.get("vehicle")
        if self.fleet is None or key not in self.fleet.links:
            raise web.HTTPNotFound(text=f"no live vehicle {key!r}")
        name = str(body.get("action", ""))
        try:
            args = actions.check(name, body.get("args") or {})
        except actions.ActionError as e:
            return web.json_response({"ok": False, "error": str(e)}, status=400)
        fut = self.fleet.links[key].submit(name, args)
        try:
            message = await asyncio.wait_for(asyncio.wrap_future(fut), ACTION_TIMEOUT_S)
        except asyncio.TimeoutError:
            return web.json_response({"ok": False, "error": f"{name}: no answer within {ACTION_TIMEOUT_S:g} s"})
        except GcsError as e:
            return web.json_response({"ok": False, "error": f"{name}: {e}"})
        except Exception as e:  # noqa: BLE001 - every failure goes back to the page
            return web.json_response({"ok": False, "error": f"{name}: {type(e).__name__}: {e}"})
        return web.json_response({"ok": True, "message": message})

    async def _replay_upload(self, request: web.Request) -> web.Response:
        self._refuse_foreign(request)
        if request.content_type in ("application/x-www-form-urlencoded", "multipart/form-data", "text/plain"):
            raise web.HTTPUnsupportedMediaType(text="send the .tlog as application/octet-stream")
        data = await request.read()
        name = Path(request.headers.get("X-Filename", "upload.tlog")).name
        try:
            result = await asyncio.get_running_loop().run_in_executor(None, replay_bytes, data, name)
        except ReplayError as e:
            return web.json_response({"error": str(e)}, status=400)
        return web.json_response(result, dumps=_dumps)

    async def _replay_file(self, _request: web.Request) -> web.Response:
        if self.replay_path is None:
            raise web.HTTPNotFound(text="gcs-web was started without --replay")
        try:
            result = await asyncio.get_running_loop().run_in_executor(None, replay_tlog, self.replay_path)
        except (ReplayError, OSError) as e:
            return web.json_response({"error": str(e)}, status=400)
        return web.json_response(result, dumps=_dumps)


def instance_connects(count: int, host: str = "127.0.0.1") -> list[str]:
    """The TCP endpoints of ``sim-vehicle --count N``'s instances 0..N-1 (5760 + 10 I)."""
    return [f"tcp:{host}:{5760 + 10 * i}" for i in range(count)]


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gcs-web", description="Live view of MAVLink vehicles in the browser; "
                                 "replay of a .tlog in the same page.")
    ap.add_argument("--connect", action="append", default=[], metavar="URL",
                    help="a vehicle's pymavlink connection string (repeatable; default tcp:127.0.0.1:5760)")
    ap.add_argument("--count", type=int, default=None, metavar="N",
                    help="connect to sim-vehicle instances 0..N-1 (tcp:127.0.0.1:5760+10I)")
    ap.add_argument("--no-live", action="store_true", help="connect to no vehicle (replay only)")
    ap.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback 127.0.0.1)")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; 0: any free)")
    ap.add_argument("--replay", type=Path, default=None, metavar="TLOG", help="a .tlog the page opens at start")
    ap.add_argument("--push-hz", type=float, default=10.0, help="updates per second to the page (default 10)")
    ap.add_argument("--connect-timeout-s", type=float, default=10.0,
                    help="seconds to wait for a vehicle HEARTBEAT per attempt (it retries)")
    add_signing_arguments(ap)
    return ap


async def serve(server: WebServer, host: str, port: int, stop: asyncio.Event,
                started: Callable[[str], None] | None = None) -> None:
    """Serve ``server`` until ``stop`` is set; prints the URL (with the port actually bound) and
    then calls ``started(url)``."""
    out = sys.stdout  # the real one: pymavlink's connect redirects sys.stdout process-wide for a moment
    runner = web.AppRunner(server.app, handle_signals=False, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    bound = runner.addresses[0][1] if runner.addresses else port
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/"
    print(f"gcs-web: live view at {url}", file=out, flush=True)
    if started is not None:
        started(url)
    try:
        await stop.wait()
    finally:
        await runner.cleanup()


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    connects = list(a.connect)
    if a.count is not None:
        connects += instance_connects(a.count)
    if not connects and not a.no_live:
        connects = ["tcp:127.0.0.1:5760"]
    if a.no_live:
        connects = []
    if a.replay is not None and not a.replay.is_file():
        print(f"gcs-web: error: no such file {a.replay}", file=sys.stderr)
        return 2
    if a.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"gcs-web: warning: serving on {a.host}, beyond loopback: anyone who reaches it can arm the "
              "vehicles", file=sys.stderr)
    fleet = LiveFleet(connects, signing_key(a), a.connect_timeout_s) if connects else None
    server = WebServer(fleet, a.push_hz, a.replay)

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:  # the links start once the page can be served (and the URL is printed)
            await serve(server, a.host, a.port, stop, started=lambda _url: fleet.start() if fleet else None)
        finally:
            if fleet is not None:
                await loop.run_in_executor(None, fleet.stop)

    try:
        asyncio.run(run())
    except OSError as e:
        print(f"gcs-web: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
