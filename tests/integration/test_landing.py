"""Touchdown safety on real processes: ``sitl`` (lockstep, truth log) + ``autopilot`` (EKF) over
zenoh on free localhost ports, flown by a pymavlink client: take off, hover, LAND.

Asserted on the plant's truth log after the touchdown (the last time z reaches 0): the vehicle
stays on the ground (no bounce above 5 cm, no re-takeoff), does not slide (< 5 cm), the rotors
stop within ``MOTORS_STOP_S`` and stay stopped, and the autopilot disarms within ``DISARM_S``
(land detector ``land_detect_s`` 0.5 s + ``land_disarm_delay_s`` 1 s + the estimator noticing
the stop, ~0.2 s; measured ~0.6 s / ~1.7 s). The estimator stays healthy through the touchdown:
no ESTIMATOR_STATUS with ESTIMATOR_ACCEL_ERROR (the unhealthy flag), SYS_STATUS AHRS healthy, no
estimator failsafe text. Both on ground-start and ground-disturbed (wind, gust, drag, mass and
thrust-coefficient errors). Bounded time; every process is stopped afterwards.
"""

from __future__ import annotations

import csv
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from helpers import mavlink_verbs

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

MOTORS_STOP_S = 1.5  # rotors at zero at most this long after the touchdown (sim time)
DISARM_S = 3.0  # disarmed at most this long after the touchdown (sim time)
BOUNCE_M = 0.05
DRIFT_M = 0.05


class Watch(mavlink_verbs.Watch):
    """Every message read goes through here: estimator health and texts are recorded."""

    def __init__(self, m) -> None:
        super().__init__(m)
        self.ekf_bad: list[tuple[int, int]] = []  # (time_usec, flags) of unhealthy ESTIMATOR_STATUS
        self.ahrs_bad = 0
        self.armed_seen = False
        self.n_estimator_status = 0

    def note(self, msg) -> None:
        t = msg.get_type()
        if t == "ESTIMATOR_STATUS" and self.armed_seen:
            self.n_estimator_status += 1
            if msg.flags & mavlink.ESTIMATOR_ACCEL_ERROR:
                self.ekf_bad.append((msg.time_usec, msg.flags))
        elif t == "SYS_STATUS" and self.armed_seen:
            if (msg.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_AHRS
                    and not msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_AHRS):
                self.ahrs_bad += 1


def _read_csv(path) -> list[dict[str, float]]:
    with open(path) as fh:
        rows = []
        for r in csv.DictReader(fh):
            rows.append({k: (float(v) if k not in ("mode", "sim_event") else v) for k, v in r.items()})
        return rows


@pytest.mark.parametrize("scenario", ["ground-start", "ground-disturbed"])
def test_takeoff_hover_land_clean_touchdown(processes, tmp_path, scenario) -> None:
    truth_path = tmp_path / "truth.csv"
    log_dir = tmp_path / "ap"
    sitl, zenoh_ep = processes.start_sitl("--lockstep", "--scenario", scenario, "--truth-log", str(truth_path))
    ap, m, _ = mavlink_verbs.start_autopilot(processes, zenoh_ep, "--estimator", "ekf", "--log", str(log_dir),
                                             scenario=scenario)
    w = Watch(m)
    w.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 40)
    m.set_mode("GUIDED")
    assert mavlink_verbs.command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    w.armed_seen = True
    assert mavlink_verbs.command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5).result == mavlink.MAV_RESULT_ACCEPTED
    w.wait("EXTENDED_SYS_STATE", lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 60)
    # hover 3 s of simulated time, then land
    t0 = w.wait("LOCAL_POSITION_NED", lambda p: -p.z > 1.35, 30).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t0 > 3000, 30)
    m.set_mode("LAND")
    w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS
           and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 90)
    # 3 s of simulated time on the ground after the disarm (a re-takeoff would show)
    t_dis = w.wait("LOCAL_POSITION_NED", lambda p: True, 10).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t_dis > 3000, 30)
    assert ap.poll() is None and sitl.poll() is None, ap.output()
    ap.stop(timeout=10)
    sitl.stop(timeout=10)

    texts = w.texts
    assert "Landed" in texts and any("Disarmed (landed)" in t for t in texts), texts
    assert not any("stimator" in t for t in texts), texts  # no estimator failsafe / unhealthy text
    assert w.n_estimator_status > 0 and not w.ekf_bad, (w.ekf_bad, texts)
    assert w.ahrs_bad == 0, texts

    truth = _read_csv(truth_path)
    z = [r["z_m"] for r in truth]
    last_air = max(i for i, v in enumerate(z) if v > 0.2)  # the landing descent
    td = next(i for i in range(last_air, len(z)) if z[i] <= 0.0)
    t_td = truth[td]["t_s"]
    after = truth[td:]
    assert after[-1]["t_s"] - t_td > 4.0, "truth log too short after the touchdown"
    assert max(r["z_m"] for r in after) <= BOUNCE_M, "bounce / re-takeoff after the touchdown"
    x0, y0 = truth[td]["x_m"], truth[td]["y_m"]
    drift = max(((r["x_m"] - x0) ** 2 + (r["y_m"] - y0) ** 2) ** 0.5 for r in after)
    assert drift < DRIFT_M, f"horizontal drift {drift:.3f} m after the touchdown"
    omegas = [max(r[f"omega{i}_rad_s"] for i in range(1, 5)) for r in after]
    stopped = next(k for k, o in enumerate(omegas) if o < 1.0)
    t_stop = after[stopped]["t_s"] - t_td
    assert t_stop <= MOTORS_STOP_S, f"rotors stopped {t_stop:.2f} s after the touchdown"
    assert max(omegas[stopped:]) < 20.0, "rotors spun up again on the ground"
    # the autopilot's log: disarm time (simulated) and the estimate stays near the ground
    ap_rows = _read_csv(log_dir / "autopilot-0.csv")
    t_disarm = next(r["t_s"] for r in ap_rows if r["t_s"] > t_td and r["armed"] == 0.0)
    assert t_disarm - t_td <= DISARM_S, f"disarmed {t_disarm - t_td:.2f} s after the touchdown"
    est_z = [r["z"] for r in ap_rows if r["t_s"] >= t_td]
    assert min(est_z) > -0.1 and max(est_z) < 0.1, "estimate left the ground plane"
    print(f"{scenario}: touchdown t={t_td:.3f} s, rotors stopped +{t_stop:.3f} s, disarmed "
          f"+{t_disarm - t_td:.3f} s, drift {drift * 1000:.1f} mm, estimate z in "
          f"[{min(est_z):.3f}, {max(est_z):.3f}] m")
