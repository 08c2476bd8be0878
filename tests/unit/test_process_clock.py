"""The autopilot's reading of the plant's CLOCK status (``PlantClock.news``, reported by
``AutopilotProcess._report_clock``): a plant that announces it is stopping, and a plant whose frame period is not the one this
autopilot is configured for, are both reported (STATUSTEXT and log), once per change."""

from __future__ import annotations

import dataclasses

from autopilot.plant_link import ClockStatus, Mode, PlantState
from param_rig import Rig as ParamRig


def _texts(rig: ParamRig) -> list[str]:
    return [e.text for e in rig.proc.commander.drain_events() if e.text]


def _clock(state: PlantState = PlantState.RUNNING, period_us: int = 4000) -> ClockStatus:
    return ClockStatus(frame=10, t_us=40_000, frame_period_us=period_us, mode=Mode.LOCKSTEP, state=state,
                       speedup=0.0)


def test_plant_stopping_is_reported_once_per_stop() -> None:
    rig = ParamRig()
    _texts(rig)
    rig.proc.clock.status = _clock()
    rig.proc._report_clock()
    assert not [t for t in _texts(rig) if "stopping" in t]
    rig.proc.clock.status = _clock(PlantState.STOPPING)
    rig.proc._report_clock()
    rig.proc.clock.status = dataclasses.replace(_clock(PlantState.STOPPING), frame=11)
    rig.proc._report_clock()
    said = [t for t in _texts(rig) if "stopping" in t]
    assert said == ["Plant stopping at t=0.04 s (simulator closing its link)"]
    rig.proc.clock.status = _clock(PlantState.STARTING)  # a restarted plant, then a second stop
    rig.proc._report_clock()
    rig.proc.clock.status = _clock(PlantState.STOPPING)
    rig.proc._report_clock()
    assert [t for t in _texts(rig) if "stopping" in t] == ["Plant stopping at t=0.04 s (simulator closing its link)"]


def test_frame_period_mismatch_is_reported_once_per_value() -> None:
    rig = ParamRig()
    _texts(rig)
    rig.proc.clock.status = _clock(period_us=4000)  # 250 Hz: the configured IMU rate
    rig.proc._report_clock()
    assert not [t for t in _texts(rig) if "frame period" in t]
    rig.proc.clock.status = _clock(period_us=2000)
    rig.proc._report_clock()
    rig.proc.clock.status = dataclasses.replace(_clock(period_us=2000), frame=11)
    rig.proc._report_clock()
    said = [t for t in _texts(rig) if "frame period" in t]
    assert said == ["Plant frame period 2000 us, expected 4000 us (sensors.imu.rate_hz differs between plant "
                    "and autopilot)"]
