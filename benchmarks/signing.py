"""MAVLink 2 signing overhead per frame: sign on send, verify on receive (``python -m
benchmarks.signing``).

One process, one thread, the vehicle's own code paths:

* send: ``VehicleSigning.prepare_packer`` + pymavlink ``pack`` (what ``MavlinkEndpoint.send`` does
  per frame and link) against ``pack`` alone, with signing off;
* receive: pymavlink ``parse_buffer`` of one frame + ``VehicleSigning.check_message`` (what the
  endpoint's I/O thread does per frame) against ``parse_buffer`` alone with signing off; and the
  check alone.

Each operation is timed one frame at a time (``perf_counter_ns``), ``--frames`` times per message
type, over the messages the vehicle sends most (ATTITUDE, GLOBAL_POSITION_INT, HEARTBEAT) and the
ones it receives (COMMAND_LONG, PARAM_SET, SET_POSITION_TARGET_LOCAL_NED). Figures are µs per
frame (p50, p99); "overhead" is the p50 difference. Signed frames are 13 bytes longer. The load
average at the start is printed: the machine is shared, so compare runs at similar load.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.mavlink.signature import passphrase_to_key  # noqa: E402
from autopilot.mavlink.signing import VehicleSigning  # noqa: E402
from autopilot.mavlink.signing_policy import SigningState  # noqa: E402

KEY = passphrase_to_key("benchmark")


def _tx_messages() -> dict[str, object]:
    return {
        "ATTITUDE": mavlink.MAVLink_attitude_message(123456, 0.01, -0.02, 1.5, 0.001, 0.002, 0.003),
        "GLOBAL_POSITION_INT": mavlink.MAVLink_global_position_int_message(123456, 473977420, 85455940, 491000,
                                                                           3000, 12, -5, 2, 9000),
        "HEARTBEAT": mavlink.MAVLink_heartbeat_message(2, 0, 209, 4, 4, 3),
    }


def _rx_messages() -> dict[str, object]:
    return {
        "COMMAND_LONG": mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        "PARAM_SET": mavlink.MAVLink_param_set_message(1, 1, b"NAV_CRUISE_SPEED", 2.5, 9),
        "SET_POSITION_TARGET_LOCAL_NED": mavlink.MAVLink_set_position_target_local_ned_message(
            1000, 1, 1, 1, 0b0000111111111000, 5.0, 3.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0),
    }


def _pct(a_ns: list[int]) -> dict[str, float]:
    a = np.asarray(a_ns, float) / 1e3
    return {"p50_us": round(float(np.percentile(a, 50)), 2), "p99_us": round(float(np.percentile(a, 99)), 2)}


def bench_send(n: int) -> dict:
    out = {}
    signing = VehicleSigning(None, KEY)
    off = VehicleSigning(None, None)
    for name, msg in _tx_messages().items():
        res = {}
        for label, sg in (("unsigned", off), ("signed", signing)):
            packer = mavlink.MAVLink(None, 1, 1)
            times = []
            size = 0
            for _ in range(n):
                t0 = time.perf_counter_ns()
                sg.prepare_packer(packer, 3)
                buf = msg.pack(packer)
                times.append(time.perf_counter_ns() - t0)
                size = len(buf)
            res[label] = {**_pct(times), "bytes": size}
        res["overhead_p50_us"] = round(res["signed"]["p50_us"] - res["unsigned"]["p50_us"], 2)
        out[name] = res
    return out


def bench_receive(n: int) -> dict:
    out = {}
    for name, msg in _rx_messages().items():
        gcs = mavlink.MAVLink(None, 255, 190)
        plain = [msg.pack(gcs) for _ in range(n)]
        gcs.signing.secret_key = KEY
        gcs.signing.sign_outgoing = True
        gcs.signing.link_id = 1
        gcs.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
        signed = [msg.pack(gcs) for _ in range(n)]
        res = {}
        for label, frames, sg in (("unsigned", plain, None), ("signed", signed, VehicleSigning(None, KEY))):
            parser = mavlink.MAVLink(None, 1, 1)
            parser.robust_parsing = True
            times, check_times = [], []
            for f in frames:
                t0 = time.perf_counter_ns()
                (m,) = parser.parse_buffer(f)
                t1 = time.perf_counter_ns()
                if sg is not None:
                    v = sg.check_message(m, False)
                    assert v.accepted, v
                t2 = time.perf_counter_ns()
                times.append(t2 - t0)
                check_times.append(t2 - t1)
            res[label] = {**_pct(times), "bytes": len(frames[0])}
            if sg is not None:
                res["check_only"] = _pct(check_times)
        res["overhead_p50_us"] = round(res["signed"]["p50_us"] - res["unsigned"]["p50_us"], 2)
        out[name] = res
    return out


def bench_rejects(n: int) -> dict:
    """The check alone for frames it drops (unsigned; bad signature), µs per frame."""
    st = SigningState(KEY)
    gcs = mavlink.MAVLink(None, 255, 190)
    unsigned = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
    gcs.signing.secret_key = passphrase_to_key("other")
    gcs.signing.sign_outgoing = True
    gcs.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    forged = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
    res = {}
    for label, f, signed in (("unsigned", unsigned, False), ("bad_signature", forged, True)):
        times = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            st.check(f, signed, 76, 255, 190)
            times.append(time.perf_counter_ns() - t0)
        res[label] = _pct(times)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=20_000, help="frames per message type and case")
    a = p.parse_args(argv)
    load = os.getloadavg()
    result = {
        "frames_per_case": a.frames,
        "load_average_1_5_15": [round(x, 2) for x in load],
        "cpu_count": os.cpu_count(),
        "send": bench_send(a.frames),
        "receive": bench_receive(a.frames),
        "drop_check": bench_rejects(a.frames),
    }
    send_o = [v["overhead_p50_us"] for v in result["send"].values()]
    recv_o = [v["overhead_p50_us"] for v in result["receive"].values()]
    result["summary"] = {"sign_on_send_overhead_p50_us": round(float(np.median(send_o)), 2),
                         "verify_on_receive_overhead_p50_us": round(float(np.median(recv_o)), 2),
                         "extra_bytes_per_frame": 13}
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
