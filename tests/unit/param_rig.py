"""An :class:`~autopilot.process.AutopilotProcess` built in-process for the parameter tests.

No loop thread, no sockets: a fake MAVLink endpoint records what the server sends and injects
what a ground station would; a ``sitl.plant.Plant`` produces the sensor frames (and the truth
payloads, as the zenoh plant link would deliver them) that :meth:`Rig.step` feeds to the
process's own frame handling (``AutopilotProcess._serve``). Simulated time only.
"""

from __future__ import annotations

import collections
import os
from types import SimpleNamespace
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.configuration import load_config
from autopilot.mavlink.links import Received
from autopilot.plant_link import SensorMessage, decode_truth, encode_truth
from autopilot.process import AutopilotProcess
from sitl.plant import Plant

GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
EPOCH = 0x1234


def statustexts(msgs: list[Any]) -> list[str]:
    """The texts of the STATUSTEXT messages among ``msgs``, chunks (same id) joined."""
    texts: dict[int, str] = {}
    for m in msgs:
        if m.get_type() == "STATUSTEXT":
            key = m.id if m.id else -len(texts) - 1  # id 0: a single-chunk text
            texts[key] = texts.get(key, "") + m.text
    return list(texts.values())


class FakeEndpoint:
    """What the server needs of an endpoint; records every message sent (link, message)."""

    system_id = 1
    component_id = 1
    _thread = object()  # "started"

    def __init__(self) -> None:
        self.sent: list[tuple[int, Any]] = []
        self.rx: collections.deque[Received] = collections.deque()
        self.accept_types = None
        self.stats = SimpleNamespace(bad_frames=0)

    def channels(self) -> list[Any]:
        return [SimpleNamespace(link_id=0)]

    def send(self, msg: Any, link_id: int | None = None) -> None:
        self.sent.append((0, msg))

    def poll(self, max_messages: int = 500) -> list[Received]:
        out = []
        while self.rx and len(out) < max_messages:
            out.append(self.rx.popleft())
        return out

    def gcs_seen(self) -> float | None:
        return None

    def close(self) -> None:
        pass

    def inject(self, msg: Any) -> None:
        """``msg`` as it arrives from a ground station (packed and parsed)."""
        self.rx.append(Received(0, mavlink.MAVLink(None).parse_char(msg.pack(GCS)), 0.0))

    def of_type(self, mtype: str) -> list[Any]:
        return [m for _, m in self.sent if m.get_type() == mtype]


class FakePlantLink:
    """What the process's loop asks of its plant link: answers, truth decoding, the plan
    publication and whether the plant is gone (never here: a plant without a liveliness token)."""

    plant_gone = False

    def __init__(self) -> None:
        self.omega = np.zeros(4)
        self.plans: list[bytes] = []  # encoded controller plans published (``<prefix>/<I>/plan``)

    def send_command(self, answering: Any, omega_rad_s: Any) -> None:
        self.omega = np.asarray(omega_rad_s, float)

    def publish_plan(self, payload: bytes) -> None:
        self.plans.append(bytes(payload))

    def decode_truth_payload(self, data: bytes) -> Any:
        return decode_truth(data, instance=0)


class Rig:
    """The process, its fake endpoint and a plant feeding it.

    Args:
        overrides: ``--set`` style configuration overrides.
        publish_truth: deliver the plant's truth payloads (as ``link.publish_truth``).
        scenario: the scenario to load (default: the configuration's default one).
    """

    def __init__(self, overrides: list[str] | None = None, publish_truth: bool = True,
                 scenario: str | None = None) -> None:
        self.config = load_config(scenario, overrides or [])
        self.ep = FakeEndpoint()
        self.proc = AutopilotProcess(self.config, endpoint=self.ep)
        self.link = FakePlantLink()
        self.proc._link = self.link
        self.plant = Plant(self.config, seed=0)
        self.frame = self.plant.initial_frame()
        self.publish_truth = publish_truth

    def step(self, n: int = 1) -> None:
        """Serve ``n`` sensor frames, each answered before the plant advances."""
        proc = self.proc
        for _ in range(n):
            if self.publish_truth:
                raw = encode_truth(self.plant.truth(), frame=self.frame.frame, instance=0, epoch=EPOCH)
                proc.truth.by_frame[self.frame.frame] = raw
                proc.truth.latest = raw
            proc._serve(self.link, [SensorMessage(EPOCH, 0, self.frame)])
            self.frame = self.plant.advance(self.link.omega)

    def param_set(self, param_id: str, value: float) -> tuple[Any, list[str]]:
        """PARAM_SET from the ground station, served by one frame; returns the PARAM_VALUE
        answer for ``param_id`` and the STATUSTEXTs sent meanwhile."""
        n_sent = len(self.ep.sent)
        self.ep.inject(GCS.param_set_encode(1, 1, param_id.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32))
        self.step()
        new = [m for _, m in self.ep.sent[n_sent:]]
        values = [m for m in new if m.get_type() == "PARAM_VALUE" and m.param_id == param_id]
        texts = statustexts(new)
        assert values, f"no PARAM_VALUE for {param_id}; sent {[m.get_type() for m in new]}"
        return values[-1], texts

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.ep.inject(GCS.command_long_encode(1, 1, cmd, 0, *p))
        self.step()

    def arm(self) -> None:
        """Force-arm (the pre-arm checks are not what these tests are about)."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0)
        assert self.proc.commander.armed

    def disarm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        assert not self.proc.commander.armed
