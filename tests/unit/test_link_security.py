"""The plant link's session configurations (``autopilot/plant_link/security.py``): topology
(direct peer link or through a router), TLS / mutual TLS fragments, the access-control policy of
every role and instance, and the ``[link]`` validation (errors name the file and the key).

Every configuration built here is also handed to zenoh's own parser, so a key zenoh does not
know fails the test.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from autopilot.configuration import ConfigError, load_config
from autopilot.configuration.schema import LinkAccessConfig, LinkConfig, LinkTlsConfig
from autopilot.plant_link import security as sec
from autopilot.plant_link.transport import _zenoh_config_dict, check_link_files


def _zenoh_accepts(cfg: dict) -> None:
    import zenoh

    zenoh.Config.from_json5(json.dumps(cfg))


@pytest.fixture
def certs(tmp_path: Path) -> Path:
    """Placeholder PEM files named like sitl.certs' output (the content is not read here)."""
    d = tmp_path / "certs"
    d.mkdir()
    for name in ("ca", "router", "plant-0", "autopilot-0", "plant-1", "autopilot-1"):
        (d / f"{name}.pem").write_text("-----BEGIN CERTIFICATE-----\n")
        if name != "ca":
            (d / f"{name}.key").write_text("-----BEGIN PRIVATE KEY-----\n")
    return d


def _secure(certs: Path, *, access: bool = True, router: str = "") -> LinkConfig:
    tls = LinkTlsConfig(enabled=True, root_ca=str(certs / "ca.pem"), cert=str(certs / "{name}.pem"),
                        key=str(certs / "{name}.key"))
    return LinkConfig(router=router, tls=tls, access=LinkAccessConfig(enabled=access, instances=2))


# ---- defaults are unchanged -------------------------------------------------------------------

def test_default_link_is_the_plain_loopback_peer_link() -> None:
    link = load_config().link
    assert not link.router and not link.tls.enabled and not link.access.enabled
    assert sec.plant_endpoints(link, 0) == (["tcp/127.0.0.1:7447"], [])
    assert sec.autopilot_endpoints(link, 1) == ([], ["tcp/127.0.0.1:7448"])
    plant = sec.session_config("plant", link, listen=["tcp/127.0.0.1:7447"], connect=[], instance=0)
    # byte for byte the configuration the page documents (and the one before this module existed)
    assert plant == _zenoh_config_dict(["tcp/127.0.0.1:7447"], [], None, True)
    ap = sec.session_config("autopilot", link, listen=[], connect=["tcp/127.0.0.1:7447"], instance=0,
                            connect_timeout_s=2.0)
    assert ap == _zenoh_config_dict([], ["tcp/127.0.0.1:7447"], 2.0, True)
    assert "access_control" not in plant and "link" not in plant["transport"]


# ---- topology -------------------------------------------------------------------------------

def test_routed_link_makes_both_ends_clients_of_the_router() -> None:
    link = LinkConfig(router="tcp/10.0.0.1:7446")
    listen, connect = sec.plant_endpoints(link, 3)
    assert listen == [] and connect == ["tcp/10.0.0.1:7446"]   # the plant listens nowhere
    assert sec.plant_endpoints(link, 3, ["tcp/0.0.0.0:7450"], ["tcp/10.0.0.2:7446"]) == (
        ["tcp/0.0.0.0:7450"], ["tcp/10.0.0.1:7446", "tcp/10.0.0.2:7446"])
    assert sec.autopilot_endpoints(link, 3) == ([], ["tcp/10.0.0.1:7446"])
    for role in ("plant", "autopilot"):
        cfg = sec.session_config(role, link, listen=[], connect=["tcp/10.0.0.1:7446"], instance=3)
        assert cfg["mode"] == "client"
        assert cfg["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
        # a client cannot open without its router: one bounded attempt each time, retried by the caller
        assert cfg["connect"]["timeout_ms"] == sec.CLIENT_ATTEMPT_TIMEOUT_MS and cfg["connect"]["exit_on_failure"]
        assert cfg["transport"]["unicast"] == {"lowlatency": True, "qos": {"enabled": False}}
        _zenoh_accepts(cfg)
    r = sec.session_config("router", link, listen=[sec.default_router_endpoint(link)], connect=[])
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tcp/10.0.0.1:7446"]
    assert r["transport"]["unicast"]["lowlatency"] is True   # the router must match both ends
    _zenoh_accepts(r)
    assert sec.default_router_endpoint(LinkConfig()) == "tcp/127.0.0.1:7446"


def test_low_latency_off_reaches_the_router_too() -> None:
    link = LinkConfig(router="tcp/127.0.0.1:7446", low_latency=False)
    for role in ("plant", "autopilot", "router"):
        assert "transport" not in sec.session_config(role, link, listen=[], connect=["tcp/127.0.0.1:7446"])


# ---- TLS ------------------------------------------------------------------------------------

def test_tls_fragment_per_role_with_name_templates(certs: Path) -> None:
    link = _secure(certs, access=False)
    assert sec.plant_endpoints(link, 1) == (["tls/127.0.0.1:7448"], [])
    assert sec.autopilot_endpoints(link, 1) == ([], ["tls/127.0.0.1:7448"])
    cfg = sec.session_config("autopilot", link, listen=[], connect=["tls/127.0.0.1:7448"], instance=1)
    tls = cfg["transport"]["link"]["tls"]
    assert tls == {
        "root_ca_certificate": str(certs / "ca.pem"),
        "listen_certificate": str(certs / "autopilot-1.pem"), "listen_private_key": str(certs / "autopilot-1.key"),
        "connect_certificate": str(certs / "autopilot-1.pem"), "connect_private_key": str(certs / "autopilot-1.key"),
        "enable_mtls": True, "verify_name_on_connect": True,
    }
    _zenoh_accepts(cfg)
    r = sec.session_config("router", link, listen=["tls/0.0.0.0:7446"], connect=[])
    assert r["transport"]["link"]["tls"]["listen_certificate"] == str(certs / "router.pem")
    assert sec.resolve_path("c/{role}_{instance}.pem", "plant", 4) == "c/plant_4.pem"


def test_tls_on_refuses_plain_tcp_endpoints_and_tls_off_refuses_tls_ones(certs: Path) -> None:
    link = _secure(certs, access=False)
    with pytest.raises(sec.LinkSecurityError, match="bypass TLS") as e:
        sec.session_config("plant", link, listen=["tcp/127.0.0.1:7447"], connect=[], instance=0)
    assert e.value.key == "link.tls.enabled" and isinstance(e.value, ConfigError)
    with pytest.raises(sec.LinkSecurityError, match="needs link.tls.enabled"):
        sec.session_config("autopilot", LinkConfig(), listen=[], connect=["tls/127.0.0.1:7447"], instance=0)


def test_missing_certificate_file_of_a_role_names_the_key_and_path(certs: Path) -> None:
    link = _secure(certs)
    check_link_files(link, "plant", 1)
    check_link_files(link, "router")
    with pytest.raises(sec.LinkSecurityError, match=r"link.tls.cert.*plant-7.pem.*does not exist") as e:
        check_link_files(link, "plant", 7)
    assert e.value.key == "link.tls.cert"
    (certs / "autopilot-0.key").unlink()
    with pytest.raises(sec.LinkSecurityError, match=r"link.tls.key.*autopilot-0.key"):
        check_link_files(link, "autopilot", 0)


# ---- access control -------------------------------------------------------------------------

def _allowed(acl: dict, subject: str, message: str, flow: str) -> set[str]:
    """The keys ``acl`` allows for ``message`` in ``flow`` from/to the session named ``subject``."""
    rules = {r["id"]: r for r in acl["rules"]}
    out: set[str] = set()
    for pol in acl["policies"]:
        subjects = [s for s in acl["subjects"] if s["id"] in pol["subjects"]]
        if not any(subject in s["cert_common_names"] for s in subjects):
            continue
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and message in r["messages"] and flow in r["flows"]:
                out.update(r["key_exprs"])
    return out


def test_router_policy_each_role_only_its_own_instance_and_direction() -> None:
    acl = sec.access_control_fragment("router", "quad", instances=2)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == {"plant-0", "autopilot-0", "plant-1", "autopilot-1"}
    assert len({r["id"] for r in acl["rules"]}) == len(acl["rules"])   # rule ids unique
    for i in (0, 1):
        p, a = f"plant-{i}", f"autopilot-{i}"
        sensors = {f"quad/{i}/sensors", f"quad/{i}/truth", f"quad/{i}/clock"}
        commands = {f"quad/{i}/command", f"quad/{i}/sim"}
        assert _allowed(acl, p, "put", "ingress") == sensors
        assert _allowed(acl, p, "declare_subscriber", "ingress") == commands
        assert _allowed(acl, p, "put", "egress") == commands
        assert _allowed(acl, a, "put", "ingress") == commands
        assert _allowed(acl, a, "declare_subscriber", "ingress") == sensors
        assert _allowed(acl, a, "put", "egress") == sensors
        # liveliness: only the plant's token, declared by the plant and watched by the autopilot
        alive = {f"quad/{i}/alive"}
        assert _allowed(acl, p, "liveliness_token", "ingress") == alive and not _allowed(acl, p, "liveliness_token", "egress")
        assert _allowed(acl, a, "liveliness_token", "egress") == alive and not _allowed(acl, a, "liveliness_token", "ingress")
        assert _allowed(acl, a, "declare_liveliness_subscriber", "ingress") == alive
        assert not _allowed(acl, p, "declare_liveliness_subscriber", "ingress")
        for name in (p, a):  # nothing else: no queries, no deletes
            for message in ("query", "reply", "delete", "declare_queryable", "liveliness_query"):
                assert not _allowed(acl, name, message, "ingress") and not _allowed(acl, name, message, "egress")
    # instance 1's autopilot has no right at all on instance 0
    assert not any(k.startswith("quad/0/") for m in ("put", "declare_subscriber") for f in ("ingress", "egress")
                   for k in _allowed(acl, "autopilot-1", m, f))
    assert not _allowed(acl, "autopilot-7", "put", "ingress")   # an instance the router does not serve
    assert not _allowed(acl, "router", "put", "ingress")


def test_direct_peers_each_admit_only_their_counterpart(certs: Path) -> None:
    link = _secure(certs)
    plant = sec.session_config("plant", link, listen=["tls/127.0.0.1:7448"], connect=[], instance=1)
    ap = sec.session_config("autopilot", link, listen=[], connect=["tls/127.0.0.1:7448"], instance=1)
    assert [s["cert_common_names"] for s in plant["access_control"]["subjects"]] == [["autopilot-1"]]
    assert [s["cert_common_names"] for s in ap["access_control"]["subjects"]] == [["plant-1"]]
    assert _allowed(plant["access_control"], "autopilot-1", "put", "ingress") == {"quad/1/command", "quad/1/sim"}
    assert _allowed(ap["access_control"], "plant-1", "put", "ingress") == {"quad/1/sensors", "quad/1/truth",
                                                                           "quad/1/clock"}
    _zenoh_accepts(plant)
    _zenoh_accepts(ap)


def test_routed_clients_leave_the_policy_to_the_router(certs: Path) -> None:
    link = _secure(certs, router="tls/127.0.0.1:7446")
    for role in ("plant", "autopilot"):
        cfg = sec.session_config(role, link, listen=[], connect=["tls/127.0.0.1:7446"], instance=0)
        assert "access_control" not in cfg and cfg["mode"] == "client"
    r = sec.session_config("router", link, listen=["tls/127.0.0.1:7446"], connect=[], instances=3)
    assert len(r["access_control"]["subjects"]) == 6
    _zenoh_accepts(r)
    assert len(sec.session_config("router", link, listen=["tls/127.0.0.1:7446"], connect=[])
               ["access_control"]["subjects"]) == 4   # link.access.instances = 2


def test_key_prefix_is_used_by_the_policy() -> None:
    acl = sec.access_control_fragment("plant", "lab/quads", instance=2)
    assert _allowed(acl, "autopilot-2", "put", "ingress") == {"lab/quads/2/command", "lab/quads/2/sim"}


def test_common_names() -> None:
    assert sec.common_name("router") == "router" and sec.common_name("plant", 3) == "plant-3"
    with pytest.raises(ValueError):
        sec.common_name("gcs", 0)
    with pytest.raises(ValueError):
        sec.common_name("autopilot")


# ---- configuration validation (file and key named) -----------------------------------------

def _load_error(*overrides: str) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(overrides=list(overrides))
    return str(e.value)


def test_config_tls_needs_existing_files(certs: Path) -> None:
    msg = _load_error("link.tls.enabled=true", f"link.tls.root_ca={certs}/nope.pem",
                      f"link.tls.cert={certs}/{{name}}.pem", f"link.tls.key={certs}/{{name}}.key")
    assert "link.tls.root_ca" in msg and "nope.pem" in msg and "--set link.tls.root_ca=" in msg
    msg = _load_error("link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem", f"link.tls.cert={certs}/x.pem",
                      f"link.tls.key={certs}/{{name}}.key")
    assert "key 'link.tls.cert'" in msg and "x.pem" in msg and "does not exist" in msg
    msg = _load_error("link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem")
    assert "link.tls.cert" in msg and "empty" in msg
    msg = _load_error("link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem", "link.tls.cert=c/{nam}.pem",
                      "link.tls.key=c/{name}.key")
    assert "link.tls.cert" in msg and "{nam}" in msg
    ok = load_config(overrides=["link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem",
                                f"link.tls.cert={certs}/{{name}}.pem", f"link.tls.key={certs}/{{name}}.key",
                                "link.access.enabled=true", "link.access.instances=2"])
    assert ok.link.tls.enabled and ok.link.access.instances == 2


def test_config_access_needs_mutual_tls_and_router_must_be_an_endpoint(certs: Path) -> None:
    msg = _load_error("link.access.enabled=true")
    assert "--set link.access.enabled=true" in msg and "link.tls.enabled" in msg
    tls = ["link.tls.enabled=true", f"link.tls.root_ca={certs}/ca.pem", f"link.tls.cert={certs}/{{name}}.pem",
           f"link.tls.key={certs}/{{name}}.key"]
    msg = _load_error(*tls, "link.tls.mtls=false", "link.access.enabled=true")
    assert "mtls" in msg
    msg = _load_error("link.router=10.0.0.1:7446")
    assert "key 'link.router'" in msg and "tcp/HOST:PORT" in msg
    msg = _load_error("link.router=tcp/10.0.0.1:7446", *tls)
    assert "link.router" in msg and "tls/" in msg
    assert load_config(overrides=["link.router=tcp/10.0.0.1:7446"]).link.router == "tcp/10.0.0.1:7446"
    assert "link.access.instances" in _load_error("link.access.instances=0")


def test_config_error_names_link_toml(tmp_path: Path) -> None:
    from autopilot.configuration import DEFAULT_CONFIG_DIR

    cfg_dir = tmp_path / "config"
    cfg_dir.mkdir()
    for p in DEFAULT_CONFIG_DIR.glob("*.toml"):
        (cfg_dir / p.name).write_text(p.read_text())
    (cfg_dir / "scenarios").mkdir()
    text = (cfg_dir / "link.toml").read_text().replace('root_ca = ""', 'root_ca = "missing-ca.pem"')
    text = text.replace("[link.tls]\nenabled = false", "[link.tls]\nenabled = true")
    (cfg_dir / "link.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(config_dir=cfg_dir)
    assert str(cfg_dir / "link.toml") in str(e.value) and "link.tls.root_ca" in str(e.value)


def test_dataclass_defaults_match_link_toml() -> None:
    assert load_config().link == dataclasses.replace(LinkConfig())


# ---- certificates (python -m sitl.certs) ----------------------------------------------------

def test_generated_certificates_name_role_and_instance_and_chain_to_the_ca(tmp_path: Path) -> None:
    import datetime

    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    from sitl.certs import generate, normalise_san

    issued = generate(tmp_path, instances=2, sans=("DNS:localhost", "IP:127.0.0.1", "IP:10.0.0.1"), days=2)
    assert set(issued) == {"ca", "router", "plant-0", "autopilot-0", "plant-1", "autopilot-1"}
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ca.extensions.get_extension_for_class(x509.KeyUsage).value.key_cert_sign
    for cn, c in issued.items():
        assert c.cert.exists() and c.key.exists() and (c.key.stat().st_mode & 0o077) == 0, cn  # keys private
        assert c.key.read_text().startswith("-----BEGIN PRIVATE KEY-----"), cn  # PKCS#8 PEM
        key = serialization.load_pem_private_key(c.key.read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey) and key.curve.name == "secp256r1", cn
        cert = x509.load_pem_x509_certificate(c.cert.read_bytes())
        assert cert.public_key().public_numbers() == key.public_key().public_numbers(), cn
        life = cert.not_valid_after_utc - cert.not_valid_before_utc
        assert abs(life - datetime.timedelta(days=2)) < datetime.timedelta(seconds=5), (cn, life)
        if cn == "ca":
            continue
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost"], cn
        assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.1"}, cn
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}, cn
        assert cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is False, cn
        cert.verify_directly_issued_by(ca)  # signed by the CA (raises otherwise)
    assert normalise_san("10.1.2.3") == "IP:10.1.2.3" and normalise_san("sim-a.lab") == "DNS:sim-a.lab"
    with pytest.raises(ValueError):
        normalise_san("IP:not-an-address")
