"""MAV_CMD_INJECT_FAILURE (docs/failures.md): refused unless SYS_FAILURE_EN, each supported
unit/type sets its SIM_ parameters through the parameter protocol (PARAM_VALUE out, the plant
gets them), OK restores, the rest is UNSUPPORTED, motor instances, and the MAVLink-signal
failure (the endpoint's receive side muted for SYS_FAILURE_SIG of wall time).

The real AutopilotProcess, MavlinkServer and registry (param_rig); the plant link records its SIM
messages; the MAVLink-signal tests use the real MavlinkEndpoint (not started: bytes are handed to
its receive path and its socket writes are recorded) on a fake clock.
"""

from __future__ import annotations

import pytest
from param_rig import GCS, FakePlantLink, Rig, statustexts
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.endpoint import MavlinkEndpoint
from autopilot.process import AutopilotProcess
from sitl.plant import Plant

INJECT = mavlink.MAV_CMD_INJECT_FAILURE
U = mavlink
GPS, MAG, BARO, GYRO, ACCEL = (U.FAILURE_UNIT_SENSOR_GPS, U.FAILURE_UNIT_SENSOR_MAG, U.FAILURE_UNIT_SENSOR_BARO,
                               U.FAILURE_UNIT_SENSOR_GYRO, U.FAILURE_UNIT_SENSOR_ACCEL)
MOTOR, SIGNAL = U.FAILURE_UNIT_SYSTEM_MOTOR, U.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL
OK, OFF, STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT = range(8)
ALL_TYPES = (OK, OFF, STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT)
assert (U.FAILURE_TYPE_OK, U.FAILURE_TYPE_SLOW, U.FAILURE_TYPE_INTERMITTENT) == (OK, SLOW, INTERMITTENT)


class SimLink(FakePlantLink):
    def __init__(self) -> None:
        super().__init__()
        self.sims: list[tuple[str, float]] = []

    def send_sim(self, name: str, value: float) -> None:
        self.sims.append((name, float(value)))


class FailureRig(Rig):
    """param_rig's process with a SIM-recording plant link; ``inject`` returns (ACK, texts)."""

    def __init__(self, enabled: bool = True, overrides: list[str] | None = None) -> None:
        super().__init__((["failure.enabled=true"] if enabled else []) + (overrides or []))
        self.link = SimLink()
        self.proc._link = self.link
        self.step(2)

    def sent_since(self, n: int) -> list:
        return [m for _, m in self.ep.sent[n:]]

    def inject(self, unit: float, ftype: float, instance: float = 0.0) -> tuple[object, list[str]]:
        n = len(self.ep.sent)
        self.command(INJECT, unit, ftype, instance)
        new = self.sent_since(n)
        acks = [m for m in new if m.get_type() == "COMMAND_ACK" and m.command == INJECT]
        assert len(acks) == 1, [m.get_type() for m in new]
        return acks[0], statustexts(new)

    def sim(self, name: str) -> float:
        return self.proc.registry.get(name)


@pytest.fixture()
def rig() -> FailureRig:
    return FailureRig()


def test_denied_unless_sys_failure_en() -> None:
    rig = FailureRig(enabled=False)
    assert rig.proc.registry.get("SYS_FAILURE_EN") == 0.0
    ack, texts = rig.inject(GPS, OFF)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert texts == ["Failure injection disabled (SYS_FAILURE_EN)"]
    assert rig.sim("SIM_GPS_DISABLE") == 0.0 and rig.link.sims == []
    # enabled by parameter, the same command works
    value, _ = rig.param_set("SYS_FAILURE_EN", 1)
    assert value.param_value == 1.0
    ack, texts = rig.inject(GPS, OFF)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert texts == ["Failure injected: GPS off"]


#: (unit, type, instance) -> the SIM_ values afterwards (docs/failures.md's table)
SUPPORTED = [
    (GYRO, OFF, 0, {"SIM_IMU_FAIL": 1.0}),
    (GYRO, STUCK, 1, {"SIM_IMU_FAIL": 2.0}),
    (GYRO, GARBAGE, 0, {"SIM_IMU_FAIL": 3.0}),
    (ACCEL, OFF, 0, {"SIM_IMU_FAIL": 1.0}),
    (ACCEL, STUCK, 0, {"SIM_IMU_FAIL": 2.0}),
    (ACCEL, GARBAGE, 1, {"SIM_IMU_FAIL": 3.0}),
    (MAG, OFF, 0, {"SIM_MAG_DISABLE": 1.0}),
    (BARO, OFF, 0, {"SIM_BARO_DISABLE": 1.0}),
    (GPS, OFF, 1, {"SIM_GPS_DISABLE": 1.0}),
    (MOTOR, OFF, 2, {"SIM_ENGINE_FAIL": 2.0, "SIM_ENGINE_MUL": 0.0}),
    (MOTOR, OFF, 0, {"SIM_ENGINE_FAIL": 15.0, "SIM_ENGINE_MUL": 0.0}),
    (MOTOR, SLOW, 4, {"SIM_ENGINE_FAIL": 8.0, "SIM_ENGINE_MUL": 0.5}),
    (MOTOR, SLOW, 0, {"SIM_ENGINE_FAIL": 15.0, "SIM_ENGINE_MUL": 0.5}),
]


@pytest.mark.parametrize("unit, ftype, instance, expected", SUPPORTED)
def test_each_supported_failure_sets_its_sim_values_and_ok_restores_them(
        rig: FailureRig, unit: int, ftype: int, instance: int, expected: dict[str, float]) -> None:
    before = {name: rig.sim(name) for name in expected}
    n = len(rig.ep.sent)
    ack, texts = rig.inject(unit, ftype, instance)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert len(texts) == 1 and texts[0].startswith("Failure injected: "), texts
    for name, value in expected.items():
        assert rig.sim(name) == value, name
    # as a PARAM_SET: PARAM_VALUE of each on the links, and the plant got each
    values = {m.param_id: m.param_value for m in rig.sent_since(n) if m.get_type() == "PARAM_VALUE"}
    assert values == expected
    assert dict(rig.link.sims) == expected
    # OK of the same unit puts back what was there before
    rig.link.sims.clear()
    ack, texts = rig.inject(unit, OK, instance)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert texts[0].startswith("Failure cleared: "), texts
    for name, value in before.items():
        assert rig.sim(name) == value, name
    assert dict(rig.link.sims) == before


def test_texts_say_what_was_done(rig: FailureRig) -> None:
    assert rig.inject(GYRO, STUCK)[1] == ["Failure injected: IMU (gyro and accelerometer) stuck"]
    assert rig.inject(MOTOR, OFF, 3)[1] == ["Failure injected: motor 3 off"]
    assert rig.inject(MOTOR, SLOW, 1)[1] == ["Failure injected: motor 1 slow (thrust x0.5); "
                                              "SIM_ENGINE_MUL 0.5 on motors 1, 3"]
    assert rig.inject(GPS, OK)[1] == ["Failure injection: no GPS failure to clear"]
    assert rig.inject(GYRO, OK)[1] == ["Failure cleared: IMU (gyro and accelerometer) (SIM_IMU_FAIL 0)"]


def test_ok_restores_the_values_from_before_the_first_injection(rig: FailureRig) -> None:
    rig.param_set("SIM_ENGINE_MUL", 0.8)  # a weak motor set by hand
    rig.param_set("SIM_ENGINE_FAIL", 1)
    assert rig.inject(MOTOR, OFF, 2)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert (rig.sim("SIM_ENGINE_FAIL"), rig.sim("SIM_ENGINE_MUL")) == (3.0, 0.0)
    assert rig.inject(MOTOR, SLOW, 3)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert (rig.sim("SIM_ENGINE_FAIL"), rig.sim("SIM_ENGINE_MUL")) == (7.0, 0.5)
    rig.inject(MOTOR, OK, 0)
    assert (rig.sim("SIM_ENGINE_FAIL"), rig.sim("SIM_ENGINE_MUL")) == pytest.approx((1.0, 0.8))
    # IMU: off, then stuck, then OK -> back to ok, not to "off"
    rig.inject(ACCEL, OFF)
    rig.inject(GYRO, STUCK)
    assert rig.sim("SIM_IMU_FAIL") == 2.0
    rig.inject(ACCEL, OK)  # either unit clears the one IMU
    assert rig.sim("SIM_IMU_FAIL") == 0.0
    assert rig.proc.server.failures.active() == {}


def test_units_are_independent(rig: FailureRig) -> None:
    rig.inject(GPS, OFF)
    rig.inject(MAG, OFF)
    rig.inject(GPS, OK)
    assert (rig.sim("SIM_GPS_DISABLE"), rig.sim("SIM_MAG_DISABLE")) == (0.0, 1.0)
    rig.inject(BARO, OK)  # nothing injected there: nothing changes
    assert rig.sim("SIM_MAG_DISABLE") == 1.0


def test_motor_instances(rig: FailureRig) -> None:
    rig.inject(MOTOR, OFF, 1)
    rig.inject(MOTOR, OFF, 3)
    assert rig.sim("SIM_ENGINE_FAIL") == 5.0
    # OK of one motor clears its bit; the other stays off with the multiplier
    ack, texts = rig.inject(MOTOR, OK, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and texts == ["Failure cleared: motor 1 (SIM_ENGINE_FAIL 4)"]
    assert (rig.sim("SIM_ENGINE_FAIL"), rig.sim("SIM_ENGINE_MUL")) == (4.0, 0.0)
    ack, texts = rig.inject(MOTOR, OK, 2)  # never injected
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and texts == ["Failure injection: no motor 2 failure to clear"]
    rig.inject(MOTOR, OK, 3)  # the last one: everything back
    assert (rig.sim("SIM_ENGINE_FAIL"), rig.sim("SIM_ENGINE_MUL")) == (0.0, 1.0)
    for bad in (5, -1, 1.5, float("nan"), 1e12):
        n = len(rig.link.sims)
        ack, texts = rig.inject(MOTOR, OFF, bad)
        assert ack.result == mavlink.MAV_RESULT_DENIED, bad
        assert "instance" in texts[0] and "1..4, 0 = all" in texts[0], texts
        assert len(rig.link.sims) == n and rig.sim("SIM_ENGINE_FAIL") == 0.0


def test_sensor_instance_beyond_the_one_sensor_is_denied(rig: FailureRig) -> None:
    ack, texts = rig.inject(GPS, OFF, 2)
    assert ack.result == mavlink.MAV_RESULT_DENIED and "instance 2 does not exist" in texts[0]
    assert rig.sim("SIM_GPS_DISABLE") == 0.0


UNSUPPORTED_CASES = (
    [(u, t) for u in (GYRO, ACCEL) for t in (WRONG, SLOW, DELAYED, INTERMITTENT)]
    + [(u, t) for u in (MAG, BARO, GPS) for t in (STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT)]
    + [(MOTOR, t) for t in (STUCK, GARBAGE, WRONG, DELAYED, INTERMITTENT)]
    + [(SIGNAL, t) for t in (STUCK, GARBAGE, WRONG, SLOW, DELAYED, INTERMITTENT)]
    + [(u, t) for u in (U.FAILURE_UNIT_SENSOR_OPTICAL_FLOW, U.FAILURE_UNIT_SENSOR_VIO,
                        U.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR, U.FAILURE_UNIT_SENSOR_AIRSPEED,
                        U.FAILURE_UNIT_SYSTEM_BATTERY, U.FAILURE_UNIT_SYSTEM_SERVO, U.FAILURE_UNIT_SYSTEM_AVOIDANCE,
                        U.FAILURE_UNIT_SYSTEM_RC_SIGNAL) for t in (OK, OFF)]
    + [(9, OFF), (2.5, OFF), (float("nan"), OFF), (GPS, 8), (GPS, 0.5), (GPS, float("inf"))]
)


def test_everything_else_is_unsupported_and_changes_nothing(rig: FailureRig) -> None:
    values = {s.param_id: rig.sim(s.param_id) for s in rig.proc.registry.specs if s.param_id.startswith("SIM_")}
    for unit, ftype in UNSUPPORTED_CASES:
        ack, texts = rig.inject(unit, ftype)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED, (unit, ftype)
        assert len(texts) == 1 and texts[0].endswith("not supported"), (unit, ftype, texts)
    assert {pid: rig.sim(pid) for pid in values} == values
    assert rig.link.sims == []
    assert rig.inject(GPS, STUCK)[1] == ["Failure injection: GPS stuck not supported"]
    assert rig.inject(U.FAILURE_UNIT_SYSTEM_BATTERY, OFF)[1] == ["Failure injection: battery off not supported"]
    # every (unit, type) of the dialect is either in the table or answered UNSUPPORTED
    supported = ({(u, t) for u, t, _, _ in SUPPORTED} | {(u, OK) for u, _, _, _ in SUPPORTED}
                 | {(SIGNAL, OFF), (SIGNAL, OK)})
    units = [v for k, v in vars(U).items() if k.startswith("FAILURE_UNIT_") and not k.endswith("ENUM_END")]
    assert {(u, t) for u in units for t in ALL_TYPES} <= supported | set(UNSUPPORTED_CASES) | {
        (u, t) for u in units if u not in (GYRO, ACCEL, MAG, BARO, GPS, MOTOR, SIGNAL) for t in ALL_TYPES}


def test_command_int_is_handled_the_same(rig: FailureRig) -> None:
    rig.ep.inject(GCS.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL, INJECT, 0, 0, BARO, OFF, 0, 0, 0, 0, 0))
    rig.step()
    acks = rig.ep.of_type("COMMAND_ACK")
    assert acks[-1].command == INJECT and acks[-1].result == mavlink.MAV_RESULT_ACCEPTED
    assert rig.sim("SIM_BARO_DISABLE") == 1.0 and rig.link.sims == [("SIM_BARO_DISABLE", 1.0)]


def test_injected_values_are_re_sent_to_a_restarted_plant(rig: FailureRig) -> None:
    from autopilot.plant_link import SensorMessage

    rig.inject(GPS, OFF)
    rig.link.sims.clear()
    rig.plant = Plant(rig.config, seed=2)
    rig.frame = rig.plant.initial_frame()
    rig.proc._serve(rig.link, [SensorMessage(0x999, 0, rig.frame)])
    assert rig.link.sims == [("SIM_GPS_DISABLE", 1.0)]


# ---- the MAVLink-signal failure ---------------------------------------------------------------


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class RecordingEndpoint(MavlinkEndpoint):
    """The real endpoint, not started: one UDP channel whose writes are decoded and recorded in
    ``sent`` (link, message); ``receive`` hands a ground station's bytes to the real receive
    path (as the I/O thread does)."""

    def __init__(self, clock: Clock) -> None:
        super().__init__(["udpout:127.0.0.1:1"], system_id=1, component_id=1, clock=clock)
        self._thread = object()  # "started" for the server; no sockets, no I/O thread
        self.chan = self._add_channel("udpout:test", "udpout", None)
        self.sent: list[tuple[int, object]] = []
        self._cursor = 0
        self._decoder = mavlink.MAVLink(None)

    def _write(self, ch, buf: bytes) -> None:
        self.sent += [(ch.link_id, m) for m in self._decoder.parse_buffer(buf) or []]

    def receive(self, msg) -> None:
        self._deliver(self.chan, bytes(msg.pack(GCS)), self.clock())

    def sent_types(self) -> list[str]:
        """Types of the messages sent since the last call."""
        out = [m.get_type() for _, m in self.sent[self._cursor:]]
        self._cursor = len(self.sent)
        return out

    def close(self) -> None:
        pass


class SignalRig(FailureRig):
    """FailureRig on the real endpoint (fake clock)."""

    def __init__(self, overrides: list[str] | None = None) -> None:
        from autopilot.configuration import load_config

        self.clock = Clock()
        self.config = load_config(None, ["failure.enabled=true"] + (overrides or []))
        self.ep = RecordingEndpoint(self.clock)
        self.proc = AutopilotProcess(self.config, endpoint=self.ep)
        self.link = SimLink()
        self.proc._link = self.link
        self.plant = Plant(self.config, seed=0)
        self.frame = self.plant.initial_frame()
        self.publish_truth = True
        self.step(2)

    def command(self, cmd: int, *params: float) -> None:
        self.gcs_sends(_command(cmd, *params))

    def gcs_sends(self, msg) -> None:
        self.ep.receive(msg)
        self.step()


def _heartbeat():
    return GCS.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _command(cmd: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return GCS.command_long_encode(1, 1, cmd, 0, *p)


def test_mavlink_signal_off_drops_every_inbound_message_for_sys_failure_sig_of_wall_time() -> None:
    rig = SignalRig(["failure.signal_loss_s=20"])
    ep = rig.ep
    rig.gcs_sends(_heartbeat())
    seen = ep.gcs_seen()
    assert seen == rig.clock.t
    ep.sent_types()
    rig.gcs_sends(_command(INJECT, SIGNAL, OFF, 0))
    sent = ep.sent_types()
    assert "COMMAND_ACK" in sent  # the answer still goes out
    assert ep.rx_muted()
    # deaf: heartbeats, parameter sets, commands are dropped and counted; the GCS looks lost
    for k in range(5):
        rig.clock.t += 3.0
        rig.gcs_sends(_heartbeat())
        rig.gcs_sends(GCS.param_set_encode(1, 1, b"SIM_WIND_SPD", 9.0, mavlink.MAV_PARAM_TYPE_REAL32))
        rig.gcs_sends(_command(INJECT, SIGNAL, OK, 0))  # the OK cannot arrive either
    assert ep.stats.rx_muted == 15
    assert ep.gcs_seen() == seen
    assert rig.proc.registry.get("SIM_WIND_SPD") == 0.0
    assert ep.rx_muted()
    # telemetry still goes out meanwhile (the simulated-time streams of 300 frames; nothing answered)
    rig.step(300)
    sent = ep.sent_types()
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "SIM_STATE"} <= set(sent)
    assert "COMMAND_ACK" not in sent and "PARAM_VALUE" not in sent
    # 20 s after the injection it clears itself (announced), and the vehicle hears again
    rig.clock.t += 20.0 - 15.0
    rig.step()
    assert not ep.rx_muted()
    texts = statustexts([m for _, m in ep.sent])
    assert any(t.startswith("Failure cleared: MAVLink signal back after") for t in texts), texts
    rig.gcs_sends(_heartbeat())
    assert ep.gcs_seen() == rig.clock.t
    rig.gcs_sends(GCS.param_set_encode(1, 1, b"SIM_WIND_SPD", 9.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert rig.proc.registry.get("SIM_WIND_SPD") == 9.0
    assert ep.stats.rx_muted == 15


def test_mavlink_signal_off_with_zero_lasts_until_restart() -> None:
    rig = SignalRig(["failure.signal_loss_s=0"])
    rig.gcs_sends(_command(INJECT, SIGNAL, OFF, 0))
    rig.clock.t += 1e6
    rig.gcs_sends(_heartbeat())
    assert rig.ep.rx_muted() and rig.ep.stats.rx_muted == 1 and rig.ep.gcs_seen() is None


def test_mavlink_signal_messages_already_queued_are_dropped_too() -> None:
    rig = SignalRig()
    rig.ep.receive(_command(INJECT, SIGNAL, OFF, 0))
    rig.step()
    rig.ep.mute_rx(0.0)  # not muted: queue two messages, then mute before they are served
    rig.ep.receive(_heartbeat())
    rig.ep.receive(_heartbeat())
    assert rig.ep.pending() == 2
    rig.ep.mute_rx(10.0)
    assert rig.ep.poll() == [] and rig.ep.pending() == 0 and rig.ep.stats.rx_muted == 2


def test_mavlink_signal_ok_unmutes_when_it_reaches_the_injector() -> None:
    """Over MAVLink the OK cannot arrive while muted; from inside the vehicle it unmutes."""
    from autopilot.mavlink.commands import Command

    rig = SignalRig()
    ack_none, texts = rig.inject(SIGNAL, OK)  # nothing to clear
    assert ack_none.result == mavlink.MAV_RESULT_ACCEPTED and "no MAVLink signal failure" in texts[0]
    rig.gcs_sends(_command(INJECT, SIGNAL, OFF, 0))
    assert rig.ep.rx_muted()
    out = rig.proc.server.failures.execute(Command(INJECT, SIGNAL, OK, 0, 0, 0, 0, 0, 0, False, 0, 0, (255, 190)))
    assert out.result == mavlink.MAV_RESULT_ACCEPTED and out.text == "Failure cleared: MAVLink signal"
    assert not rig.ep.rx_muted()


def test_mavlink_signal_on_an_endpoint_that_cannot_mute_is_unsupported(rig: FailureRig) -> None:
    """param_rig's FakeEndpoint has no receive side to mute."""
    ack, texts = rig.inject(SIGNAL, OFF)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert texts == ["Failure injection: MAVLink signal off not supported"]
