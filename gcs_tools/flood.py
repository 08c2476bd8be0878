"""Hostile-but-legal MAVLink traffic for robustness tests and benchmarks (a ground-station flood).

``mixed_flood(n)`` builds ``n`` frames as one byte string: random bytes, bit-flipped frames and
CRC-valid frames of harmless kinds (GCS heartbeats, parameter reads, telemetry-type messages a
vehicle ignores) and REQUEST_DATA_STREAM with random streams, rates and start flags. No commands,
setpoints, mission or parameter-set messages: nothing in it may legitimately move the vehicle.

``signing_key`` (32 bytes): the CRC-valid frames are MAVLink 2 signed with it (link id 0,
timestamps from the wall clock), so a signing vehicle parses and checks every one of them.
"""

from __future__ import annotations

import os
import random

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


def mixed_flood(n: int, seed: int = 1, system_id: int = 1, signing_key: bytes | None = None) -> bytes:
    rng = random.Random(seed)
    gcs = mavlink.MAVLink(None, 250, 190)
    gcs.robust_parsing = True
    if signing_key is not None:
        from gcs_tools.link import signing_timestamp

        gcs.signing.secret_key = bytes(signing_key)
        gcs.signing.sign_outgoing = True
        gcs.signing.link_id = 0
        gcs.signing.timestamp = signing_timestamp()
    out = bytearray()
    for i in range(n):
        k = rng.randrange(8)
        if k == 0:  # random bytes (start markers 0xFD/0xFE appear in them)
            out += rng.randbytes(rng.randint(1, 60))
        elif k == 1:  # a valid frame with one bit flipped (bad CRC, or a corrupted length)
            f = bytearray(gcs.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(gcs))
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            out += f
        elif k == 2:
            out += gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3).pack(gcs)
        elif k == 3:  # stream requests with random rates: the vehicle must cap them
            out += gcs.request_data_stream_encode(system_id, 1, rng.randrange(13), rng.randrange(65536),
                                                  rng.randrange(2)).pack(gcs)
        elif k == 4:
            out += gcs.param_request_read_encode(system_id, 1, b"", rng.randrange(-1, 120)).pack(gcs)
        elif k == 5:  # telemetry-type messages a vehicle does not act on
            out += gcs.attitude_encode(rng.randrange(2**32), rng.random(), rng.random(), rng.random(),
                                       0.0, 0.0, 0.0).pack(gcs)
        elif k == 6:
            out += gcs.system_time_encode(rng.randrange(2**63), rng.randrange(2**32)).pack(gcs)
        else:  # truncated valid frame
            f = gcs.gps_raw_int_encode(0, 3, 0, 0, 0, 0, 0, 0, 0, 10).pack(gcs)
            out += f[: rng.randint(1, len(f) - 1)]
    return bytes(out)
