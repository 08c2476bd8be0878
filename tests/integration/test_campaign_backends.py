"""A campaign gives the same results on 1 local worker, 2 local workers and a Dask distributed
cluster (a scheduler and two workers started as separate processes on loopback: the shape of a
multi-host run), and every row is reproduced by its own command."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys

import pytest

from helpers.processes import REPO_ROOT, free_tcp_port, port_open, wait_until
from sitl import campaign as camp
from sitl.process_group import pid_alive

pytest.importorskip("distributed")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

#: Columns that must be identical whatever ran the campaign (timing columns differ by nature).
DETERMINISTIC = ("plant_seed", "mass", "thrust_coeff", "wind_speed_m_s", "gust_start_s", "rms_error_m",
                 "max_error_m", "final_error_m", "constraint_violations", "solver_fallbacks", "min_z_m",
                 "max_tilt_rad", "outcome", "reason", "command")
ARGS = ["quick", "--set", "campaign.draws=3", "--set", "campaign.duration_s=7.0", "--no-progress"]


def _table(out) -> dict:
    rows = camp.read_results(out / "results.csv")
    return {(r["draw"], r["arm"]): tuple(r[k] for k in DETERMINISTIC) for r in rows}


def test_local_and_dask_results_are_identical(processes, tmp_path) -> None:
    one, two, dask_out = tmp_path / "one", tmp_path / "two", tmp_path / "dask"
    assert camp.main([*ARGS, "--workers", "1", "--out", str(one)]) == 0
    assert camp.main([*ARGS, "--workers", "2", "--out", str(two)]) == 0

    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    processes.start("dask-scheduler", ["-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                       "--port", str(port), "--no-dashboard"])
    wait_until(lambda: port_open(port), 60, interval=0.2, message="the Dask scheduler")
    for i in range(2):
        processes.start(f"dask-worker-{i}", ["-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                              "--nthreads", "1", "--no-dashboard", "--name", f"w{i}",
                                              "--memory-limit", "0"],
                        env={"OPENBLAS_NUM_THREADS": "1"})
    from distributed import Client

    with Client(address, timeout="60s") as client:
        client.wait_for_workers(2, timeout=120)
        workers = client.scheduler_info()["workers"]
        assert len(workers) == 2
    assert camp.main([*ARGS, "--scheduler", address, "--out", str(dask_out)]) == 0

    t1, t2, td = _table(one), _table(two), _table(dask_out)
    assert len(t1) == 6 and all(v[DETERMINISTIC.index("outcome")] == "ok" for v in t1.values())
    assert t1 == t2 == td

    # a row's command flies that run alone with the same figures
    row = next(r for r in camp.read_results(one / "results.csv") if r["draw"] == 2 and r["arm"] == "paper")
    argv = shlex.split(row["command"])
    assert argv[:3] == ["python", "-m", "sitl.evaluate"]
    res = subprocess.run([sys.executable, *argv[1:]], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
                         check=True)
    alone = json.loads(res.stdout)
    assert alone["rms_error_m"] == row["rms_error_m"] and alone["max_error_m"] == row["max_error_m"]


def test_a_terminated_campaign_keeps_its_rows_leaves_no_worker_and_resumes(tmp_path) -> None:
    out = tmp_path / "camp"
    args = [sys.executable, "-m", "sitl.campaign", "quick", "--set", "campaign.draws=6", "--set",
            "campaign.duration_s=7.0", "--workers", "2", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(args, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(lambda: len(camp.read_results(out / "results.csv")) >= 2, 300, interval=0.2,
                   message="the first finished runs")
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert children, "no worker processes"
        proc.terminate()
        assert proc.wait(60) == 130, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = camp.read_results(out / "results.csv")
    assert 2 <= len(kept) < 12
    for pid in children:  # every worker gone
        wait_until(lambda pid=int(pid): not pid_alive(pid), 30, interval=0.2,  # a zombie counts as gone
                   message=f"worker {pid} to exit")
    assert camp.main(["quick", "--set", "campaign.draws=6", "--set", "campaign.duration_s=7.0", "--workers", "2",
                      "--no-progress", "--out", str(out)]) == 0
    rows = camp.read_results(out / "results.csv")
    assert sorted((r["draw"], r["arm"]) for r in rows) == sorted((k, a) for k in range(6) for a in ("ours", "paper"))
    by = {(r["draw"], r["arm"]): r["wall_s"] for r in rows}
    assert all(by[(r["draw"], r["arm"])] == r["wall_s"] for r in kept)  # kept rows not flown again
