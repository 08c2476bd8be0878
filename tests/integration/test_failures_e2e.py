"""Scripted failures end to end (docs/failures.md): a real ``sim-vehicle`` (``ground-start``,
``--speedup max``, seed 0, free ports) per case, driven over MAVLink by ``gcs_tools.failures``
(its ``main``, in-process, against the stack's TCP endpoint) with a small script: take off to
2 m, hover 1 s, inject at t = 1 s, watch 10-25 s of vehicle time.

Each case checks the tool's report (ACK ACCEPTED, the detection STATUSTEXT, the failsafe mode),
and the outcome in the plant's truth log (its ``sim_event`` column marks the frame the failure
took effect): GPS off -> position lost, LAND after FS_POS_TIMEOUT, disarmed on the ground, drift
< 3 m; IMU garbage -> IMU failed, LAND, disarmed on the ground, tilt < 1 rad before touchdown;
MAG off -> reported, hover held within 0.3 m; motor 1 off -> reported, on the ground at the end,
no process crash; baro off (baro enabled) -> reported, hover held; wind beyond the limits (SIM_
parameters) -> reported, LAND drifting level, not climbing, disarmed on the ground. And MAV_CMD_INJECT_FAILURE is
DENIED with SYS_FAILURE_EN = 0.
"""

from __future__ import annotations

import csv
import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from gcs_tools import failures
from helpers.stack import SimVehicle

pytestmark = [pytest.mark.integration, pytest.mark.timeout(420)]

SCENARIO = "ground-start"
INJECT_T_S = 1.0


def _truth(path):
    """t, ENU position, (phi, theta), and the sim_event texts of the truth log."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows, f"{path} is empty"
    t = np.array([float(r["t_s"]) for r in rows])
    pos = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    att = np.array([[float(r["phi_rad"]), float(r["theta_rad"])] for r in rows])
    events = [r.get("sim_event") or "" for r in rows]
    return t, pos, att, events


def _event_index(events, item: str) -> int:
    hits = [i for i, e in enumerate(events) if item in e.split(";")]
    assert hits, f"{item} never reached the plant"
    return hits[0]


def _fly(processes, tmp_path, inject: str | None, duration_s: float, overrides=(), enable=True,
         takeoff=True, steps: tuple[str, ...] = ()):
    """Start a stack, run a script of one injection at INJECT_T_S (``inject``) or of ``steps``
    (each the body of a ``[[step]]`` table, e.g. ``'param = {name = "SIM_WIND_SPD", value = 12.0}'``,
    all at INJECT_T_S); (report, truth)."""
    head = [f"enable = {'true' if enable else 'false'}", f"duration_s = {duration_s}"]
    if takeoff:
        head += ["takeoff_alt_m = 2.0", "hover_s = 1.0"]
    bodies = ([f"inject = {inject}"] if inject is not None else []) + list(steps)
    script = tmp_path / "script.toml"
    script.write_text("[script]\n" + "\n".join(head) + "\n"
                      + "".join(f"\n[[step]]\nt_s = {INJECT_T_S}\n{b}\n" for b in bodies))
    out = tmp_path / "report.json"
    stack = SimVehicle(processes, tmp_path / "logs", scenario=SCENARIO, speedup="max", overrides=overrides)
    try:
        code = failures.main([str(script), "--connect", stack.connect_string, "--out", str(out),
                              "--quiet", "--wall-limit-s", "240"])
        assert code == 0, stack.logs()
        running = stack.proc.running()
    finally:
        stack.stop()
    assert running, "the stack died during the run"
    report = json.loads(out.read_text())
    print(json.dumps({k: report[k] for k in ("steps", "final", "end_s")}, indent=1))
    print("texts:", [(x["t_s"], x["text"]) for x in report["statustexts"]])
    print("events:", [(e["t_s"], e["event"], e["value"]) for e in report["events"]])
    return report, _truth(stack.truth_csv)


def _modes(step) -> list[str]:
    return [m["mode"] for m in step["modes_after"]]


def test_gps_off_position_lost_land_after_timeout_disarmed_on_the_ground(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "gps", type = "off"}', 30.0)
    step = report["steps"][0]
    assert step["result"] == "ACCEPTED"
    det = step["detection"]
    assert det and det["text"].startswith("EKF: position lost"), report["statustexts"]
    assert det["delay_s"] < 1.0, det
    land = [m for m in step["modes_after"] if m["mode"] == "LAND"]
    assert land, step
    # LAND FS_POS_TIMEOUT (5 s) after the report
    assert 4.5 <= land[0]["t_s"] - det["t_s"] <= 6.0, (land, det)
    assert report["final"]["armed"] is False, report["final"]
    i0 = _event_index(events, "SIM_GPS_DISABLE=1")
    horiz = np.hypot(*(pos[i0:, :2] - pos[i0, :2]).T)
    print(f"truth: injected at {t[i0]:.2f} s, max horizontal {horiz.max():.2f} m, final z {pos[-1, 2]:.2f} m, "
          f"max tilt {np.abs(att[i0:]).max():.3f} rad")
    assert horiz.max() < 3.0
    assert pos[-1, 2] < 0.2


def test_imu_garbage_imu_failed_lands_and_disarms_level(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "gyro", type = "garbage"}', 15.0)
    step = report["steps"][0]
    assert step["result"] == "ACCEPTED"
    det = step["detection"]
    assert det and det["text"].startswith("EKF: IMU failed"), report["statustexts"]
    assert det["delay_s"] < 0.5, det
    assert "LAND" in _modes(step), step
    assert report["final"]["armed"] is False, report["final"]
    i0 = _event_index(events, "SIM_IMU_FAIL=3")
    down = np.nonzero(pos[i0:, 2] < 0.1)[0]
    assert len(down), f"never on the ground; z from {pos[i0, 2]:.2f} to {pos[-1, 2]:.2f}"
    i_td = i0 + int(down[0])
    horiz = np.hypot(*(pos[i0:, :2] - pos[i0, :2]).T)
    tilt = np.abs(att[i0:i_td + 1]).max()
    print(f"truth: injected at {t[i0]:.2f} s, touchdown at {t[i_td]:.2f} s, tilt before {tilt:.3f} rad, "
          f"max horizontal {horiz.max():.2f} m, final z {pos[-1, 2]:.2f} m")
    assert tilt < 1.0
    assert pos[-1, 2] < 0.2


def test_mag_off_reported_and_hover_held(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "mag", type = "off"}', 12.0)
    step = report["steps"][0]
    assert step["result"] == "ACCEPTED"
    det = step["detection"]
    assert det and det["text"].startswith("EKF: heading lost"), report["statustexts"]
    assert _modes(step) == [] and step["mode_end"] == "GUIDED", step
    assert report["final"]["armed"] is True
    i0 = _event_index(events, "SIM_MAG_DISABLE=1")
    dev = np.linalg.norm(pos[i0:] - pos[i0], axis=1)
    print(f"truth: injected at {t[i0]:.2f} s, max deviation {dev.max():.3f} m, z {pos[-1, 2]:.2f} m")
    assert dev.max() < 0.3


def test_motor_off_reported_and_comes_down_without_a_crash_of_the_processes(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "motor", type = "off", instance = 1}', 10.0)
    step = report["steps"][0]
    assert step["result"] == "ACCEPTED"
    det = step["detection"]
    assert det and ("saturation" in det["text"].lower() or "attitude control" in det["text"].lower()), \
        report["statustexts"]
    assert "LAND" in _modes(step), step
    i0 = _event_index(events, "SIM_ENGINE_FAIL=1")
    print(f"truth: injected at {t[i0]:.2f} s, final z {pos[-1, 2]:.2f} m, max tilt {np.abs(att[i0:]).max():.2f} rad, "
          f"horizontal {np.hypot(*(pos[-1, :2] - pos[i0, :2])):.2f} m")
    assert pos[-1, 2] < 0.2


def test_baro_off_reported_and_hover_held(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "baro", type = "off"}', 12.0,
                                         overrides=("sensors.baro.enabled=true",))
    step = report["steps"][0]
    assert step["result"] == "ACCEPTED"
    det = step["detection"]
    assert det and det["text"].startswith("EKF: barometer lost"), report["statustexts"]
    assert _modes(step) == [] and step["mode_end"] == "GUIDED", step
    assert report["final"]["armed"] is True
    i0 = _event_index(events, "SIM_BARO_DISABLE=1")
    dev = np.linalg.norm(pos[i0:] - pos[i0], axis=1)
    print(f"truth: injected at {t[i0]:.2f} s, max deviation {dev.max():.3f} m, z {pos[-1, 2]:.2f} m")
    assert dev.max() < 0.3


def test_wind_beyond_limits_reported_lands_drifting_downwind_not_climbing(processes, tmp_path) -> None:
    """SIM_ weather over MAVLink: 12 m/s of wind on 1 N s/m of drag (12 N against the ~6.4 N the
    rotors hold at the tilt limit). "Wind beyond limits" -> LAND (FS_WIND_ACT 1) flown level,
    drifting with the wind instead of climbing at the tilt limit; disarmed on the ground."""
    report, (t, pos, att, events) = _fly(
        processes, tmp_path, None, 60.0,
        steps=('param = {name = "SIM_DRAG_LIN", value = 1.0}', 'param = {name = "SIM_WIND_SPD", value = 12.0}'))
    wind_step = report["steps"][1]
    det = wind_step["detection"]
    assert det and det["text"].startswith("Wind beyond limits"), report["statustexts"]
    assert det["delay_s"] < 4.0, det
    assert "LAND" in _modes(wind_step), wind_step
    assert report["final"]["armed"] is False, report["final"]
    i0 = _event_index(events, "SIM_WIND_SPD=12")
    t_det = t[i0] + det["delay_s"]
    after = np.nonzero(t >= t_det + 1.0)[0]
    z_at = pos[np.searchsorted(t, t_det), 2]
    armed_rows = after[pos[after, 2] > 0.1]
    horiz = np.hypot(*(pos[-1, :2] - pos[i0, :2]))
    print(f"truth: wind at {t[i0]:.2f} s, reported {det['delay_s']:.2f} s later at z {z_at:.2f} m, "
          f"max z after {pos[after, 2].max():.2f} m, max tilt airborne after "
          f"{np.abs(att[armed_rows]).max() if len(armed_rows) else 0.0:.3f} rad, "
          f"landed {horiz:.1f} m downwind, final z {pos[-1, 2]:.2f} m")
    assert pos[after, 2].max() <= z_at + 0.5, "climbed after the wind failsafe"
    assert len(armed_rows) == 0 or np.abs(att[armed_rows]).max() < 0.1, "not flown level"
    assert pos[-1, 2] < 0.2


def test_inject_failure_denied_without_sys_failure_en(processes, tmp_path) -> None:
    report, (t, pos, att, events) = _fly(processes, tmp_path, '{unit = "gps", type = "off"}', 3.0,
                                         enable=False, takeoff=False)
    step = report["steps"][0]
    assert step["result"] == "DENIED"
    assert any(x["text"] == "Failure injection disabled (SYS_FAILURE_EN)" for x in report["statustexts"])
    assert not any("SIM_GPS_DISABLE" in e for e in events)
