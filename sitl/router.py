"""``sitl-router`` / ``python -m sitl.router``: the plant link's zenoh router, for plants and
autopilots on different hosts (``docs/plant-link.md`` "Across hosts (router)").

A Python zenoh session in **router** mode (zenohd is not needed): plants and autopilots connect to
it as zenoh clients (``sitl --router ENDPOINT``, ``autopilot --router ENDPOINT``, or
``link.router``) and reach each other only through it. It uses the link's transport settings
(``link.low_latency``: all three must agree), multicast scouting and gossip off, and, when
configured, TLS (``[link.tls]``, certificate CN ``router``) and the access-control policy of
every instance 0..N-1 (``[link.access]``, ``--instances``; ``autopilot/plant_link/security.py``).

Logs every session that connects or disconnects (its zenoh id, address and certificate name),
prints its endpoints on stdout (``router listening on tcp/...``), and stops cleanly on
SIGINT/SIGTERM. Exit codes: 0 clean stop, 1 zenoh error (e.g. port in use), 2 bad arguments or
configuration.

Examples::

    python -m sitl.router                                    # tcp/127.0.0.1:7446 (or link.router)
    python -m sitl.router --listen tcp/0.0.0.0:7446          # reachable from other hosts
    python -m sitl.router --listen tls/0.0.0.0:7446 --instances 2 \\
        --set link.tls.enabled=true --set link.tls.root_ca=certs/ca.pem \\
        --set 'link.tls.cert=certs/{name}.pem' --set 'link.tls.key=certs/{name}.key' --set link.access.enabled=true
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from typing import Any

log = logging.getLogger("sitl.router")


def build_parser() -> argparse.ArgumentParser:
    from autopilot.configuration import add_config_arguments

    p = argparse.ArgumentParser(prog="sitl-router",
                                description="zenoh router of the plant link (plants and autopilots on other hosts).")
    add_config_arguments(p)
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default link.router, else tcp/127.0.0.1:7446; "
                        "tls/... with link.tls)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable)")
    p.add_argument("--instances", type=int, default=None, metavar="N",
                   help="access control: admit the plants and autopilots of instances 0..N-1 "
                        "(default link.access.instances)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def _describe_link(link: Any) -> str:
    name = getattr(link, "auth_identifier", None)
    cert = f", certificate {name}" if name else ""
    return f"{link.dst} (zid {link.zid}{cert})"


class Router:
    """The router session and its connect/disconnect log; :meth:`close` ends it.

    Connections are logged from zenoh's link events (address, certificate name) and
    disconnections from its transport events (the low-latency transport reports no link removal).
    """

    def __init__(self, config: dict) -> None:
        import zenoh

        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        self.sessions = 0                  # remote sessions (clients, peers, routers) connected now
        self._names: dict[str, str] = {}   # zid -> what its link said (address, certificate)
        self._lock = threading.Lock()
        # history=False: zenoh 1.10's Python binding panics ("no reactor running") when it lists
        # transports or links that already exist (history, info.links()); declared right after
        # open, a session that connected in that instant is only missing from the log.
        self._listeners = [self.session.info.declare_transport_events_listener(self._on_transport, history=False),
                           self.session.info.declare_link_events_listener(self._on_link, history=False)]

    @property
    def zid(self) -> str:
        return str(self.session.info.zid())

    def _on_link(self, event: Any) -> None:
        import zenoh

        if event.kind == zenoh.SampleKind.PUT:
            desc = _describe_link(event.link)
            with self._lock:
                self._names[str(event.link.zid)] = desc
            log.info("connected: %s", desc)

    def _on_transport(self, event: Any) -> None:
        import zenoh

        zid = str(event.transport.zid)
        with self._lock:
            if event.kind == zenoh.SampleKind.PUT:
                self.sessions += 1
                return
            self.sessions = max(0, self.sessions - 1)
            desc = self._names.pop(zid, f"zid {zid}")
            n = self.sessions
        kind = str(event.transport.whatami).split(".")[-1].lower()   # client / peer / router
        log.info("disconnected: %s (%s), %d session(s) left", desc, kind, n)

    def close(self) -> None:
        for listener in self._listeners:
            try:
                listener.undeclare()
            except Exception:  # pragma: no cover - closing anyway
                pass
        self.session.close()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if args.instances is not None and not 1 <= args.instances <= 1000:
        parser.error(f"--instances must be in [1, 1000], got {args.instances}")

    from autopilot.configuration import ConfigError, config_from_args
    from autopilot.plant_link.security import default_router_endpoint, session_config
    from autopilot.plant_link.transport import check_link_files

    try:
        config = config_from_args(args)
        link = config.link
        listen = args.listen or [default_router_endpoint(link)]
        cfg = session_config("router", link, listen=listen, connect=args.connect, instances=args.instances)
        check_link_files(link, "router")
    except ConfigError as exc:
        print(f"sitl-router: configuration error: {exc}", file=sys.stderr)
        return 2

    import zenoh

    try:
        router = Router(cfg)
    except zenoh.ZError as exc:
        log.error("cannot start the router on %s: %s", ", ".join(listen), str(exc).split(" at ")[0])
        return 1
    n = link.access.instances if args.instances is None else args.instances
    security = []
    if link.tls.enabled:
        security.append("mutual TLS" if link.tls.mtls else "TLS")
    if "access_control" in cfg:
        security.append(f"access control for instances 0..{n - 1} of {link.key_prefix}/")
    log.info("router %s: listen %s, connect %s, low latency %s, %s", router.zid, listen, args.connect or "[]",
             "on" if link.low_latency else "off", ", ".join(security) or "no TLS, no access control")
    for ep in listen:
        print(f"router listening on {ep}", flush=True)

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("stop requested (%s)", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        router.close()
        log.info("router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
