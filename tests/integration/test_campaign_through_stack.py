"""``sitl-campaign --through-stack 2``: two draws flown side by side through the whole stack
(sim-vehicle + gcs-helix over MAVLink), each its own instance, reported next to the in-process
figure of the same draw; no process left behind."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest

from sitl import campaign as camp

pytestmark = [pytest.mark.integration, pytest.mark.timeout(1500)]


def _our_processes(out_dir: Path) -> str:
    """This test's sim-vehicles and gcs-helixes still running (their command lines name ``out_dir``;
    other test runs on the same machine have their own)."""
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    return "\n".join(line for line in out.splitlines()
                     if ("sitl.sim_vehicle" in line or "gcs_tools.helix" in line) and str(out_dir) in line)


def test_two_draws_through_the_stack_side_by_side(tmp_path) -> None:
    out = tmp_path / "camp"
    assert camp.main(["quick", "--set", "campaign.draws=2", "--set", "campaign.duration_s=7.0", "--through-stack", "2",
                      "--out", str(out), "--no-progress"]) == 0
    with open(out / "through_stack.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["draw"] for r in rows] == ["0", "1"]
    for r in rows:
        assert r["outcome"] == "ok", r
        assert r["gcs_helix_exit_code"] == "0" and r["sim_vehicle_exit_code"] == "0"
        assert 0 < float(r["rms_m"]) < 0.05  # the helix, tracked (cm level) under the draw's weather
        assert float(r["in_process_rms_m"]) > 0
        assert f"--instance {r['draw']}" in r["sim_vehicle_command"]
    # each vehicle had its own system id and zenoh keys
    for i in range(2):
        logs = (out / "through_stack" / f"draw-{i}" / "stack" / "autopilot.log").read_text()
        assert f"(system id {1 + i})" in logs
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["through_stack"]) == 2 and summary["arms"]["ours"]["ok"] == 2
    assert "Through the stack" in (out / "report.html").read_text()
    assert _our_processes(out) == ""
