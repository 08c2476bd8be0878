"""The plant side of a non-finite plant state: ``sitl.server.PlantServer`` without zenoh.

A 100 m/s wind on a quadratic drag of 100 N s^2/m^2 overflows the rigid body's integration
within a few frames (a real plant model, no mock of the physics). Before the fix the server made
the NaN frame its current frame *before* encoding it; the encoder raised inside the zenoh
callback, the previous frame's bytes kept being re-sent, and the answers to them were counted
as duplicates for ever, without an error. Now the fault is logged with its cause, nothing of
the bad frame is published, nothing is re-sent, and the server stops (``run()`` returns 1).
The same with real processes: tests/integration/test_sitl_process.py.
"""

from __future__ import annotations

import logging

import numpy as np

from autopilot import plant_link as pl
from autopilot.configuration import load_config
from autopilot.samples import RotorCommand
from sitl.plant import Plant
from sitl.server import PlantServer

DIVERGING = ["scenario.wind.mean_m_s=[100,0,0]", "scenario.wind.drag.quadratic_n_s2_m2=[100,100,100]"]


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(bytes(data))


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    """What zenoh hands the subscriber callback (only ``payload.to_bytes()`` is used)."""

    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


def _server(plant, publish_truth: bool = True) -> tuple[PlantServer, dict[str, _Publisher]]:
    """A lockstep, unpaced PlantServer with recording publishers instead of a zenoh session:
    frame 0 published, commands handled in the callback as ``run()`` sets it up."""
    overrides = DIVERGING + [f"link.publish_truth={'true' if publish_truth else 'false'}"]
    server = PlantServer(load_config("paper-nominal", overrides=overrides), plant, lockstep=True, speedup=None)
    pubs = {name: _Publisher() for name in ("sensors", "truth", "clock")}
    server._pubs = pubs
    server._put_sensors = pubs["sensors"].put
    server._put_truth = pubs["truth"].put
    server._on_reset()
    server._publish_frame(plant.initial_frame())
    server._direct = True
    return server, pubs


def _answer(server: PlantServer, msg: pl.SensorMessage, omega: float) -> None:
    cmd = RotorCommand(msg.frame.frame, msg.frame.t_us, np.full(4, omega))
    server._on_command_sample(_Sample(pl.encode_rotor_command(cmd, instance=0, epoch=0x1234,
                                                              plant_epoch=msg.epoch)))


def _fly_until_fault(server: PlantServer, pubs, plant, max_frames: int = 50) -> list[pl.SensorMessage]:
    seen = []
    for _ in range(max_frames):
        msg = pl.decode_sensor_frame(pubs["sensors"].sent[-1], instance=0)
        seen.append(msg)
        _answer(server, msg, plant.vehicle.omega_hover_rad_s)
        if server.fault is not None:
            return seen
    raise AssertionError(f"no plant fault within {max_frames} frames")


def test_non_finite_state_stops_the_plant_loudly_instead_of_re_sending(caplog):
    plant = Plant(load_config("paper-nominal", overrides=DIVERGING), seed=0)
    server, pubs = _server(plant, publish_truth=False)
    caplog.set_level(logging.ERROR, logger="sitl")
    seen = _fly_until_fault(server, pubs, plant)
    last_good = seen[-1].frame.frame
    bad = last_good + 1
    assert plant.frame == bad and not np.all(np.isfinite(plant.truth_values()))

    # Loud: the cause (frame, field) in the error log and on the server; stopping.
    assert server.fault.startswith(f"plant fault at frame {bad} ")
    assert "non-finite value" in server.fault and "imu." in server.fault
    assert any(r.levelno == logging.ERROR and f"plant fault at frame {bad}" in r.getMessage() for r in caplog.records)
    assert server._stop.is_set()

    # Safe: every published frame decodes (nothing of the bad one went out), consecutive.
    frames = [pl.decode_sensor_frame(b).frame.frame for b in pubs["sensors"].sent]
    assert frames == list(range(last_good + 1))
    # The CLOCK reports the last frame published, not the bad one.
    assert server.clock_status().frame == last_good

    # Never a silent stall: no re-send of the last good frame, answers to it are not handled.
    n = len(pubs["sensors"].sent)
    server._republish()
    _answer(server, seen[-1], plant.vehicle.omega_hover_rad_s)
    assert len(pubs["sensors"].sent) == n
    assert server.counters.duplicate == 0


def test_non_finite_truth_with_finite_sensors_is_a_fault_too(caplog):
    """Truth is checked where it is encoded: a plant state that is bad only in its truth values
    (here: the wind) stops the plant as well."""
    plant = Plant(load_config("paper-nominal"), seed=0)
    server, pubs = _server(plant, publish_truth=True)
    caplog.set_level(logging.ERROR, logger="sitl")
    msg = pl.decode_sensor_frame(pubs["sensors"].sent[-1])
    original = plant.advance

    def advance_with_bad_wind(omega):
        frame = original(omega)
        plant.wind_m_s = (float("nan"), 0.0, 0.0)   # after the step: the sensors stay finite
        return frame

    plant.advance = advance_with_bad_wind
    _answer(server, msg, plant.vehicle.omega_hover_rad_s)
    assert server.fault is not None and "truth: non-finite value nan in wind_m_s[0]" in server.fault
    assert len(pubs["truth"].sent) == 1       # frame 0's truth only
    assert server._stop.is_set()


def test_an_unexpected_error_in_the_command_callback_stops_the_plant(caplog):
    """zenoh swallows exceptions raised in a subscriber callback; the server must not."""
    plant = Plant(load_config("paper-nominal"), seed=0)
    server, pubs = _server(plant, publish_truth=False)
    caplog.set_level(logging.ERROR, logger="sitl")

    def broken(omega):
        raise RuntimeError("model exploded")

    plant.advance = broken
    _answer(server, pl.decode_sensor_frame(pubs["sensors"].sent[-1]), 100.0)
    assert server.fault == "plant fault at frame 0 (t=0.000 s): RuntimeError: model exploded"
    assert server._stop.is_set()
    assert any("model exploded" in r.getMessage() or (r.exc_info and "model exploded" in str(r.exc_info[1]))
               for r in caplog.records)


def test_malformed_commands_are_not_plant_faults():
    plant = Plant(load_config("paper-nominal"), seed=0)
    server, pubs = _server(plant, publish_truth=False)
    server._on_command_sample(_Sample(b"QPLK\x02\x02" + b"\0" * 66))
    server._on_command_sample(_Sample(b"garbage"))
    assert server.fault is None and not server._stop.is_set()
    assert server.counters.malformed == 2
    _answer(server, pl.decode_sensor_frame(pubs["sensors"].sent[-1]), plant.vehicle.omega_hover_rad_s)
    assert pl.decode_sensor_frame(pubs["sensors"].sent[-1]).frame.frame == 1
