"""SIM settings sent to a real ``python -m sitl`` process over zenoh (key ``<prefix>/<I>/sim``).

A :class:`autopilot.plant_link.PlantLinkClient` flies the plant in lockstep, sends SIM settings
(GPS off, a 4 m/s wind from the north) and a setting with an unknown name; the plant logs and
counts the bad one (CLOCK ``malformed``), goes on, and applies the good ones at its next frame:
the frames stop carrying position fixes, the truth shows the wind, and the truth log names the
settings in ``sim_event`` on that frame. A plant reset keeps them.
"""

from __future__ import annotations

import queue

import pytest

from autopilot import plant_link as pl
from autopilot.configuration import load_config
from helpers.processes import wait_until
from sitl.truth_log import TRUTH_COLUMNS, read_truth_log

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

PERIOD_US = 4000
OMEGA_HOVER = load_config("paper-nominal").vehicle.omega_hover_rad_s


def _client(endpoint: str) -> pl.PlantLinkClient:
    return pl.PlantLinkClient(connect=[endpoint], connect_timeout_s=15.0, subscribe_truth=True,
                              subscribe_clock=True).open()


def _fly(client: pl.PlantLinkClient, msg: pl.SensorMessage, n: int) -> list[pl.SensorMessage]:
    """Answer ``n`` frames in lockstep from ``msg`` (re-sends answered again); the new frames."""
    out = []
    for _ in range(n):
        client.send_command(msg, [OMEGA_HOVER] * 4)
        while True:
            nxt = client.sensors.get(timeout=5.0)
            if nxt.epoch == msg.epoch and nxt.frame.frame > msg.frame.frame:
                break
            if nxt.epoch == msg.epoch and nxt.frame.frame == msg.frame.frame:
                client.send_command(msg, [OMEGA_HOVER] * 4)
        msg = nxt
        out.append(msg)
    return out


def _drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def _clock(client: pl.PlantLinkClient, predicate, timeout: float = 5.0) -> pl.ClockStatus:
    def find():
        return next((m.status for m in _drain(client.clock) if predicate(m.status)), None)
    return wait_until(find, timeout=timeout, message="a clock message satisfying the condition")


def test_sim_settings_reach_the_plant_and_the_truth_log(processes, tmp_path):
    truth_csv = tmp_path / "truth.csv"
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "paper-nominal", "--truth-log", str(truth_csv))
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        before = _fly(client, first, 10)
        assert sum(m.frame.position is not None for m in before) == 2          # frames 5, 10

        # A bad name first: rejected, counted, logged; the plant goes on.
        client.publish_sim_raw(pl.encode_sim_setting(pl.SimValue("SIM_NOPE", 1.0), instance=0, epoch=client.epoch))
        sitl.wait_for_log(r"rejected SIM setting SIM_NOPE=1\.0 .*unknown SIM setting", timeout=10)
        client.send_sim("SIM_GPS_DISABLE", 1)
        client.send_sim("SIM_DRAG_LIN", 0.5)
        client.send_sim("SIM_WIND_SPD", 4.0)      # from SIM_WIND_DIR = 0: the north
        # Lockstep: the plant is at frame 10 until answered; once it has both, answer.
        sitl.wait_for_log(r"SIM SIM_WIND_SPD=4\.0 from epoch [0-9a-f]{8}: takes effect at frame 11", timeout=10)
        _drain(client.truth)
        after = _fly(client, before[-1], 30)
        assert [m.frame.frame for m in after] == list(range(11, 41))
        assert all(m.frame.position is None for m in after), "SIM_GPS_DISABLE=1: no position fixes"
        assert sum(m.frame.heading is not None for m in after) == 6             # the heading goes on
        truth = {t.frame: t.truth for t in wait_until(
            lambda: (lambda ts: ts if any(t.frame == 40 for t in ts) else None)(_drain(client.truth)),
            timeout=5, message="the truth of frame 40")}
        assert truth[40].wind_m_s == pytest.approx([0.0, -4.0, 0.0], abs=1e-12)
        assert truth[40].vel_m_s[1] < -0.1                                      # the drag blows it south
        st = _clock(client, lambda s: s.malformed >= 1)
        assert st.malformed == 1 and st.commands_ignored == 0

        # A reset keeps the settings: frame 0 of the new session has no position either.
        client.send_reset()
        f0 = wait_until(lambda: next((m for m in _drain(client.sensors) if m.epoch != first.epoch), None),
                        timeout=5, message="frame 0 of the new plant session")
        assert f0.frame.frame == 0 and f0.frame.position is None and f0.frame.heading is not None
        again = _fly(client, f0, 10)
        assert all(m.frame.position is None for m in again)
        sitl.send_signal()
        rc = sitl.wait(timeout=10.0)
    finally:
        client.close()
    assert rc == 0, sitl.output()
    err = sitl.stderr()
    assert "sim=3 sim_rejected=1" in err

    header, rows = read_truth_log(truth_csv)
    assert header == list(TRUTH_COLUMNS) and header[-1] == "sim_event"
    col = {c: i for i, c in enumerate(header)}
    assert len(rows) == 41 + 11                         # frames 0..40, then 0..10 after the reset
    events = [(i, r[col["sim_event"]]) for i, r in enumerate(rows) if r[col["sim_event"]]]
    applied = "SIM_GPS_DISABLE=1;SIM_DRAG_LIN=0.5;SIM_WIND_SPD=4"
    assert events == [(11, applied), (41, applied)]     # where applied, and frame 0 after the reset
    assert rows[11][col["t_s"]] == 11 * PERIOD_US / 1e6 and rows[41][col["t_s"]] == 0.0
    assert rows[10][col["wind_y_m_s"]] == 0.0
    assert all(r[col["wind_y_m_s"]] == pytest.approx(-4.0, abs=1e-12) for r in rows[11:])
    assert rows[40][col["vy_m_s"]] == truth[40].vel_m_s[1]
