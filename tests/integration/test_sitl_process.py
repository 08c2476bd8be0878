"""The ``sitl`` process over real zenoh: lockstep (unpaced and paced), robustness to bad commands,
SIGTERM, free-running cut-off, a plant fault (non-finite state) stopping loudly.

Each test starts a real ``python -m sitl`` on a free localhost port and talks to it with
:class:`autopilot.plant_link.PlantLinkClient` (a real zenoh peer). Everything is time-bounded and
the processes are killed by the ``processes`` fixture whatever happens.

No wall-clock thresholds (they break on a loaded CI machine): what happens is judged in simulated
time (frames, ``t_us``, the truth log) and counters, and the one wall-clock property, the paced
speed-up, only through a bound that late scheduling cannot break (see
:func:`_assert_paced_at_most`). Waits are on events, with generous bounds.
"""

from __future__ import annotations

import queue
import re
import struct
import time

import numpy as np
import pytest

from autopilot import plant_link as pl
from autopilot.configuration import load_config
from autopilot.samples import RotorCommand
from helpers.processes import wait_until
from sitl.server import PlantServer
from sitl.truth_log import TRUTH_COLUMNS, read_truth_log

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

PERIOD_US = 4000
OMEGA_HOVER = load_config("paper-nominal").vehicle.omega_hover_rad_s


def _client(endpoint: str, **kw) -> pl.PlantLinkClient:
    return pl.PlantLinkClient(connect=[endpoint], connect_timeout_s=15.0, subscribe_truth=True,
                              subscribe_clock=True, **kw).open()


def _next_new_frame(client, after: int, timeout: float = 2.0) -> pl.SensorMessage:
    """The next sensor message with frame > ``after`` (re-sends of older frames are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no sensor frame after {after} within {timeout} s")
        msg = client.sensors.get(timeout=left)
        if msg.frame.frame > after:
            return msg


def _fly_lockstep(client, first: pl.SensorMessage, n_frames: int, omega) -> list[pl.SensorMessage]:
    """Answer ``n_frames`` frames in lockstep starting from ``first``; returns all frames seen."""
    seen = [first]
    msg = first
    for _ in range(n_frames):
        client.send_command(msg, omega)
        while True:
            nxt = client.sensors.get(timeout=2.0)
            if nxt.frame.frame > msg.frame.frame:
                break
            if nxt.frame.frame == msg.frame.frame:   # a re-send: our answer was lost, answer again
                client.send_command(msg, omega)
        msg = nxt
        seen.append(msg)
    return seen


def _drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def _clock_where(client, predicate, timeout: float = 3.0) -> pl.ClockStatus:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            st = client.clock.get(timeout=max(0.01, deadline - time.monotonic())).status
        except queue.Empty:
            break
        if predicate(st):
            return st
    raise TimeoutError("no clock message satisfying the condition")


def test_lockstep_hover_exact_timestamps_altitude_hold_and_sigterm(processes, tmp_path):
    truth_csv = tmp_path / "truth.csv"
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "paper-nominal", "--truth-log", str(truth_csv))
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        assert (first.frame.frame, first.frame.t_us) == (0, 0)
        n = 750  # 3 s of simulated time
        seen = _fly_lockstep(client, first, n, [OMEGA_HOVER] * 4)
        frames = [m.frame.frame for m in seen]
        assert frames == list(range(n + 1)), "one new frame per answer, none skipped"
        assert [m.frame.t_us for m in seen] == [k * PERIOD_US for k in range(n + 1)]
        assert all(m.epoch == first.epoch for m in seen)

        last = wait_until(lambda: next((t for t in reversed(_drain(client.truth)) if t.frame == n), None)
                          or None, timeout=2.0, message="truth of the last frame")
        assert last.truth.t_us == n * PERIOD_US
        # Free flight from rest at Omega_h: the altitude holds (no noise or wind in truth).
        assert abs(last.truth.pos_m[2]) < 1e-3 and np.linalg.norm(last.truth.vel_m_s) < 1e-3
        assert last.truth.euler_rad[2] == pytest.approx(0.5)
        np.testing.assert_allclose(last.truth.omega_rad_s, OMEGA_HOVER, rtol=1e-9)

        _drain(client.clock)
        t0 = time.monotonic()
        sitl.send_signal()
        rc = sitl.wait(timeout=15.0)   # the event (a clean exit); docs promise ~1 s, not asserted on a busy CI
        print(f"SIGTERM to exit: {time.monotonic() - t0:.3f} s (wall)")
        stopping = _clock_where(client, lambda s: s.state == pl.PlantState.STOPPING, timeout=5.0)
    finally:
        client.close()
    assert rc == 0, sitl.output()
    assert stopping.frame == n, "the last CLOCK (state stopping) names the last frame published"
    err = sitl.stderr()
    # In order: the request, the plant stopping where it waited (nothing advanced meanwhile), the
    # truth log closed complete, the session closed.
    marks = [err.find(s) for s in ("stop requested (SIGTERM)", f"truth log {truth_csv}: {n + 1} rows",
                                   f"stopped at frame {n} ", "zenoh session closed")]
    assert -1 not in marks and marks == sorted(marks), (marks, err[-3000:])

    header, rows = read_truth_log(truth_csv)
    assert header == list(TRUTH_COLUMNS)
    assert len(rows) == n + 1, "one row per frame, frame 0 included"
    np.testing.assert_allclose([r[0] for r in rows], np.arange(n + 1) * PERIOD_US / 1e6, atol=1e-9)
    lastrow = dict(zip(header, rows[-1]))
    assert lastrow["t_s"] == n * PERIOD_US / 1e6
    assert [lastrow["x_m"], lastrow["y_m"], lastrow["z_m"]] == list(last.truth.pos_m)
    assert lastrow["omega1_rad_s"] == last.truth.omega_rad_s[0]
    assert lastrow["psi_rad"] == last.truth.euler_rad[2]


def test_lockstep_ignores_duplicate_stale_future_wrong_epoch_and_malformed(processes):
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "paper-nominal",
                                    "--set", "link.publish_truth=false")
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        seen = _fly_lockstep(client, first, 10, [OMEGA_HOVER] * 4)
        cur = seen[-1]                      # plant waits at frame 10
        k = cur.frame.frame
        assert k == 10

        def cmd(frame: int, plant_epoch: int = cur.epoch) -> bytes:
            return pl.encode_rotor_command(RotorCommand(frame, frame * PERIOD_US, np.full(4, OMEGA_HOVER)),
                                           instance=0, epoch=client.epoch, plant_epoch=plant_epoch)

        client.publish_raw(cmd(k - 1))                    # duplicate of the answer already applied
        client.publish_raw(cmd(k - 5))                    # stale / out of order
        client.publish_raw(cmd(k + 3))                    # future
        client.publish_raw(cmd(k, plant_epoch=cur.epoch ^ 0x5A5A5A5A))  # another plant session
        good = bytearray(cmd(k))
        bad_version = bytearray(good)
        bad_version[4] = pl.VERSION + 1
        client.publish_raw(bytes(bad_version))
        client.publish_raw(bytes(good[:-4]))              # wrong size
        bad_nan = bytearray(good)
        struct.pack_into("<d", bad_nan, 40, float("nan"))
        client.publish_raw(bytes(bad_nan))
        client.publish_raw(b"\x00" * 72)                  # wrong magic

        # HELLO (sent after them, on the same key: handled after all of them) makes the plant
        # re-publish frame k and its clock at once: that CLOCK counts every bad command handled and
        # shows the plant still at frame k, none accepted. No settle time: the proof is the event.
        _drain(client.clock)
        client.send_hello()
        st = _clock_where(client, lambda s: s.malformed >= 4, timeout=5.0)
        assert st.malformed == 4 and st.commands_ignored == 4
        assert st.frame == k and st.commands_accepted == 10 and st.mode == pl.Mode.LOCKSTEP
        again = client.sensors.get(timeout=5)
        # Nothing advanced: only (re-sends of) frame k arrived since the last proper answer.
        assert all((m.frame.frame, m.frame.t_us, m.epoch) == (k, k * PERIOD_US, cur.epoch)
                   for m in [again, *_drain(client.sensors)])

        # The plant kept going: the proper answer advances exactly one frame.
        client.send_command(cur, [OMEGA_HOVER] * 4)
        nxt = _next_new_frame(client, k)
        assert (nxt.frame.frame, nxt.frame.t_us) == (k + 1, (k + 1) * PERIOD_US)
    finally:
        client.close()
    assert sitl.running()
    err = sitl.stderr()
    assert err.count("dropped malformed command") == 4
    assert f"protocol version {pl.VERSION + 1}" in err and "ignored duplicate command" in err and "ignored stale command" in err
    assert sitl.stop(timeout=3.0) == 0


def test_lockstep_autopilot_restart_and_reset(processes):
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "paper-nominal",
                                    "--set", "link.publish_truth=false")
    a = _client(ep)
    try:
        first = a.sensors.get(timeout=15)
        cur = _fly_lockstep(a, first, 5, [OMEGA_HOVER] * 4)[-1]
    finally:
        a.close()                           # the autopilot "crashes" while the plant waits at frame 5
    b = _client(ep)                        # a restarted autopilot: new session, new epoch
    try:
        assert b.epoch != a.epoch
        m = b.sensors.get(timeout=3)      # the plant re-sends the unanswered frame to the newcomer
        assert (m.frame.frame, m.epoch) == (5, cur.epoch), "the plant did not reset for a new autopilot"
        m = _fly_lockstep(b, m, 3, [OMEGA_HOVER] * 4)[-1]
        assert m.frame.frame == 8
        b.send_reset()
        r = _next_new_frame(b, -1, timeout=3)
        while r.epoch == cur.epoch:        # skip anything still in flight from the old session
            r = _next_new_frame(b, -1, timeout=3)
        assert (r.frame.frame, r.frame.t_us) == (0, 0) and r.epoch != cur.epoch
        # A command for the old plant epoch is ignored; the new epoch advances.
        b.send_command(m, [OMEGA_HOVER] * 4)
        b.send_command(r, [OMEGA_HOVER] * 4)
        assert _next_new_frame(b, 0).frame.frame == 1
    finally:
        b.close()
    err = sitl.stderr()
    assert "autopilot restarted" in err and "plant reset on request" in err
    assert sitl.stop(timeout=3.0) == 0


def test_free_running_motors_cut_after_command_timeout(processes, tmp_path):
    """Free-running at x1: the last accepted command is held for ``link.command_timeout_s`` of
    simulated time, then the motors are cut. Judged in simulated time on the truth log (every
    frame): the last command (a little above hover) shows in the rotor speeds from the frame
    after the plant accepted it, the cut exactly ``command_timeout_s`` (rounded up to a frame)
    later, however long the command took to arrive (wall-clock delivery delay under load)."""
    timeout_s = 0.25
    last_omega = 1.02 * OMEGA_HOVER
    truth_csv = tmp_path / "truth.csv"
    sitl, ep = processes.start_sitl("--free-running", "--speedup", "1", "--scenario", "paper-nominal",
                                    "--set", f"link.command_timeout_s={timeout_s}", "--truth-log", str(truth_csv))
    client = _client(ep)
    try:
        # Command hover until the rotors run at hover speed, then a little longer.
        last_answered = None
        spun_up_at = None
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg = client.sensors.get(timeout=2)
            backlog = _drain(client.sensors)      # answer the newest frame, as an autopilot would
            msg = backlog[-1] if backlog else msg
            client.send_command(msg, [OMEGA_HOVER] * 4)
            last_answered = msg
            truths = _drain(client.truth)
            if spun_up_at is None and truths and min(truths[-1].truth.omega_rad_s) > 0.99 * OMEGA_HOVER:
                spun_up_at = msg.frame.t_us
            if spun_up_at is not None and msg.frame.t_us - spun_up_at >= 300_000:
                break
        assert spun_up_at is not None, "rotors never reached hover speed under command"
        # The last command: the newest frame, answered a little above hover.
        msg = client.sensors.get(timeout=2)
        backlog = _drain(client.sensors)
        last = backlog[-1] if backlog else msg
        assert last.frame.frame > last_answered.frame.frame
        client.send_command(last, [last_omega] * 4)
        t_last_us = last.frame.t_us
        # Commands stop. Wait for a further 0.7 s of simulated time of truth.
        history = []
        wait_until(lambda: (history.extend(_drain(client.truth)) or
                            (history and history[-1].truth.t_us > t_last_us + 700_000)),
                   timeout=10.0, message="0.7 s of truth after the last command")
    finally:
        client.close()
    err = sitl.stderr()
    assert sitl.stop(timeout=15.0) == 0, sitl.output()   # closes the truth log: every frame in it
    header, rows = read_truth_log(truth_csv)
    col = {c: i for i, c in enumerate(header)}
    om = [col[f"omega{i}_rad_s"] for i in (1, 2, 3, 4)]
    after = [(round(r[col["t_s"]] * 1e6) - t_last_us, min(r[i] for i in om), max(r[i] for i in om))
             for r in rows if round(r[col["t_s"]] * 1e6) > t_last_us]
    assert [dt for dt, _, _ in after] == [PERIOD_US * (i + 1) for i in range(len(after))], "one row per frame"
    assert after[-1][0] > 700_000
    # Accepted at plant time t_acc: the frame after it is the first spun above hover.
    i_acc = next(i for i, (_, lo, _) in enumerate(after) if lo > OMEGA_HOVER * (1 + 1e-6))
    # Cut at the first frame computed with t_us - t_acc >= command_timeout_s: the speeds fall.
    i_cut = next(i for i in range(i_acc + 1, len(after)) if after[i][2] < after[i - 1][1])
    rise_us, cut_us = after[i_acc][0], after[i_cut][0]
    timeout_frames_us = -(-round(timeout_s * 1e6) // PERIOD_US) * PERIOD_US
    print(f"last command took effect {rise_us} us (sim) after the frame it answered; cut {cut_us} us after")
    assert cut_us - rise_us == timeout_frames_us, (
        f"the last command (taking effect {rise_us} us after the frame it answered) held "
        f"{cut_us - rise_us} us, not {timeout_frames_us}\n{err[-2000:]}")
    held = after[i_acc:i_cut]
    assert all(lo > OMEGA_HOVER and hi < last_omega for _, lo, hi in held), "the last command held until the cut"
    assert all(b[1] >= a[1] for a, b in zip(held, held[1:])), "spinning up towards the last command"
    assert cut_us >= round(timeout_s * 1e6), "never cut before the timeout after the last answer"
    half = next(dt for dt, _, hi in after if hi < 0.5 * OMEGA_HOVER)
    assert half - cut_us <= 20_000, "the 20 ms motor lag: below half speed within ~14 ms"
    assert after[-1][2] < 1.0, "rotors stopped"
    assert "motors cut" in err
    assert "mode free-running x1" in err


def _answer_for(client, first: pl.SensorMessage, wall_s: float, omega, delay_s: float = 0.0):
    """Answer every new frame (after ``delay_s``) for ``wall_s`` of wall clock, lockstep.

    Returns [(frame, t_us, monotonic receive time)] of every new frame seen, ``first`` included.
    """
    seen = [(first.frame.frame, first.frame.t_us, time.monotonic())]
    msg = first
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        if delay_s:
            time.sleep(delay_s)
        client.send_command(msg, omega)
        while True:
            nxt = client.sensors.get(timeout=2.0)
            if nxt.frame.frame > msg.frame.frame:
                break
            if nxt.frame.frame == msg.frame.frame:   # a re-send: our answer was lost, answer again
                client.send_command(msg, omega)
        msg = nxt
        seen.append((msg.frame.frame, msg.frame.t_us, time.monotonic()))
    return seen


def _assert_paced_at_most(seen, speedup: float) -> float:
    """Check "simulated time runs at most ``speedup`` x wall clock" over every pair of frames
    of ``seen`` ([(frame, t_us, receive time)] from :func:`_answer_for`), in a form that late
    scheduling (of the plant, the client or the link) cannot break; returns the achieved ratio
    over the whole run (for information).

    The plant publishes frame f (at its wall time P_f) no earlier than its due time
    A + t_f / speedup, and at most ``PlantServer.PACED_MAX_LAG_S`` after it (a larger lag
    re-anchors A, which only ever moves later). In lockstep frame j+1 is computed only after our
    answer to frame j, which we send after recording the receive time r_j: so r_j < P_{j+1},
    and P_k <= r_k. Hence for all j < k, whatever the delays:
    ``t_k - t_{j+1} <= speedup * (r_k - r_j + PACED_MAX_LAG_S)``. (Over the ~2.5 s window the
    test used before this is stricter than its ``sim / wall <= 1.1 x speedup``.)
    """
    lag_s = PlantServer.PACED_MAX_LAG_S
    t_s = np.array([t for _, t, _ in seen], dtype=float) / 1e6
    r_s = np.array([r for _, _, r in seen], dtype=float) - seen[0][2]
    a = t_s - speedup * r_s                          # a_k, k >= 1
    b = t_s[1:] - speedup * r_s[:-1]                 # b_j = t_{j+1} - N r_j, j < last
    a_max_after = np.maximum.accumulate(a[::-1])[::-1][1:]   # max over k > j of a_k
    excess = a_max_after - b                         # max_k (t_k - t_{j+1} - N (r_k - r_j))
    worst = int(np.argmax(excess))
    assert excess[worst] <= speedup * lag_s + 1e-6, (
        f"frames {seen[worst][0]}+1..: {excess[worst]:.3f} s of simulated time ahead of x{speedup:g} pacing "
        f"(allowed {speedup * lag_s:.3f} s, the lag bound)")
    return (t_s[-1] - t_s[0]) / (r_s[-1] - r_s[0])


def test_lockstep_speedup_5_paced_no_frame_skipped(processes):
    """``--speedup 5`` is lockstep paced: simulated time advances at most 5x wall clock (checked
    with the plant's lag bound in a form load cannot break), one frame per answer, none skipped."""
    sitl, ep = processes.start_sitl("--speedup", "5", "--scenario", "paper-nominal",
                                    "--set", "link.publish_truth=false")
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        assert (first.frame.frame, first.frame.t_us) == (0, 0)
        seen = _answer_for(client, first, 3.0, [OMEGA_HOVER] * 4)
        frames = [f for f, _, _ in seen]
        assert frames == list(range(len(seen))), "one new frame per answer, none skipped"
        assert all(t == f * PERIOD_US for f, t, _ in seen)
        assert len(seen) > 10
        achieved = _assert_paced_at_most(seen, 5.0)
        print(f"achieved x{achieved:.2f} over {len(seen)} frames at --speedup 5")
        st = _clock_where(client, lambda s: s.achieved_speedup > 0 and s.state == pl.PlantState.RUNNING)
        assert st.mode == pl.Mode.LOCKSTEP and st.requested_speedup == 5.0 and st.speedup == 5.0
        # The plant's own figure, over intervals >= CLOCK_INTERVAL_S of its wall clock: the same lag
        # bound allows a catch-up of PACED_MAX_LAG_S (plus two frames) within one interval.
        bound = 5.0 * (1 + (PlantServer.PACED_MAX_LAG_S + 2 * PERIOD_US / 1e6 / 5.0) / PlantServer.CLOCK_INTERVAL_S)
        assert 0 < st.achieved_speedup <= bound, (st.achieved_speedup, bound)
    finally:
        client.close()
    assert "mode lockstep paced x5" in sitl.stderr()
    assert sitl.stop(timeout=3.0) == 0


def test_lockstep_slow_peer_at_speedup_10_no_skip_no_cut_achieved_below_requested(processes):
    """A peer that needs 20 ms per answer at ``--speedup 10``: the run is just slower (no frame
    skipped, no motor cut), and CLOCK reports the achieved factor below the requested one."""
    sitl, ep = processes.start_sitl("--speedup", "10", "--scenario", "paper-nominal")
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        seen = _answer_for(client, first, 2.5, [OMEGA_HOVER] * 4, delay_s=0.020)
        frames = [f for f, _, _ in seen]
        assert frames == list(range(len(seen))), "one new frame per answer, none skipped"
        assert len(seen) > 20
        st = _clock_where(client, lambda s: s.achieved_speedup > 0 and s.state == pl.PlantState.RUNNING)
        assert st.mode == pl.Mode.LOCKSTEP and st.requested_speedup == 10.0
        assert st.achieved_speedup < st.requested_speedup, st
        assert st.achieved_speedup < 0.5  # 4 ms of simulated time per >= 20 ms of wall clock
        assert st.motor_cuts == 0
        truths = [t for t in _drain(client.truth) if t.frame > 0]
        assert truths and min(min(t.truth.omega_rad_s) for t in truths) > 0.99 * OMEGA_HOVER, "no motor cut"
    finally:
        client.close()
    err = sitl.stderr()
    assert "motors cut" not in err
    assert sitl.stop(timeout=3.0) == 0


def test_cli_speedup_semantics():
    """sitl and sim-vehicle map --speedup/--lockstep/--free-running as docs/plant-link.md says."""
    from sitl.__main__ import build_parser, resolve_mode
    from sitl.sim_vehicle import build_commands
    from sitl.sim_vehicle import build_parser as sv_parser

    def mode(*argv):
        return resolve_mode(build_parser().parse_args(list(argv)))

    assert mode() == (True, 1.0)                       # default: lockstep at 1x
    assert mode("--speedup", "5") == (True, 5.0)       # lockstep paced
    assert mode("--speedup", "max") == (True, 0.0)     # lockstep unpaced
    assert mode("--lockstep") == (True, 0.0)           # alias: unpaced, as before
    assert mode("--lockstep", "--speedup", "3") == (True, 3.0)
    assert mode("--free-running") == (False, 1.0)
    assert mode("--free-running", "--speedup", "2") == (False, 2.0)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--lockstep", "--free-running"])
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--speedup", "0"])

    def sitl_argv(*argv):
        return build_commands(sv_parser().parse_args(list(argv)))[0]

    assert sitl_argv()[-2:] == ["--speedup", "1.0"] and "--free-running" not in sitl_argv()
    assert sitl_argv("--speedup", "max")[-2:] == ["--speedup", "max"]
    a = sitl_argv("--free-running", "--speedup", "4")
    assert "--free-running" in a and a[-2:] == ["--speedup", "4.0"]


def test_bad_configuration_exits_2_naming_the_key(processes):
    p = processes.start("sitl-badcfg", ["-m", "sitl", "--set", "link.command_timeout_s=-1"])
    assert p.wait(timeout=30) == 2
    assert "link.command_timeout_s" in p.stderr() and "--set" in p.stderr()
    p = processes.start("sitl-badkey", ["-m", "sitl", "--set", "link.bogus=1"])
    assert p.wait(timeout=30) == 2
    assert "unknown key 'link.bogus'" in p.stderr()


def test_plant_crash_and_restart_is_seen_as_a_new_epoch(processes, free_port):
    sitl, ep = processes.start_sitl("--lockstep", "--scenario", "paper-nominal", "--set", "link.publish_truth=false",
                                    port=free_port)
    client = _client(ep)
    try:
        first = client.sensors.get(timeout=15)
        old = _fly_lockstep(client, first, 5, [OMEGA_HOVER] * 4)[-1]
        sitl.kill()                          # crash: no clean shutdown
        processes.start_sitl("--lockstep", "--scenario", "paper-nominal", "--set", "link.publish_truth=false",
                             port=free_port, name="sitl-restarted")
        msg = client.sensors.get(timeout=15)  # the zenoh peer reconnects by itself
        while msg.epoch == old.epoch:
            msg = client.sensors.get(timeout=15)
        assert (msg.frame.frame, msg.frame.t_us) == (0, 0)
        assert client.plant_restarts == 1
        client.send_command(old, [OMEGA_HOVER] * 4)   # an answer for the dead session: ignored
        client.send_command(msg, [OMEGA_HOVER] * 4)
        assert _next_new_frame(client, 0).frame.frame == 1
    finally:
        client.close()


DIVERGING = ("--scenario", "paper-nominal", "--set", "scenario.wind.mean_m_s=[100,0,0]",
             "--set", "scenario.wind.drag.quadratic_n_s2_m2=[100,100,100]")


@pytest.mark.parametrize("mode", [("--lockstep",), ("--speedup", "1")], ids=["unpaced", "paced-x1"])
def test_non_finite_plant_state_stops_sitl_loudly_instead_of_stalling(processes, mode):
    """A plant whose state goes non-finite (a 100 m/s wind on a quadratic drag of
    100 N s^2/m^2 overflows the integration within a few frames). It used to stall silently
    whenever the frame was published from the zenoh callback (always when unpaced): the bad
    frame became current, its encoding raised inside the callback, the last good frame was
    re-sent for ever and every answer to it was ignored as a duplicate. Now sitl logs the cause,
    publishes a last CLOCK with state stopping, re-sends nothing and exits with 1."""
    sitl, ep = processes.start_sitl(*mode, *DIVERGING)
    client = _client(ep)
    try:
        msg = client.sensors.get(timeout=15)
        frames = [msg.frame.frame]
        for _ in range(100):                  # answer every frame (and re-send) until sitl stops
            if not sitl.running():
                break
            client.send_command(msg, [OMEGA_HOVER] * 4)
            try:
                msg = client.sensors.get(timeout=0.5)
            except queue.Empty:
                continue                      # nothing new: answer again (or sitl has stopped)
            frames.append(msg.frame.frame)
        assert not sitl.running(), f"sitl stalled, frames seen {frames[:20]}...\n{sitl.stderr()[-2000:]}"
        rc = sitl.wait(timeout=5.0)
        stopping = _clock_where(client, lambda s: s.state == pl.PlantState.STOPPING, timeout=2.0)
        late = _drain(client.sensors)
    finally:
        client.close()
    err = sitl.stderr()
    assert rc == 1, sitl.output()
    m = re.search(r"plant fault at frame (\d+) \(t=[\d.]+ s\): .*non-finite value \S+ in (imu|truth)", err)
    assert m, err[-3000:]
    bad = int(m.group(1))
    assert max(frames) == bad - 1 and stopping.frame == bad - 1, (frames, stopping)
    assert client.malformed == 0, "nothing non-finite was published"
    assert all(x.frame.frame == bad - 1 for x in late)
    after = err[m.start():]
    assert "re-publishing" not in after and "ignored duplicate" not in err, err[-3000:]


def test_non_finite_plant_state_free_running_exits_1_naming_the_field(processes):
    """Free-running: the same fault in the main loop; logged with its cause, exit code 1."""
    sitl, _ep = processes.start_sitl("--free-running", *DIVERGING)
    rc = sitl.wait(timeout=30.0)
    err = sitl.stderr()
    assert rc == 1, sitl.output()
    assert re.search(r"plant fault at frame \d+ \(t=[\d.]+ s\): .*non-finite value \S+ in (imu|truth)", err), err
    assert "zenoh session closed" in err
