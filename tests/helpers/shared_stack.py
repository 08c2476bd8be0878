"""One ``sim-vehicle`` for a whole test session, put back between tests (ArduPilot autotest's
``context_push`` / ``context_pop`` and reboot, instead of a new vehicle per test).

A test that only needs a vehicle in a known state (disarmed, on the ground at home, default
parameters, no mission) takes the ``shared_vehicle`` fixture of ``tests/conftest.py``: the stack
is started by the first test that asks for it and stopped before a test that does not use it
(the shared tests run one after the other, so it normally starts once per session and
pytest-xdist worker), and around every test :class:`SharedStack`

1. before it: checks the vehicle is disarmed, on the ground at home, with its pre-arm checks
   passing, and hands out a fresh ``gcs_tools`` :class:`~gcs_tools.vehicle.Vehicle`
   connection (the test's own ground station);
2. after it: disarms (forced if the test left it flying), clears the mission, sets back every
   parameter the test changed (the full list is compared with the one read at start: a
   parameter set by any client, MAVProxy or MAVSDK included, is undone), then restarts the
   plant's scenario with the plant link's RESET (``docs/plant-link.md``: a new plant epoch,
   frame 0; the autopilot re-initialises its estimator, controllers and commander, and says
   "Plant restarted: vehicle reset") and waits until the vehicle is ready again.

A test that kills a process, changes ports, starts a fleet or needs its own configuration still
starts its own stack (``helpers.stack.SimVehicle``).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from autopilot.plant_link import PlantLinkClient  # noqa: E402
from gcs_tools.api import Vehicle, WaitTimeout, connect, mavlink  # noqa: E402
from gcs_tools.param_client import float32_equal  # noqa: E402
import numpy as np  # noqa: E402

from helpers.processes import ProcessManager, free_tcp_port, wait_until  # noqa: E402
from helpers.stack import SimVehicle, Truth  # noqa: E402

#: Bounds (wall-clock s) of the between-test steps; at ``--speedup max`` each takes well under 1 s.
READY_TIMEOUT_S = 60.0
RESET_TIMEOUT_S = 30.0
#: "At home on the ground": the estimate within this of home (m) and at rest.
HOME_TOL_M = 0.15


def sim_time_s(v: Vehicle) -> float:
    """The vehicle's time since boot (s, simulated) in its latest LOCAL_POSITION_NED (waits up
    to 5 s for one if none came yet)."""
    lp = v.last("LOCAL_POSITION_NED") or v.wait_message("LOCAL_POSITION_NED", 5.0)
    return lp.time_boot_ms * 1e-3


class VehicleNotReady(AssertionError):
    """The shared vehicle is not disarmed on the ground at home (the previous test left it so)."""


class SharedStack:
    """The shared stack: ``sim-vehicle`` (lockstep, ``--speedup max``) and the state to restore."""

    def __init__(self, log_dir: Path, scenario: str = "ground-start", seed: int = 0,
                 overrides: tuple[str, ...] = ()) -> None:
        self.log_dir = Path(log_dir)
        self.manager = ProcessManager(self.log_dir / "proc-logs")
        self.tests_run = 0
        self.resets = 0
        #: the autopilot's own zenoh listener, for tools that read its plan (``<prefix>/<I>/plan``)
        self.plan_port = free_tcp_port()
        self.sim = SimVehicle(self.manager, self.log_dir / "stack", scenario, seed=seed, speedup="max",
                              overrides=overrides,
                              extra_args=("--state-dir", str(self.log_dir / "state"),
                                          "--plan-listen", f"tcp/127.0.0.1:{self.plan_port}"))
        try:
            with self._connect() as v:
                self.wait_ready(v)
                self.params0 = v.params.list()  # context_push: the parameters every test starts from
        except BaseException:
            self.close(check=False)
            raise

    # -- the test's ground station --------------------------------------------------------------
    def _connect(self) -> Vehicle:
        return connect(self.sim.connect_string, timeout_s=30)

    def begin(self) -> Vehicle:
        """Before a test: a new connection to a vehicle in the known state (checked)."""
        v = self._connect()
        try:
            self.wait_ready(v)
        except BaseException:
            v.close()
            raise
        return v

    def wait_ready(self, v: Vehicle, since_wall_s: float = 0.0) -> None:
        """Disarmed, ON_GROUND, the estimate at home and at rest, pre-arm checks passing, on
        messages received after wall time ``since_wall_s`` (``time.time()``: e.g. the reset)."""
        def fresh(mtype: str):
            m = v.last(mtype)
            return m if m is not None and time.time() - v.last_age_s(mtype) >= since_wall_s else None

        def ready() -> bool:
            lp, st = fresh("LOCAL_POSITION_NED"), fresh("SYS_STATUS")
            if fresh("HEARTBEAT") is None or fresh("EXTENDED_SYS_STATE") is None:
                return False
            return (not v.armed and v.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
                    and lp is not None and math.hypot(lp.x, lp.y, lp.z) < HOME_TOL_M
                    and math.hypot(lp.vx, lp.vy, lp.vz) < 0.1
                    and st is not None and bool(st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK))
        try:
            v.wait_for(ready, READY_TIMEOUT_S, "the vehicle disarmed on the ground at home, pre-arm checks passing")
        except WaitTimeout as exc:
            lp = v.last("LOCAL_POSITION_NED")
            raise VehicleNotReady(f"{exc}; armed={v.armed} landed_state={v.landed_state()} position={lp}; "
                                  f"texts: {[t.text for t in v.statustexts][-10:]}\n{self.sim.logs()}") from None

    # -- between tests --------------------------------------------------------------------------
    def end(self, v: Vehicle | None) -> None:
        """After a test (whatever it left): disarm, mission clear, parameters back, plant reset."""
        self.tests_run += 1
        if v is not None:
            v.close()
        with self._connect() as gcs:
            if gcs.armed:
                gcs.disarm(force=True, timeout_s=10)
            gcs.mission.clear()
            self.context_pop(gcs)
            self.wait_ready(gcs, since_wall_s=self.reset_plant(gcs))

    def context_pop(self, v: Vehicle) -> list[str]:
        """Set back every parameter that differs from the list read at start; returns their names."""
        now = v.params.list()
        changed = [n for n, (val, _) in now.items() if n in self.params0 and not float32_equal(val, self.params0[n][0])]
        for name in changed:
            value, ptype = self.params0[name]
            v.params.set(name, value, ptype)
        return changed

    def reset_plant(self, v: Vehicle) -> float:
        """The plant link's RESET (plant restarts its scenario); waits for the autopilot to say it
        re-initialised ("Plant restarted: vehicle reset"); returns the wall time (``time.time()``)
        it said so."""
        sent_s = time.time()
        client = PlantLinkClient(connect=[f"tcp/127.0.0.1:{self.sim.zenoh_port}"], connect_timeout_s=10.0,
                                 queue_size=8).open()
        try:
            # RESET names the plant epoch it resets: learn it from a sensor frame
            deadline = time.monotonic() + RESET_TIMEOUT_S
            while client.plant_epoch is None:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no sensor frame from the plant on port {self.sim.zenoh_port}")
                v.recv(0.02)
            client.send_reset()
            v.wait_for(lambda: any(t.t_s >= sent_s and "Plant restarted" in t.text for t in v.statustexts),
                       RESET_TIMEOUT_S, "the autopilot to report the plant restart")
            said_s = time.time()
        finally:
            client.close()
        self.resets += 1
        return said_s

    def truth(self, until_s: float | None = None) -> Truth:
        """The plant's truth log of the current plant session (the rows after the last reset);
        with ``until_s``, waits (bounded) until the log reaches that simulated time (s)."""
        def read() -> Truth | None:
            try:
                t = Truth.read(self.sim.truth_csv)
            except (AssertionError, ValueError, TypeError, KeyError, OSError):  # empty, or a line being written
                return None
            back = np.nonzero(np.diff(t.t_s) < 0)[0]
            i0 = int(back[-1]) + 1 if len(back) else 0
            t = Truth(t.t_s[i0:], t.pos_m[i0:], t.omega_rad_s[i0:])
            return t if until_s is None or (len(t.t_s) and t.t_s[-1] >= until_s) else None
        return wait_until(read, RESET_TIMEOUT_S, interval=0.05,
                          message=f"the truth log up to t = {until_s} s of this plant session")

    def close(self, check: bool = True) -> None:
        try:
            self.sim.stop(check=check)
        finally:
            self.manager.cleanup()
