"""The MAVLink side's configuration sections: ``[mavlink]`` (the vehicle's MAVLink surface, its
signing) and ``[failure]`` (failure injection over MAVLink, ``docs/failures.md``).

Frozen dataclasses of the configuration machinery (:mod:`autopilot.config_loader`); the
composition point :class:`autopilot.configuration.Config` holds them. The key and allow-list
checks are :mod:`autopilot.mavlink.signing_keys` (pure text parsing, as at run time).
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param
from autopilot.mavlink.signing_keys import parse_allow_unsigned, parse_hex_key, passphrase_to_key


@dataclass(frozen=True)
class FailureConfig:
    """Failure injection over MAVLink (``MAV_CMD_INJECT_FAILURE``, ``docs/failures.md``);
    parameters ``SYS_FAILURE_EN``, ``SYS_FAILURE_SIG`` (PX4's SYS_FAILURE_EN)."""

    enabled: bool = param(False, doc="accept MAV_CMD_INJECT_FAILURE (off: every injection is DENIED)")
    signal_loss_s: float = param(30.0, unit="s", lo=0.0, hi=3600.0,
                                 doc="a MAVLink-signal failure clears itself after this much wall time "
                                     "(0: lasts until the autopilot restarts)")


# --------------------------------------------------------------------------------------------
# MAVLink (autopilot/mavlink/signing.py, docs/mavlink.md "Signing")
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MavlinkSigningConfig:
    """MAVLink 2 signing of the vehicle. Signing is on while a key is active: one given here
    (installed at every start) or one a ground station provisioned with SETUP_SIGNING (kept in
    the key store file ``mavlink-signing-<instance>.json`` of ``state_dir``)."""

    key: str = param("", doc="secret key, 64 hex digits (empty: none); at most one of key, passphrase, key_file")
    passphrase: str = param("", doc="secret key as a passphrase, hashed as MAVProxy's 'signing setup' (SHA-256 of its ASCII)")
    key_file: str = param("", doc="file holding the key (64 hex digits or 32 raw bytes)")
    state_dir: str = param("", doc="directory of the key store file (empty: the working directory, as ArduPilot SITL's eeprom; "
                                   "autopilot --state-dir overrides)")
    allow_unsigned: str = param("", doc="comma-separated endpoints that accept unsigned frames with a key active: "
                                        "'loopback', 'all' or an endpoint as given to --mavlink (tcpin:127.0.0.1:5760)")
    timestamp_margin_s: float = param(10.0, unit="s", lo=1.0, hi=3600.0,
                                      doc="added to the stored signing timestamp at start (covers frames sent after the last save)")
    timestamp_save_period_s: float = param(10.0, unit="s", lo=1.0, hi=60.0,
                                           doc="wall time between saves of the signing timestamp while it advances")

    def validate(self) -> None:
        given = [n for n in ("key", "passphrase", "key_file") if getattr(self, n)]
        if len(given) > 1:
            raise ConfigError(f"give only one of {given}", key=f"mavlink.signing.{given[1]}")
        try:
            if self.key:
                parse_hex_key(self.key)
            if self.passphrase:
                passphrase_to_key(self.passphrase)
        except ValueError as exc:
            raise ConfigError(str(exc), key=f"mavlink.signing.{given[0]}") from None
        try:
            parse_allow_unsigned(self.allow_unsigned)
        except ValueError as exc:
            raise ConfigError(str(exc), key="mavlink.signing.allow_unsigned") from None
        if self.timestamp_margin_s < self.timestamp_save_period_s:
            raise ConfigError("must be at least timestamp_save_period_s (the frames sent after the last save "
                              "must stay covered)", key="mavlink.signing.timestamp_margin_s")


@dataclass(frozen=True)
class MavlinkConfig:
    """The vehicle's MAVLink surface (endpoints are command-line options: ``--mavlink``)."""

    signing: MavlinkSigningConfig = MavlinkSigningConfig()
