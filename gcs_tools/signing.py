"""Provision MAVLink 2 signing on a vehicle, as MAVProxy's ``signing`` module does.

Usage::

    python -m gcs_tools.signing --connect tcp:127.0.0.1:5760 setup --passphrase "my secret"
    python -m gcs_tools.signing --connect tcp:127.0.0.1:5760 setup --key 00112233...   # 64 hex digits
    python -m gcs_tools.signing --connect tcp:127.0.0.1:5760 --signing-passphrase "my secret" remove

``setup`` sends SETUP_SIGNING (the key, and the current time as ``initial_timestamp``) to the
vehicle; ``remove`` sends the all-zero key, which switches signing off. A vehicle that already
signs accepts either only when it arrives signed with its current key: give that key with
``--signing-key`` / ``--signing-passphrase`` (the options every gcs tool has). The vehicle must be
disarmed. The tool then switches to the new key (or to unsigned) and waits for a vehicle
HEARTBEAT under it, which proves the change; a refusal (the vehicle's STATUSTEXT "Signing setup
refused: ...") is reported. Exit status 0 on success, 1 if refused or unconfirmed, 2 if the
vehicle cannot be reached. The key is never printed; SETUP_SIGNING is never recorded.

A passphrase becomes a key as in MAVProxy (SHA-256 of its ASCII bytes), so ``signing setup
PASSPHRASE`` in MAVProxy and ``setup --passphrase PASSPHRASE`` here give the same key.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.api import GcsError, Vehicle, WaitTimeout, connect, mavlink  # noqa: E402
from gcs_tools.link import (  # noqa: E402
    _key_arg,
    _passphrase_arg,
    add_signing_arguments,
    apply_signing,
    signing_key,
    signing_timestamp,
)

#: Seconds to listen, still under the old signing, for the vehicle's refusal.
REFUSAL_WAIT_S = 1.5
#: Seconds to wait for a HEARTBEAT under the new signing.
CONFIRM_WAIT_S = 5.0


class SigningRefused(GcsError):
    """The vehicle refused the SETUP_SIGNING (armed, or unsigned while it signs)."""


def provision(vehicle: Vehicle, new_key: bytes | None, *, refusal_wait_s: float = REFUSAL_WAIT_S,
              confirm_wait_s: float = CONFIRM_WAIT_S) -> None:
    """Send SETUP_SIGNING with ``new_key`` (None: remove signing) to the connected vehicle, switch
    this connection to it and wait for a HEARTBEAT that proves the change.

    Raises :class:`SigningRefused` (the vehicle said no) or :class:`WaitTimeout` (no HEARTBEAT
    under the new signing: e.g. the vehicle did not get the message)."""
    key = bytes(new_key) if new_key is not None else bytes(32)
    since = time.time()
    vehicle.conn.mav.setup_signing_send(vehicle.target_system, vehicle.target_component, list(key),
                                        signing_timestamp())
    # no GCS heartbeat under the old signing while the vehicle may already use the new one (it
    # would only be dropped and counted there)
    heartbeats, vehicle.gcs_heartbeat_enabled = vehicle.gcs_heartbeat_enabled, False
    try:
        end = time.monotonic() + refusal_wait_s
        while time.monotonic() < end:
            vehicle.recv(0.1)
            for t in list(vehicle.statustexts):
                if t.t_s >= since and t.text.startswith("Signing setup refused"):
                    raise SigningRefused(t.text)
    finally:
        vehicle.gcs_heartbeat_enabled = heartbeats
    apply_signing(vehicle.conn, new_key)
    vehicle.wait_message("HEARTBEAT", confirm_wait_s, what="a vehicle HEARTBEAT under the new signing")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs-signing", description="Set up or remove MAVLink 2 signing on a vehicle "
                                 "(SETUP_SIGNING, as MAVProxy's 'signing setup' / 'signing remove').")
    ap.add_argument("--connect", default="tcp:127.0.0.1:5760", help="pymavlink connection string")
    ap.add_argument("--timeout-s", type=float, default=10.0, help="seconds to wait for the vehicle")
    add_signing_arguments(ap)  # the key the vehicle uses now (if it signs)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("setup", help="install a new key on the vehicle")
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--passphrase", dest="new_key", type=_passphrase_arg, help="new key as a passphrase (MAVProxy's hash)")
    g.add_argument("--key", dest="new_key", type=_key_arg, metavar="HEX", help="new key, 64 hex digits")
    sub.add_parser("remove", help="switch signing off on the vehicle (all-zero key)")
    a = ap.parse_args(argv)
    try:
        v = connect(a.connect, timeout_s=a.timeout_s, signing_key=signing_key(a))
    except GcsError as e:
        print(f"gcs-signing: error: {e}", file=sys.stderr)
        return 2
    try:
        provision(v, a.new_key if a.cmd == "setup" else None)
    except SigningRefused as e:
        print(f"gcs-signing: refused by the vehicle: {e}", file=sys.stderr)
        return 1
    except (WaitTimeout, GcsError) as e:
        print(f"gcs-signing: error: {e}", file=sys.stderr)
        return 1
    finally:
        v.close()
    print("signing key installed on the vehicle" if a.cmd == "setup" else "signing removed on the vehicle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
