"""The ``[link]`` section (``config/link.toml``): the plant link's configuration.

Part of the plant-link package (the common layer, ``docs/architecture.md`` "Layers"): both ends
of the link read it. ``docs/plant-link.md`` describes what each key does on the wire.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param
from autopilot.plant_link.security import template_error


@dataclass(frozen=True)
class LinkTlsConfig:
    """zenoh TLS on the plant link (``docs/plant-link.md`` "Security"); off by default.

    ``cert`` and ``key`` are path templates: ``{name}`` becomes the role's certificate common
    name (``plant-<I>``, ``autopilot-<I>``, ``router``), ``{role}`` and ``{instance}`` its parts, so
    one ``link.toml`` serves every process. Relative paths are relative to the working directory.
    """

    enabled: bool = param(False, doc="TLS on every plant-link endpoint (tls/HOST:PORT locators)")
    root_ca: str = param("", doc="PEM file of the CA that signs every plant-link certificate (the only trusted root)")
    cert: str = param("", doc="PEM certificate of this process; template with {name}, {role}, {instance}")
    key: str = param("", doc="PEM (PKCS#8) private key of this process; template like cert")
    mtls: bool = param(True, doc="mutual TLS: both ends show a certificate of the CA (needed by access control)")
    verify_name: bool = param(True, doc="check that the listening side's certificate names the host connected to")

    def validate(self) -> None:
        if not self.enabled:
            return
        for key in ("root_ca", "cert", "key"):
            value = getattr(self, key)
            if not value.strip():
                raise ConfigError(f"link.tls.enabled is true but link.tls.{key} is empty", key=f"link.tls.{key}")
            why = template_error(value) if key != "root_ca" else None
            if why:
                raise ConfigError(f"{value!r}: {why}", key=f"link.tls.{key}")
            # a template is checked for each process when its session opens (the role is known then)
            if "{" not in value and not os.path.isfile(os.path.expanduser(value)):
                raise ConfigError(f"file {value!r} does not exist", key=f"link.tls.{key}")


@dataclass(frozen=True)
class LinkAccessConfig:
    """Access control by key expression (``docs/plant-link.md`` "Security"): a plant may only
    publish sensors, truth and clock of its own instance and read its commands and SIM settings,
    an autopilot the reverse; enforced by the router when routed, by both peers otherwise."""

    enabled: bool = param(False, doc="enforce the per-role, per-instance policy (needs link.tls with mtls)")
    instances: int = param(1, lo=1, hi=1000, doc="router: serve instances 0..instances-1 (sitl-router --instances)")


@dataclass(frozen=True)
class LinkConfig:
    """zenoh plant link between ``sitl`` and ``autopilot``."""

    listen_host: str = param("127.0.0.1", doc="host the plant listens on (loopback by default)")
    base_port: int = param(7447, lo=1024, hi=65000, doc="zenoh TCP port of instance 0; instance I uses base_port + I")
    key_prefix: str = param("quad", doc="key space root; keys are <key_prefix>/<instance>/...")
    command_timeout_s: float = param(0.25, unit="s", lo=0.001, hi=60.0, doc="free-running mode only (never lockstep): cut motors after no command for this long")
    lockstep_resend_s: float = param(0.2, unit="s", lo=0.001, hi=60.0, doc="lockstep: resend the sensor frame if unanswered this long")
    publish_truth: bool = param(True, doc="publish ground truth on <prefix>/<i>/truth")
    plan_rate_hz: float = param(10.0, unit="Hz", lo=0.0, hi=1000.0, doc="autopilot: publish the controller plan (both MPCs' horizons) on <prefix>/<i>/plan at this simulated rate, at most once per outer MPC step; 0: off")
    low_latency: bool = param(True, doc="zenoh low-latency unicast transport (both ends and any router must agree)")
    router: str = param("", doc="zenoh router endpoint both ends connect to as clients, e.g. tcp/10.0.0.1:7446 "
                                "(empty: direct peer link, the plant listens)")
    tls: LinkTlsConfig = LinkTlsConfig()
    access: LinkAccessConfig = LinkAccessConfig()

    def validate(self) -> None:
        router = self.router.strip()
        if router and not re.fullmatch(r"(tcp|tls)/[^/\s]+:\d{1,5}", router):
            raise ConfigError(f"{router!r} is not a zenoh endpoint tcp/HOST:PORT or tls/HOST:PORT", key="link.router")
        if router and (router.startswith("tls/") != self.tls.enabled):
            raise ConfigError(f"{router!r}: use a tls/ endpoint exactly when link.tls.enabled is true",
                              key="link.router")
        if self.access.enabled and not (self.tls.enabled and self.tls.mtls):
            raise ConfigError("access control identifies peers by their certificate: it needs "
                              "link.tls.enabled = true and link.tls.mtls = true", key="link.access.enabled")
