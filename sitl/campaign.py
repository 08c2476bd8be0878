"""``sitl-campaign`` / ``python -m sitl.campaign``: Monte Carlo campaigns of the in-process closed loop.

    sitl-campaign envelope                       # config/campaigns/envelope.toml, all cores
    sitl-campaign quick --workers 2 --out out/quick
    sitl-campaign envelope --scheduler tcp://10.0.0.5:8786   # an existing Dask cluster
    sitl-campaign envelope --set campaign.draws=50 --set campaign.seed=7
    sitl-campaign envelope --report-only --out out/envelope  # figures from the results so far

Every draw (``sitl.campaign_config``) is flown by every arm of the campaign, each run the
in-process closed loop of ``sitl.evaluate`` (no zenoh, no MAVLink). Runs go to a local process
pool (``--workers N``, default: all cores) or to a Dask distributed cluster (``--scheduler``; the
``campaign`` extra installs dask). Results are appended run by run to ``results.csv`` in the
output directory, so an interrupted campaign resumes where it stopped (a rerun skips the runs
already there); each row carries the command that reproduces the run alone. A run that raises,
goes non-finite, tumbles or falls below the floor is recorded as failed with its reason and never
stops the campaign. At the end (and with ``--report-only``): ``summary.json``, PNG figures and
``report.html`` (``sitl.campaign_report``).

``--through-stack K`` also flies K of the draws through the full two-process stack and MAVLink
(``sitl.campaign_stack``), vehicles side by side.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable, Iterable, Iterator  # noqa: E402

from autopilot.configuration import DEFAULT_CONFIG_DIR, ConfigError, load_config  # noqa: E402
from sitl.campaign_config import (  # noqa: E402
    Arm,
    Campaign,
    Draw,
    load_campaign,
    make_draw,
    reproduce_command,
    run_overrides,
)

#: The figures of a run copied from ``sitl.evaluate``'s result into the row.
RESULT_FIELDS = ("rms_error_m", "max_error_m", "final_error_m", "constraint_violations", "input_violations",
                 "attitude_violations", "solver_fallbacks", "inner_fallbacks", "outer_fallbacks",
                 "mixer_saturations", "min_z_m", "max_tilt_rad", "real_time_factor", "cpu_real_time_factor")


@dataclass(frozen=True)
class RunTask:
    """One run (draw x arm), self-contained so a worker process or a Dask worker can fly it."""

    draw: int
    arm: str
    scenario: str
    estimator: str
    duration_s: float
    plant_seed: int
    overrides: tuple[str, ...]
    config_dir: str
    floor_z_m: float
    tumble_tilt_deg: float
    values: tuple[tuple[str, float], ...]
    command: str


def fly(task: RunTask) -> dict:
    """Fly one run; never raises: a failure is a row with ``outcome`` "failed" and its reason."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    row: dict[str, Any] = {"draw": task.draw, "arm": task.arm, "plant_seed": task.plant_seed, **dict(task.values)}
    t0 = time.perf_counter()
    reason = ""
    try:
        from sitl import evaluate

        cfg = load_config(task.scenario, list(task.overrides), task.config_dir)
        res = evaluate.run(cfg, task.estimator, task.duration_s, task.plant_seed, timing_clock="cpu")
        for k in RESULT_FIELDS:
            row[k] = getattr(res, k)
        if not res.finite:
            reason = "non-finite state"
        elif res.max_tilt_rad > math.radians(task.tumble_tilt_deg):
            reason = f"tumbled (tilt {math.degrees(res.max_tilt_rad):.0f} deg)"
        elif res.min_z_m < task.floor_z_m:
            reason = f"hit the ground (z {res.min_z_m:.2f} m)"
        elif not math.isfinite(res.rms_error_m):
            reason = "no error figure (non-finite, or the run ends before the error window)"
    except Exception as exc:  # a run may fail in any way; the campaign goes on
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        reason = f"raised {type(exc).__name__}: {exc}{where}".replace("\n", " ")[:300]
    row["outcome"] = "failed" if reason else "ok"
    row["reason"] = reason
    row["wall_s"] = time.perf_counter() - t0
    row["command"] = task.command
    return row


def tasks_for(campaign: Campaign, draws: Iterable[int] | None = None) -> Iterator[RunTask]:
    """Every run of the campaign (draw-major, arms in file order)."""
    cfg = campaign.config
    base = load_config(cfg.scenario, list(campaign.base_overrides), campaign.config_dir)
    for k in (range(cfg.draws) if draws is None else draws):
        d: Draw = make_draw(campaign, k, base)
        for arm in campaign.arms:
            yield task_for(campaign, d, arm)


def task_for(campaign: Campaign, d: Draw, arm: Arm) -> RunTask:
    cfg = campaign.config
    return RunTask(d.index, arm.name, cfg.scenario, cfg.estimator, cfg.duration_s, d.plant_seed,
                   tuple(run_overrides(campaign, d, arm)), str(campaign.config_dir), cfg.floor_z_m,
                   cfg.tumble_tilt_deg, tuple(d.values.items()), reproduce_command(campaign, d, arm))


# ---- results file ----------------------------------------------------------------------------


def columns_for(campaign: Campaign) -> list[str]:
    """The results table's columns: identity, draw values, figures, outcome, wall time, command."""
    cfg = load_config(campaign.config.scenario, list(campaign.base_overrides), campaign.config_dir)
    values = list(make_draw(campaign, 0, cfg).values)
    return ["draw", "arm", "plant_seed", *values, *RESULT_FIELDS, "outcome", "reason", "wall_s", "command"]


def read_results(path: Path) -> list[dict]:
    """Rows of a results file (numbers as floats, draw as int); a torn last line is ignored."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            if r.get("command") is None or r.get("outcome") not in ("ok", "failed"):
                continue  # a line cut short by an interrupt
            out: dict[str, Any] = {}
            for k, v in r.items():
                if k in ("arm", "outcome", "reason", "command"):
                    out[k] = v
                elif k in ("draw", "plant_seed"):
                    out[k] = int(v)
                else:
                    out[k] = float(v) if v not in ("", None) else math.nan
            rows.append(out)
    return rows


class ResultsWriter:
    """Appends rows to ``results.csv`` as they come (flushed: an interrupt loses no finished run)."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with open(path, newline="") as fh:
                header = next(csv.reader(fh), [])
            if header != columns:
                raise ConfigError(f"{path}: results of a different campaign layout (columns differ); "
                                  "use another --out or delete the file")
            _drop_torn_tail(path)
        self._fh = open(path, "a", newline="")
        self._w = csv.DictWriter(self._fh, fieldnames=columns, extrasaction="ignore")
        if new:
            self._w.writeheader()
            self._fh.flush()

    def write(self, row: dict) -> None:
        self._w.writerow({k: _fmt(v) for k, v in row.items()})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _drop_torn_tail(path: Path) -> None:
    """Cut a last line without its newline (an interrupt in the middle of a write)."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)
    return v


# ---- backends ----------------------------------------------------------------------------------


def _worker_init() -> None:
    """A pool worker: ignores SIGINT (a terminal's Ctrl-C reaches the campaign process, which
    stops the pool) and gets SIGTERM when the campaign process dies (Linux PR_SET_PDEATHSIG), so
    no worker outlives an interrupted or killed campaign."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:  # the parent died before the death signal was armed
        os._exit(1)


def run_local(tasks: list[RunTask], workers: int, on_row: Callable[[dict], None]) -> None:
    """Fly ``tasks`` on a local process pool of ``workers`` (1: in this process)."""
    if workers <= 1:
        for t in tasks:
            on_row(fly(t))
        return
    # spawn: workers start clean (no inherited threads or locks); each loads the kernels once
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_worker_init) as pool:
        pending = set()
        it = iter(tasks)
        for t in it:  # keep the pool a little ahead, not the whole campaign queued
            pending.add(pool.submit(fly, t))
            if len(pending) >= 2 * workers:
                break
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    on_row(f.result())
                    nxt = next(it, None)
                    if nxt is not None:
                        pending.add(pool.submit(fly, nxt))
        except KeyboardInterrupt:
            # Stop now: queued runs are dropped, the runs in flight are abandoned (they are not
            # in results.csv, so a rerun flies them again) and the workers are ended.
            for f in pending:
                f.cancel()
            procs = list(getattr(pool, "_processes", {}).values())  # the pool has no public kill
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.terminate()
            raise


def run_dask(tasks: list[RunTask], scheduler: str, on_row: Callable[[dict], None]) -> None:
    """Fly ``tasks`` on the Dask distributed cluster at ``scheduler`` (``tcp://host:port``)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SystemExit("--scheduler needs dask.distributed: pip install -e '.[campaign]'") from None
    with Client(scheduler, timeout="30s") as client:
        futures = client.map(fly, tasks, pure=False)
        for fut in as_completed(futures):
            on_row(fut.result())


# ---- the command ----------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sitl-campaign", description=__doc__.split("\n\n")[0])
    p.add_argument("campaign", help="campaign name in config/campaigns/ (envelope, quick) or a .toml path")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG_DIR, help="configuration directory")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="campaign.KEY=VALUE",
                   help="override a campaign key (repeatable), e.g. campaign.draws=20")
    p.add_argument("--out", type=Path, default=None, help="output directory (default output/campaign-<name>)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run on this Dask cluster instead")
    p.add_argument("--draws", default=None, metavar="A:B|K,L,..",
                   help="only draws A..B-1, or the listed draws (ranges and indices, comma-separated; default all)")
    p.add_argument("--through-stack", type=int, default=0, metavar="K",
                   help="also fly K draws through the two-process stack and MAVLink")
    p.add_argument("--report-only", action="store_true", help="only (re)write the report from results.csv")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (logs one line per run)")
    args = p.parse_args(argv)
    try:
        campaign = load_campaign(args.campaign, args.overrides, args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = (args.out or Path("output") / f"campaign-{campaign.name}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.csv"
    if not args.report_only:
        try:
            draws = parse_draws(args.draws, campaign.config.draws) if args.draws else None
        except ValueError as exc:
            print(f"sitl-campaign: --draws {args.draws!r}: {exc}", file=sys.stderr)
            return 2
        code = _run(campaign, results_path, draws, args)
        if code:
            return code
        if args.through_stack > 0:
            from sitl.campaign_stack import fly_through_stack

            fly_through_stack(campaign, read_results(results_path), args.through_stack, out)
    from sitl.campaign_report import write_report

    summary = write_report(campaign, read_results(results_path), out)
    print(f"campaign {campaign.name}: {summary['runs']} runs, {summary['failed']} failed; "
          f"results {results_path}, summary {out / 'summary.json'}, report {out / 'report.html'}")
    for arm, s in summary["arms"].items():
        print(f"  {arm}: {s['ok']}/{s['runs']} ok, RMS p50 {100 * s['rms_m']['p50']:.2f} cm "
              f"p95 {100 * s['rms_m']['p95']:.2f} cm, max error p95 {100 * s['max_m']['p95']:.2f} cm, "
              f"violations {s['constraint_violations']}")
    if summary.get("paired"):
        pr = summary["paired"]
        print(f"  paired RMS ratio {pr['arms'][1]}/{pr['arms'][0]}: median {pr['median']:.1f}x "
              f"(p5 {pr['p5']:.1f}x) over {pr['n']} draws")
    return 0


def parse_draws(text: str, n_draws: int) -> list[int]:
    """``--draws``: "A:B" (A..B-1; A and B may be left out), "K" or a comma-separated mix of
    both, e.g. "16,18,50:60". Every index must lie in 0..n_draws-1; duplicates are dropped."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:
            a, _, b = part.partition(":")
            out.extend(range(int(a or 0), int(b or n_draws)))
        else:
            out.append(int(part))
    bad = [k for k in out if not 0 <= k < n_draws]
    if bad or not out:
        raise ValueError(f"draws must lie in 0..{n_draws - 1}, got {bad or 'none'}")
    return list(dict.fromkeys(out))


def _run(campaign: Campaign, results_path: Path, draws: list[int] | None, args: argparse.Namespace) -> int:
    columns = columns_for(campaign)
    try:
        writer = ResultsWriter(results_path, columns)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    done = {(r["draw"], r["arm"]) for r in read_results(results_path)}
    todo = [t for t in tasks_for(campaign, draws) if (t.draw, t.arm) not in done]
    total = len(todo) + sum(1 for k in (draws or range(campaign.config.draws))
                            for a in campaign.arms if (k, a.name) in done)
    failures = 0
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=total - len(todo), unit="run", desc=f"campaign {campaign.name}",
                   dynamic_ncols=True)

    def on_row(row: dict) -> None:
        nonlocal failures
        writer.write(row)
        if row["outcome"] != "ok":
            failures += 1
        if bar is not None:
            bar.set_postfix(failed=failures, refresh=False)
            bar.update(1)
        else:
            rms = row.get("rms_error_m", math.nan)
            print(f"draw {row['draw']} {row['arm']}: {row['outcome']} RMS {100 * rms:.2f} cm "
                  f"{row['reason']}", flush=True)

    def _terminate(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM stops the campaign like Ctrl-C: finished runs are kept

    previous = signal.signal(signal.SIGTERM, _terminate)
    t0 = time.monotonic()
    try:
        if args.scheduler:
            run_dask(todo, args.scheduler, on_row)
        else:
            run_local(todo, max(1, args.workers), on_row)
    except KeyboardInterrupt:
        print(f"\ninterrupted: {results_path} keeps the finished runs; run the same command to resume",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        writer.close()
        if bar is not None:
            bar.close()
    el = time.monotonic() - t0
    if todo:
        print(f"{len(todo)} runs in {el:.0f} s ({3600 * len(todo) / max(el, 1e-9):.0f} runs/h), "
              f"{failures} failed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
