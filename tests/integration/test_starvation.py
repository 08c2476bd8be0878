"""The safety report's reproductions, end to end: a ground station that floods the vehicle must
never make it fly away silently.

Real ``sim-vehicle`` stacks (``ground-start``) on free ports; a pymavlink ground station arms in
GUIDED, takes off to 2 m and, while the vehicle hovers, either

- sends one legal REQUEST_DATA_STREAM (MAV_DATA_STREAM_ALL, 20,000 Hz, start), or
- pushes 200,000 mixed random, bit-flipped and CRC-valid frames (``gcs_tools.flood``) over
  a second TCP connection as fast as the socket takes them,

and keeps reading telemetry for ``REPRO_S`` seconds. Pass: the plant's truth stays within 0.3 m
of the hover point for the whole window, or the vehicle reported a control-loop failsafe and
landed below where it was. The plant is free-running at 1x (``--free-running``: the real-time
deadline case, where a late loop could lose control) for the repeated runs, and lockstep at 1x
(the default, where a late loop only slows simulated time) once each.

Repetitions: ``STARVATION_REPEAT`` (environment, default 10; the report asked for ten runs of
each reproduction), ``STARVATION_CONCURRENCY`` stacks at a time (default 1). Two free-running
stacks and their ground stations on two cores starve each other from outside: in 1 of 10 runs
each the vehicle then reported the overruns and failed safe but landed 1.3-3.5 m from its hover
point, which is the CPU, not the ground station, taking the vehicle away.

What the product promises on a CPU starved from outside (free-running): it reports the
overruns, fails safe (BRAKE, then LAND), lands and never climbs away. It does not yet promise to
land where it hovered: in the soak run of 2026-12-21, one stack at a time, 8 of 10 stream runs
held within 0.03 m, one strayed 2.0 m, failed safe and landed within 0.3 m of its hover point,
and one lost attitude control after the overrun failsafe ("loss of attitude control -> LAND")
and landed 20 m away. Such a run is
reported as an xfail naming that defect (the speed work of issue 22 owns the starved loop), never
as a pass; anything else outside the promise fails the test. In lockstep nothing may be lost.

What a run proves: a run *reached* the reproduction when the traffic ran against an armed
vehicle hovering at 2 m. Every run that reached it must pass. At least ``MIN_REACHED`` of the
runs must reach it; when fewer do because the free-running autopilot cannot hold real time on
this machine (arming refused with "control loop overrunning", or the overrun failsafe during the
climb: issue 22's speed work owns that), the test ends as an xfail naming that cause, never as
a silent pass.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from gcs_tools.api import ArmingRefused, WaitTimeout, connect, mavlink
from gcs_tools.flood import mixed_flood
from helpers.processes import ProcessManager

from helpers.shared_stack import sim_time_s  # noqa: E402
from helpers.stack import SimVehicle, Truth  # noqa: E402

REPEAT = int(os.environ.get("STARVATION_REPEAT", "10"))
CONCURRENCY = max(1, int(os.environ.get("STARVATION_CONCURRENCY", "1")))
#: Runs (of REPEAT) that must reach the reproduction (an armed vehicle hovering under the traffic).
MIN_REACHED = max(1, (REPEAT + 1) // 2)
#: A run's report starts with this when it did not reach the reproduction.
NOT_REACHED = "[starvation] not reached:"
HOVER_ALT_M = 2.0
REPRO_S = 20.0
TOLERANCE_M = 0.3
FLOOD_FRAMES = 200_000

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240 + 120 * ((REPEAT + CONCURRENCY - 1) // CONCURRENCY))]

_FLOOD: bytes | None = None


def _flood_bytes() -> bytes:
    global _FLOOD
    if _FLOOD is None:
        _FLOOD = mixed_flood(FLOOD_FRAMES, seed=7)
    return _FLOOD


def _push_flood(port: int, data: bytes, done: threading.Event, stop: threading.Event | None = None) -> None:
    """Send the flood (``done`` once all of it is out), then drain the replies (for ``REPRO_S``
    or until ``stop``). The stack may stop first (the run is over, the flood still
    back-pressured): a reset connection ends the thread quietly, and the report says whether
    the flood was fully sent."""
    try:
        _push_flood_on(port, data, done, stop or threading.Event())
    except (ConnectionError, OSError):
        pass


def _push_flood_on(port: int, data: bytes, done: threading.Event, stop: threading.Event) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        for i in range(0, len(data), 16384):
            if stop.is_set():
                return
            s.sendall(data[i:i + 16384])
        done.set()
        s.settimeout(0.2)
        end = time.monotonic() + REPRO_S
        while time.monotonic() < end and not stop.is_set():  # read (and drop) the replies so the vehicle's sends never block
            try:
                if not s.recv(65536):
                    break
            except (socket.timeout, OSError):
                pass


class _EarlyFailsafe(Exception):
    """The overrun failsafe brought the vehicle down before the reproduction started."""

    def __init__(self, t_s: float, texts: list[str]) -> None:
        super().__init__("overrun failsafe before the hover")
        self.t_s, self.texts = t_s, texts


def _hover_under(tmp_path: Path, repro: str, free_running: bool) -> str:
    """One run; returns its one-line report, raises AssertionError if it failed."""
    try:
        return _hover_once(tmp_path, repro, free_running)
    except _EarlyFailsafe as early:
        truth = Truth.read(tmp_path / "stack" / "truth.csv")
        start = truth.pos_m[0]
        assert truth.pos_m[-1, 2] < 0.2, f"overrun failsafe reported but the vehicle did not land: {early.texts[-10:]}"
        assert np.linalg.norm(truth.pos_m[-1, :2] - start[:2]) < TOLERANCE_M
        assert np.max(truth.pos_m[:, 2]) < HOVER_ALT_M + TOLERANCE_M
        return (f"{NOT_REACHED} {repro}: overrun failsafe during the climb (max {np.max(truth.pos_m[:, 2]):.2f} m), "
                f"landed {np.linalg.norm(truth.pos_m[-1, :2] - start[:2]):.2f} m from the start")


def _hover_once(tmp_path: Path, repro: str, free_running: bool) -> str:
    extra = ("--free-running",) if free_running else ()
    with ProcessManager(tmp_path / "proc-logs") as manager:
        stack = SimVehicle(manager, tmp_path / "stack", "ground-start", speedup="1", extra_args=extra)
        try:
            v = connect(stack.connect_string, timeout_s=30)
            try:
                v.set_mode("GUIDED")
                try:
                    v.arm_when_ready(timeout_s=40.0)
                except ArmingRefused as exc:
                    # every refusal of the attempts, not only the last one: a starved loop skips
                    # frames, the EKF bridges the IMU gaps with an inflated covariance, and the
                    # refusals alternate between "control loop overrunning" and "estimator not
                    # converged" (seen in CI: 84-87 % of frames skipped, the last refusal the
                    # estimator's). Not starved (no overrun refusal at all): a real failure.
                    refusals = [t.text for t in v.statustexts if t.text.startswith("Arm: ")]
                    if not any("control loop overrunning" in t for t in refusals):
                        raise
                    # the machine cannot run a real-time loop: refusing to take off is the safe outcome
                    return (f"{NOT_REACHED} {repro}: arming refused, the loop overruns before any flight "
                            f"({exc.reason}; refusals: {sorted(set(refusals))})")
                try:
                    v.takeoff(HOVER_ALT_M, wait_s=40, tol_m=0.05)
                except WaitTimeout:
                    texts = [t.text for t in v.statustexts]
                    if not any("Failsafe: control loop overrun" in t for t in texts):
                        raise
                    # overloaded already during the climb: the failsafe must bring it down where it is
                    v.wait_for(lambda: not v.armed, 60.0, "the overrun failsafe to land and disarm")
                    early_failsafe = True
                else:
                    early_failsafe = False
                v.pump(3.0)  # settle
                lp = v.wait_message("LOCAL_POSITION_NED", 5.0)
                t_start_s = lp.time_boot_ms * 1e-3
                flood_done = threading.Event()
                if early_failsafe:
                    texts = [t.text for t in v.statustexts]
                    raise _EarlyFailsafe(t_start_s, texts)
                if repro == "stream":
                    v.conn.mav.request_data_stream_send(v.target_system, v.target_component,
                                                        mavlink.MAV_DATA_STREAM_ALL, 20000, 1)
                else:
                    threading.Thread(target=_push_flood, args=(stack.mavlink_port, _flood_bytes(), flood_done),
                                     daemon=True).start()
                end = time.monotonic() + REPRO_S
                while time.monotonic() < end:
                    v.recv(0.05)
                texts = [t.text for t in v.statustexts]
                if any("Failsafe: control loop overrun" in t for t in texts) and v.armed:
                    # a failsafe late in the window (BRAKE for FS_OVR_HOLD, then LAND) is still
                    # bringing the vehicle down: let it finish (bounded) before the truth is
                    # judged, as the climb-time failsafe above does; the checks stay the same
                    try:
                        v.wait_for(lambda: not v.armed, 60.0, "the overrun failsafe to land and disarm")
                    except WaitTimeout:
                        pass  # judged as it is: the landing check below fails
                    texts = [t.text for t in v.statustexts]
            finally:
                v.close()
        finally:
            stack.stop(check=False)
        stack.stop()
    truth = Truth.read(stack.truth_csv)
    i0 = int(np.searchsorted(truth.t_s, t_start_s))
    hover = truth.pos_m[i0]
    dev = np.linalg.norm(truth.pos_m[i0:] - hover, axis=1)
    mode = "free-running" if free_running else "lockstep"
    sim_s = truth.t_s[-1] - truth.t_s[i0]
    overruns = [t for t in texts if "overrun" in t.lower()]
    report = (f"[starvation] {repro} {mode}: max deviation {dev.max():.3f} m over {sim_s:.1f} s simulated; "
              f"{len(overruns)} overrun texts {overruns[:2]}"
              + (f"; flood fully sent: {flood_done.is_set()}" if repro == "flood" else ""))
    if dev.max() <= TOLERANCE_M:
        return report
    # otherwise only a reported failsafe that landed where the vehicle was is acceptable
    failsafe = [t for t in texts if "Failsafe: control loop overrun" in t]
    assert failsafe, (f"hover lost ({dev.max():.2f} m) without a control-loop failsafe; texts: {texts[-20:]}\n"
                      f"{stack.logs()}")
    assert truth.pos_m[-1, 2] < 0.2, f"failsafe reported but the vehicle did not land: z {truth.pos_m[-1, 2]:.2f} m"
    assert np.max(truth.pos_m[i0:, 2]) < hover[2] + TOLERANCE_M  # it never climbed away
    away_m = float(np.linalg.norm(truth.pos_m[-1, :2] - hover[:2]))
    if away_m >= TOLERANCE_M:
        raise LandedAway(f"{report} -> reported failsafe, landed {away_m:.2f} m from the hover point; texts: "
                         f"{[t for t in texts if 'Failsafe' in t]}")
    return report + " -> reported failsafe, landed"


class LandedAway(Exception):
    """Reported and failed safe, landed, never climbed, but landed beyond ``TOLERANCE_M`` of the
    hover point: the known defect of a free-running loop starved from outside (see the module
    docstring); a failure in lockstep, where nothing may be lost."""


@pytest.mark.parametrize("repro", ["stream", pytest.param("flood", marks=pytest.mark.soak)])
def test_hover_holds_under_gcs_traffic_lockstep_max_speed(shared_vehicle, shared_stack, repro) -> None:
    """The reproduction on the shared stack (lockstep, ``--speedup max``), once each: the stream
    in the default tier, the flood in the soak tier (the autopilot parses its 200,000 frames in
    about 90 s of wall time while simulated time waits for it). The traffic starts against an armed vehicle hovering at 2 m and runs for ``REPRO_S``
    of simulated time (the flood until all of it was sent, too). In lockstep a late loop only
    slows simulated time, so the promise is the whole one: the hover holds within
    ``TOLERANCE_M`` on the plant's truth, and no failsafe."""
    v = shared_vehicle
    v.set_mode("GUIDED")
    v.arm()
    v.takeoff(HOVER_ALT_M, wait_s=60, tol_m=0.05)
    t_start_s = sim_time_s(v) + 2.0  # settle 2 s
    v.wait_for(lambda: sim_time_s(v) >= t_start_s, 60, "the hover to settle")
    assert v.armed and v.mode == "GUIDED"
    done, stop = threading.Event(), threading.Event()
    if repro == "stream":
        v.conn.mav.request_data_stream_send(v.target_system, v.target_component, mavlink.MAV_DATA_STREAM_ALL, 20000, 1)
        done.set()
    else:
        threading.Thread(target=_push_flood, args=(shared_stack.sim.mavlink_port, _flood_bytes(), done, stop),
                         daemon=True).start()
    try:
        # pumped by hand, not with v.wait_for: under the flood simulated time (and with it the
        # vehicle's 1 Hz HEARTBEAT) slows far below wall time, which wait_for takes for a lost link
        wall0 = time.monotonic()
        while not (done.is_set() and sim_time_s(v) >= t_start_s + REPRO_S):
            assert time.monotonic() < wall0 + 240, f"{REPRO_S} s of simulated time under the {repro} not reached"
            v.recv(0.05)
        t_end_s = sim_time_s(v)
        wall_s = time.monotonic() - wall0
        texts = [t.text for t in v.statustexts]
        assert v.armed and v.mode == "GUIDED", texts[-10:]
    finally:
        stop.set()
        if repro == "stream":
            v.conn.mav.request_data_stream_send(v.target_system, v.target_component, mavlink.MAV_DATA_STREAM_ALL, 0, 0)
    assert not [t for t in texts if "Failsafe" in t], texts
    truth = shared_stack.truth(until_s=t_end_s)
    window = (truth.t_s >= t_start_s) & (truth.t_s <= t_end_s)
    hover = truth.pos_m[np.argmax(window)]
    dev = np.linalg.norm(truth.pos_m[window] - hover, axis=1)
    print(f"[starvation] {repro} lockstep max: max deviation {dev.max():.3f} m over {t_end_s - t_start_s:.1f} s "
          f"simulated in {wall_s:.1f} s wall; {sum('overrun' in t.lower() for t in texts)} overrun texts")
    assert dev.max() <= TOLERANCE_M


@pytest.mark.soak
@pytest.mark.parametrize("repro", ["stream", "flood"])
def test_hover_holds_under_gcs_traffic_free_running(tmp_path, repro) -> None:
    """``REPEAT`` independent runs, ``CONCURRENCY`` at a time; every one must pass."""
    from concurrent.futures import ThreadPoolExecutor

    if repro == "flood":
        _flood_bytes()  # build once, before the threads
    with ThreadPoolExecutor(max_workers=CONCURRENCY) as pool:
        futures = [pool.submit(_hover_under, tmp_path / f"run{k}", repro, True) for k in range(REPEAT)]
        outcomes = []
        away: list[str] = []
        for k, f in enumerate(futures):
            try:
                outcomes.append((True, f.result()))
            except LandedAway as exc:
                away.append(f"run {k}: {exc}")
                outcomes.append((True, f"LANDED AWAY run {k}: {exc}"))
            except BaseException as exc:  # noqa: BLE001 - collect every run before failing
                outcomes.append((False, f"run {k}: {type(exc).__name__}: {str(exc)[:3000]}"))
    for ok, text in outcomes:
        print(("\n" if ok else "\nFAILED ") + text)
    failed = [text for ok, text in outcomes if not ok]
    assert not failed, f"{len(failed)} of {REPEAT} runs failed:\n" + "\n".join(failed)
    not_reached = [text for ok, text in outcomes if ok and text.startswith(NOT_REACHED)]
    reached = REPEAT - len(not_reached)
    print(f"\n[starvation] {repro} free-running: reproduction reached in {reached} of {REPEAT} runs "
          f"(at least {MIN_REACHED} required)")
    if away:
        pytest.xfail(f"known defect: {len(away)} of {REPEAT} runs reported the overruns, failed safe and landed "
                     f"without climbing, but away from the hover point (a free-running loop starved from outside "
                     f"loses position and attitude before the failsafe lands it; issue 22): {away[0][:600]}")
    if reached < MIN_REACHED:
        pytest.xfail(f"reproduction reached in only {reached} of {REPEAT} runs: the free-running autopilot "
                     f"cannot hold real time at 1x on this machine (control loop overrunning before the "
                     f"hover; issue 22). First: {not_reached[0]}")


@pytest.mark.soak
@pytest.mark.parametrize("repro", ["stream", "flood"])
def test_hover_holds_under_gcs_traffic_lockstep(tmp_path, repro) -> None:
    text = _hover_under(tmp_path, repro, free_running=False)
    print("\n" + text)
    # in lockstep a late loop only slows simulated time: the reproduction is always reached
    assert not text.startswith(NOT_REACHED), text
