"""The plant link's zenoh session configurations: topology (direct peer link or through a
router), TLS / mutual TLS, and access control by key expression (``docs/plant-link.md``
"Across hosts (router)" and "Security (TLS, access control)").

Pure: builds plain dicts (zenoh's JSON5 configuration as Python data) from a
:class:`~autopilot.configuration.schema.LinkConfig`; no zenoh import, no I/O (checking that the
certificate files exist is the caller's, :mod:`autopilot.plant_link.transport`).

Roles and what each may do on instance ``I`` (``<p>`` = ``link.key_prefix``):

=============  ========================================  ========================================
role           may publish (``put``)                     may subscribe (``declare_subscriber``)
=============  ========================================  ========================================
plant          ``<p>/I/sensors``, ``truth``, ``clock``   ``<p>/I/command``, ``<p>/I/sim``
autopilot      ``<p>/I/command``, ``<p>/I/sim``          ``<p>/I/sensors``, ``truth``, ``clock``
=============  ========================================  ========================================

and the plant's liveliness token ``<p>/I/alive``: the plant may declare it (``liveliness_token``),
the autopilot may watch it (``declare_liveliness_subscriber``); no liveliness queries.

Certificates name the role and instance in their common name: ``plant-<I>``, ``autopilot-<I>``,
``router`` (:func:`common_name`; ``python -m sitl.certs`` makes them). zenoh's access control
identifies a remote session by that common name (``cert_common_names``), so access control needs
mutual TLS (a client that shows no certificate has no name to match).

Where the policy is enforced:

- **routed** (``link.router`` set): plant and autopilot are zenoh *clients* whose only link is
  the router, so the router (``sitl.router``) enforces the policy for every instance it serves
  (``link.access.instances``): it admits from ``plant-I`` only the plant's puts and
  subscriptions of instance I, from ``autopilot-I`` only the autopilot's, and forwards to each
  only what its role may receive. Everything else (other names, other instances, queries,
  liveliness other than the plant's token) is denied. The clients enforce nothing: their single peer is the router, and a
  client cannot bypass it (clients do not connect to each other).
- **direct peer link**: there is no router, so each end enforces its half: the plant admits only
  ``autopilot-I`` with the autopilot's rights, the autopilot admits only ``plant-I`` with the
  plant's rights. A peer with another certificate of the same CA (e.g. ``autopilot-1`` against
  plant 0) can open a session but nothing it publishes is delivered and nothing is sent to it.
"""

from __future__ import annotations

import os
import re
from typing import TYPE_CHECKING, Iterable, Sequence

from autopilot.config_loader import ConfigError

if TYPE_CHECKING:
    from autopilot.plant_link.config import LinkConfig, LinkTlsConfig

ROLES = ("plant", "autopilot", "router")
PLANT_PUBLISHES = ("sensors", "truth", "clock")
AUTOPILOT_PUBLISHES = ("command", "sim")
#: the plant's liveliness token, ``<p>/I/alive`` (declared by the plant, watched by the autopilot)
LIVELINESS_KEY = "alive"
DEFAULT_ROUTER_PORT = 7446
# zenoh waits this long per attempt when a client opens its session against a router; the
# transport retries until the router answers (so either side may start first).
CLIENT_ATTEMPT_TIMEOUT_MS = 1000
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")


class LinkSecurityError(ConfigError):
    """An inconsistent link configuration (e.g. a plain ``tcp/`` endpoint with TLS on); names the
    configuration key at fault (``key``)."""


def common_name(role: str, instance: int | None = None) -> str:
    """The certificate common name of a role: ``router``, ``plant-<I>`` or ``autopilot-<I>``."""
    if role == "router":
        return "router"
    if role not in ("plant", "autopilot"):
        raise ValueError(f"unknown role {role!r}: expected one of {ROLES}")
    if instance is None or int(instance) < 0:
        raise ValueError(f"role {role!r} needs an instance >= 0")
    return f"{role}-{int(instance)}"


def template_error(template: str) -> str | None:
    """Why ``template`` is not a valid certificate path template (None if it is): the only
    placeholders are ``{name}`` (the common name), ``{role}`` and ``{instance}``."""
    for m in _PLACEHOLDER.finditer(template):
        if m.group(1) not in ("name", "role", "instance"):
            return f"unknown placeholder {{{m.group(1)}}} (allowed: {{name}}, {{role}}, {{instance}})"
    stripped = _PLACEHOLDER.sub("", template)
    if "{" in stripped or "}" in stripped:
        return "unbalanced '{' or '}'"
    return None


def resolve_path(template: str, role: str, instance: int | None = None) -> str:
    """A certificate/key path template with ``{name}``, ``{role}``, ``{instance}`` filled in for
    one role (``~`` expanded; relative paths stay relative to the working directory)."""
    name = common_name(role, instance)
    inst = "" if instance is None else str(int(instance))
    out = _PLACEHOLDER.sub(lambda m: {"name": name, "role": role, "instance": inst}[m.group(1)], template)
    return os.path.expanduser(out)


def tls_files(tls: LinkTlsConfig, role: str, instance: int | None = None) -> dict[str, str]:
    """The TLS files of one role: config key -> resolved path (``link.tls.root_ca``, ``.cert``,
    ``.key``)."""
    return {
        "link.tls.root_ca": os.path.expanduser(tls.root_ca),
        "link.tls.cert": resolve_path(tls.cert, role, instance),
        "link.tls.key": resolve_path(tls.key, role, instance),
    }


def tls_fragment(tls: LinkTlsConfig, role: str, instance: int | None = None) -> dict:
    """zenoh ``transport.link.tls`` of one role: the same certificate for the links it accepts
    (``listen_*``) and those it opens (``connect_*``), the project CA as the only root, mutual TLS
    (``enable_mtls``) and server-name verification (``verify_name_on_connect``) as configured."""
    files = tls_files(tls, role, instance)
    return {
        "root_ca_certificate": files["link.tls.root_ca"],
        "listen_certificate": files["link.tls.cert"],
        "listen_private_key": files["link.tls.key"],
        "connect_certificate": files["link.tls.cert"],
        "connect_private_key": files["link.tls.key"],
        "enable_mtls": bool(tls.mtls),
        "verify_name_on_connect": bool(tls.verify_name),
    }


def role_keys(prefix: str, instance: int, names: Iterable[str]) -> list[str]:
    return [f"{prefix}/{int(instance)}/{n}" for n in names]


def remote_rules(remote_role: str, instance: int, prefix: str) -> list[dict]:
    """Access-control rules for a remote session of ``remote_role`` and ``instance``, as seen by
    the session that enforces them: what it may send (ingress ``put`` of its own messages,
    ``declare_subscriber`` of what it reads) and what is sent to it (egress ``put`` of what it
    reads, ``declare_subscriber`` of what it publishes, so its publishers see their readers)."""
    if remote_role == "plant":
        sends, reads = PLANT_PUBLISHES, AUTOPILOT_PUBLISHES
    elif remote_role == "autopilot":
        sends, reads = AUTOPILOT_PUBLISHES, PLANT_PUBLISHES
    else:
        raise ValueError(f"no access rules for role {remote_role!r}")
    cn = common_name(remote_role, instance)
    send_keys, read_keys = role_keys(prefix, instance, sends), role_keys(prefix, instance, reads)

    def rule(what: str, message: str, flow: str, keys: list[str]) -> dict:
        return {"id": f"{cn}/{what}", "permission": "allow", "messages": [message], "flows": [flow],
                "key_exprs": keys}

    rules = [
        rule("put-in", "put", "ingress", send_keys),
        rule("subscribe-in", "declare_subscriber", "ingress", read_keys),
        rule("put-out", "put", "egress", read_keys),
        rule("subscribe-out", "declare_subscriber", "egress", send_keys),
    ]
    # the plant's liveliness token (``<p>/I/alive``): the plant declares it, the autopilot watches it
    alive = role_keys(prefix, instance, (LIVELINESS_KEY,))
    if remote_role == "plant":
        rules += [rule("alive-in", "liveliness_token", "ingress", alive),
                  rule("alive-watch-out", "declare_liveliness_subscriber", "egress", alive)]
    else:
        rules += [rule("alive-watch-in", "declare_liveliness_subscriber", "ingress", alive),
                  rule("alive-out", "liveliness_token", "egress", alive)]
    return rules


def admitted_remotes(role: str, instance: int | None, instances: int) -> list[tuple[str, int]]:
    """The (role, instance) remotes a session of ``role`` admits: the plant its autopilot, the
    autopilot its plant, the router every plant and autopilot of instances 0..instances-1."""
    if role == "plant":
        return [("autopilot", int(instance or 0))]
    if role == "autopilot":
        return [("plant", int(instance or 0))]
    if role == "router":
        return [(r, i) for i in range(int(instances)) for r in ("plant", "autopilot")]
    raise ValueError(f"unknown role {role!r}: expected one of {ROLES}")


def access_control_fragment(role: str, prefix: str, instance: int | None = None, instances: int = 1) -> dict:
    """zenoh ``access_control`` of a session of ``role``: default deny, one subject per admitted
    remote (matched by certificate common name) with that remote's :func:`remote_rules`."""
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for remote, i in admitted_remotes(role, instance, instances):
        cn = common_name(remote, i)
        these = remote_rules(remote, i, prefix)
        rules.extend(these)
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": f"policy/{cn}", "rules": [r["id"] for r in these], "subjects": [cn]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def is_routed(link: LinkConfig) -> bool:
    """True when plant and autopilot meet at a router (``link.router`` set)."""
    return bool(link.router.strip())


def scheme(link: LinkConfig) -> str:
    """The locator scheme of the link's default endpoints: ``tls`` with TLS on, else ``tcp``."""
    return "tls" if link.tls.enabled else "tcp"


def default_router_endpoint(link: LinkConfig) -> str:
    """Where ``sitl.router`` listens by default: ``link.router`` if set, else loopback port 7446."""
    return link.router.strip() or f"{scheme(link)}/127.0.0.1:{DEFAULT_ROUTER_PORT}"


def plant_endpoints(link: LinkConfig, instance: int, listen: Sequence[str] | None = None,
                    connect: Sequence[str] = ()) -> tuple[list[str], list[str]]:
    """(listen, connect) of the plant. Direct link: listen on
    ``<scheme>/<link.listen_host>:<link.base_port + I>`` unless ``listen`` is given. Routed: listen
    nowhere unless ``listen`` is given, connect to the router (then ``connect``)."""
    if is_routed(link):
        return (list(listen) if listen is not None else []), [link.router.strip(), *connect]
    default = [f"{scheme(link)}/{link.listen_host}:{link.base_port + int(instance)}"]
    return (list(listen) if listen is not None else default), list(connect)


def autopilot_endpoints(link: LinkConfig, instance: int, connect: Sequence[str] | None = None,
                        listen: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """(listen, connect) of the autopilot. Direct link: connect to the plant's default endpoint
    unless ``connect`` is given. Routed: connect to the router (then ``connect``)."""
    if is_routed(link):
        return list(listen or []), [link.router.strip(), *(connect or [])]
    default = [f"{scheme(link)}/{link.listen_host}:{link.base_port + int(instance)}"]
    return list(listen or []), (list(connect) if connect else default)


def check_endpoints(link: LinkConfig, endpoints: Iterable[str], option: str) -> None:
    """Raise :class:`LinkSecurityError` if an endpoint does not fit the TLS setting: with
    ``link.tls.enabled`` every endpoint must be ``tls/`` (a ``tcp/`` one would silently bypass
    the certificates); without it a ``tls/`` endpoint has no certificates to use."""
    for ep in endpoints:
        proto = ep.split("/", 1)[0] if "/" in ep else ""
        if link.tls.enabled and proto != "tls":
            raise LinkSecurityError(f"{option} {ep!r}: link.tls.enabled is true, so every endpoint must be "
                                    f"tls/HOST:PORT (a {proto or 'bare'} endpoint would bypass TLS)",
                                    key="link.tls.enabled")
        if not link.tls.enabled and proto == "tls":
            raise LinkSecurityError(f"{option} {ep!r}: a tls/ endpoint needs link.tls.enabled = true and its "
                                    f"certificates", key="link.tls.enabled")


def session_config(role: str, link: LinkConfig, *, listen: Sequence[str], connect: Sequence[str],
                   instance: int | None = None, instances: int | None = None,
                   connect_timeout_s: float | None = None) -> dict:
    """The complete zenoh configuration (as a dict) of one session of the plant link.

    Args:
        role: ``plant``, ``autopilot`` or ``router``.
        link: the ``[link]`` configuration (topology, TLS, access control, low latency).
        listen, connect: the session's endpoints (:func:`plant_endpoints`, ...).
        instance: the vehicle instance (plant, autopilot).
        instances: the router's instances 0..N-1 (default ``link.access.instances``).
        connect_timeout_s: peer: None opens at once and keeps retrying in the background, a
            number waits that long for the connection and fails; client (routed): the time of one
            attempt (None: :data:`CLIENT_ATTEMPT_TIMEOUT_MS`, the transport retries).

    Mode: the router ``router``; plant and autopilot ``client`` when routed, else ``peer``.
    Always: multicast scouting and gossip off (only the configured endpoints are used), the
    low-latency unicast transport when ``link.low_latency`` (router included).
    """
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: expected one of {ROLES}")
    mode = "router" if role == "router" else ("client" if is_routed(link) else "peer")
    check_endpoints(link, listen, "listen endpoint")
    check_endpoints(link, connect, "connect endpoint")
    cfg: dict = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
    }
    if mode != "peer":
        # gossip would tell clients about each other's locators; keep every path through the router
        cfg["scouting"]["gossip"] = {"enabled": False}
    transport: dict = {}
    if link.low_latency:
        # zenoh's low-latency unicast transport (no batching, no QoS lanes): lockstep round trips
        # median ~180 us instead of ~260 us, p99 halved, on this machine (docs/plant-link.md).
        # Both ends (and any router between them) must use the same setting.
        transport["unicast"] = {"lowlatency": True, "qos": {"enabled": False}}
    if link.tls.enabled:
        transport["link"] = {"tls": tls_fragment(link.tls, role, instance)}
    if transport:
        cfg["transport"] = transport
    if link.access.enabled and (role == "router" or mode == "peer"):
        n = link.access.instances if instances is None else int(instances)
        cfg["access_control"] = access_control_fragment(role, link.key_prefix, instance, n)
    if mode == "client":
        attempt_ms = CLIENT_ATTEMPT_TIMEOUT_MS if connect_timeout_s is None else connect_timeout_s * 1000
        cfg["connect"]["timeout_ms"] = max(1, int(round(attempt_ms)))
        cfg["connect"]["exit_on_failure"] = True
    elif connect and connect_timeout_s is not None:
        cfg["connect"]["timeout_ms"] = max(1, int(round(connect_timeout_s * 1000)))
        cfg["connect"]["exit_on_failure"] = True
    return cfg
