"""MAVLink endpoint strings and the default ports of vehicle instance I.

Common layer (``docs/architecture.md`` "Layers"): the autopilot opens these endpoints
(:mod:`autopilot.mavlink.endpoint`), the launcher (``sitl.fleet``, ``sitl.sim_vehicle``) tells
each vehicle's ground station where to find them, from this one rule.

Defaults (:func:`default_endpoints`): ``udpout:127.0.0.1:14550``, ``udpout:127.0.0.1:14540``,
``tcpin:127.0.0.1:5760`` for instance 0; instance I adds ``10 * I`` to the ground-station and TCP
ports and ``I`` to the API port (:data:`DEFAULT_PORT_STEPS`: 14560, 14541, 5770 for instance 1).
"""

from __future__ import annotations

DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540", "tcpin:127.0.0.1:5760")
#: Port step per instance of each default endpoint: ArduPilot's + 10 for the ground-station port
#: and the TCP port, PX4's + 1 for the API port (14540 + I, MAVSDK's ``udp://:14540+I``). A
#: uniform + 10 made instance I's API port 14540 + 10 I the GCS port of instance I - 1, so two
#: vehicles streamed into one UDP port (a client assuming one vehicle per port answered the wrong
#: one). 14540 + I stays clear of every GCS port 14550 + 10 J up to instance 9.
DEFAULT_PORT_STEPS = (10, 1, 10)


def default_endpoints(instance: int = 0) -> list[str]:
    """The default endpoints of vehicle ``instance``: GCS ``udpout`` 14550 + 10 I, API ``udpout``
    14540 + I, ``tcpin`` 5760 + 10 I (:data:`DEFAULT_PORT_STEPS`)."""
    out = []
    for url, step in zip(DEFAULT_ENDPOINTS, DEFAULT_PORT_STEPS):
        kind, host, port = parse_endpoint(url)
        out.append(f"{kind}:{host}:{port + step * instance}")
    return out


def parse_endpoint(url: str) -> tuple[str, str, int]:
    """``"tcpin:127.0.0.1:5760"`` -> ("tcpin", "127.0.0.1", 5760); ValueError if malformed."""
    parts = url.strip().split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcpin", "tcp", "udp"):
        raise ValueError(f"bad MAVLink endpoint {url!r}: expected udpout|udpin|tcpin|tcp:HOST:PORT")
    kind, host, port_s = parts
    if kind == "udp":
        kind = "udpin"
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"bad MAVLink endpoint {url!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"bad MAVLink endpoint {url!r}: port out of range")
    return kind, host, port
