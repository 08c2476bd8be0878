"""``python -m benchmarks.robustness``: where the cascade's margin goes across the +-40 % envelope.

    python -m benchmarks.robustness [--out docs/robustness.png] [--duration 30] [--json]
    python -m benchmarks.robustness --compare BEFORE/results.csv AFTER/results.csv --name envelope \
        --out docs/envelope-before-after.png

In-process closed loop (``sitl.evaluate``, EKF, plant seed 0), three controllers on the same
plants:

- ``paper``: the paper's controller exactly (``controller.disturbance_compensation=false``);
- ``d only``: disturbance compensation with the additive estimate alone, the design before the
  thrust gain (``estimator.thrust_gain_estimation=false``): d lumps the thrust error;
- ``d + gain``: the disturbance against the estimated thrust gain (the default).

Figures (one PNG, four panels):

1. helix RMS against the thrust gain b/m of the plant over Table 1's (realised by the mass
   scale alone, 0.43..2.33: the range of b/m over the envelope);
2. helix RMS against the torque gain b/I (all three inertia scales at 1/x), at thrust gain 1 and
   at the envelope's worst thrust gain 2.33;
3. a 1 m step of the hover position in x at thrust gain 2.33: the x response and the pitch;
4. the pitch over the helix of envelope draw 18 (b/m 1.70, 59.5 cm RMS before the gain), d only
   against d + gain: the ~1 Hz oscillation the additive estimate sets off.

The run prints one line per sweep point (and ``--json`` the figures). A benchmark, not a test:
it asserts nothing; the figures go to docs/paper.md.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from autopilot.configuration import Config, load_config  # noqa: E402
from autopilot.estimation import ErrorStateEkf  # noqa: E402
from autopilot.flight_core import FlightCore  # noqa: E402
from autopilot.navigation.reference import HelixReference, HoverReference, ReferenceSource  # noqa: E402
from sitl import evaluate  # noqa: E402
from sitl.plant import Plant  # noqa: E402

ARMS = {
    "paper": ["controller.disturbance_compensation=false"],
    "d only": ["estimator.thrust_gain_estimation=false"],
    "d + gain": [],
}
COLORS = {"paper": "tab:gray", "d only": "tab:red", "d + gain": "tab:blue"}
GAINS = (0.43, 0.6, 0.8, 1.0, 1.25, 1.5, 1.75, 2.0, 2.33)
RMS_CAP_M = 1.0  # a lost run (tumbled, non-finite) is drawn at this RMS


def _scale(thrust_gain: float = 1.0, torque_gain: float = 1.0) -> list[str]:
    """Overrides for a plant with the thrust gain b/m (mass scale 1/gain) and the torque gain
    b/I (inertia scales 1/gain)."""
    ki = 1.0 / torque_gain
    return ["scenario.uncertainty.mode=\"scale\"", f"scenario.uncertainty.scale.mass={1.0 / thrust_gain!r}",
            f"scenario.uncertainty.scale.ixx={ki!r}", f"scenario.uncertainty.scale.iyy={ki!r}",
            f"scenario.uncertainty.scale.izz={ki!r}"]


def _rms_cm(cfg: Config, duration_s: float) -> float:
    r = evaluate.run(cfg, "ekf", duration_s, seed=0)
    lost = not r.finite or r.max_tilt_rad > math.radians(90.0) or not math.isfinite(r.rms_error_m)
    return 100.0 * (RMS_CAP_M if lost else min(r.rms_error_m, RMS_CAP_M))


def trace(cfg: Config, reference: ReferenceSource, duration_s: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Fly ``reference`` on the EKF; time (s), true position (m), Euler angles (rad) and the
    estimated thrust gain, every frame."""
    plant = Plant(cfg, seed=seed)
    core = FlightCore(cfg, ErrorStateEkf(cfg), reference)
    frame = plant.initial_frame()
    n = int(round(duration_s * 1e6 / plant.frame_period_us))
    t, pos, eul, gain = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    for k in range(n):
        frame = plant.advance(core.step(frame).omega_rad_s)
        tr = plant.truth()
        t[k], pos[k], eul[k] = tr.t_us * 1e-6, tr.pos_m, tr.euler_rad
        gain[k] = core.nav.thrust_gain
        if not math.isfinite(float(np.sum(tr.pos_m))):
            return {"t": t[:k], "pos": pos[:k], "euler": eul[:k], "gain": gain[:k]}
    return {"t": t, "pos": pos, "euler": eul, "gain": gain}


def _envelope_draw_overrides(index: int) -> tuple[list[str], int]:
    from sitl.campaign_config import load_campaign, make_draw, run_overrides

    camp = load_campaign("envelope")
    arm = next(a for a in camp.arms if a.name == "ours")
    draw = make_draw(camp, index, load_config(camp.config.scenario, list(camp.base_overrides)))
    return run_overrides(camp, draw, arm), draw.plant_seed


def measure(duration_s: float, sweeps: dict | None = None) -> dict:
    """Fly every panel's runs; ``sweeps`` (a former run's ``--json`` output) skips the sweeps."""
    out: dict = {"thrust_gain_sweep": {}, "torque_gain_sweep": {}, "step": {}, "draw18": {}}
    if sweeps is not None:
        out["thrust_gain_sweep"], out["torque_gain_sweep"] = sweeps["thrust_gain_sweep"], sweeps["torque_gain_sweep"]
    for arm, sets in ARMS.items() if sweeps is None else ():
        row = []
        for g in GAINS:
            row.append(_rms_cm(load_config("paper-nominal", [*_scale(g), *sets]), duration_s))
            print(f"thrust gain {g:4.2f}  {arm:8s}  RMS {row[-1]:7.2f} cm", flush=True)
        out["thrust_gain_sweep"][arm] = row
    for tg in (1.0, 2.33) if sweeps is None else ():
        for arm, sets in ARMS.items():
            row = []
            for g in GAINS:
                row.append(_rms_cm(load_config("paper-nominal", [*_scale(tg, g), *sets]), duration_s))
                print(f"thrust gain {tg:4.2f} torque gain {g:4.2f}  {arm:8s}  RMS {row[-1]:7.2f} cm", flush=True)
            out["torque_gain_sweep"][f"{arm} @ thrust gain {tg}"] = row
    for arm, sets in ARMS.items():
        cfg = load_config("paper-nominal", [*_scale(2.33), *sets])
        p0 = np.array(cfg.scenario.initial.position_m, float)
        tr = trace(cfg, HoverReference(p0 + np.array([1.0, 0.0, 0.0])), 8.0)
        out["step"][arm] = {k: v.tolist() for k, v in tr.items()}
        x = tr["pos"][:, 0] - p0[0]
        print(f"step at thrust gain 2.33  {arm:8s}  overshoot {100 * (np.max(x) - 1.0):6.1f} cm, "
              f"peak pitch {math.degrees(np.max(np.abs(tr['euler'][:, 1]))):5.1f} deg", flush=True)
    sets18, seed18 = _envelope_draw_overrides(18)
    for arm in ("d only", "d + gain"):
        cfg = load_config("paper-nominal", [*sets18, *ARMS[arm]])
        tr = trace(cfg, HelixReference(), 60.0, seed18)
        out["draw18"][arm] = {k: v.tolist() for k, v in tr.items()}
        print(f"envelope draw 18  {arm:8s}  pitch RMS after 20 s "
              f"{math.degrees(float(np.sqrt(np.mean(tr['euler'][tr['t'] > 20, 1] ** 2)))):5.2f} deg", flush=True)
    return out


def plot(fig_data: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import ScalarFormatter

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    for arm, row in fig_data["thrust_gain_sweep"].items():
        ax.plot(GAINS, row, "o-", color=COLORS[arm], label=arm)
    ax.set_xlabel("thrust gain b/m of the plant over Table 1's")
    ax.set_ylabel("helix RMS error (cm, log)")
    ax.set_title("1. thrust gain sweep (mass scale 1/x), EKF, no wind")
    ax.axvspan(1.5, 2.4, color="tab:red", alpha=0.06)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.legend()
    ax = axes[0, 1]
    for label, row in fig_data["torque_gain_sweep"].items():
        arm = label.split(" @ ")[0]
        ls = "-" if label.endswith("1.0") else "--"
        ax.plot(GAINS, row, "o" + ls, color=COLORS[arm], label=label)
    # thrust gain 2.33 needs b 1.4 and m 0.6, so inside the +-40 % box its torque gain b/I >= 1
    ax.axvspan(GAINS[0] - 0.05, 1.0, color="k", alpha=0.05)
    ax.text(0.45, 30.0, "dashed: outside\nthe +-40 % box", fontsize=8)
    ax.set_xlabel("torque gain b/I of the plant over Table 1's (all three inertias)")
    ax.set_ylabel("helix RMS error (cm, log)")
    ax.set_title("2. torque gain sweep at thrust gain 1 (solid) and 2.33 (dashed)")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    ax2 = ax.twinx()
    for arm, tr in fig_data["step"].items():
        t, pos, eul = np.array(tr["t"]), np.array(tr["pos"]), np.array(tr["euler"])
        ax.plot(t, pos[:, 0] - pos[0, 0], color=COLORS[arm], label=f"x, {arm}")
        ax2.plot(t, np.degrees(eul[:, 1]), color=COLORS[arm], ls=":", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("x (m), solid")
    ax2.set_ylabel("pitch (deg), dotted")
    ax.set_title("3. 1 m step in x at thrust gain 2.33 (a light vehicle)")
    ax.legend(loc="lower right")
    ax = axes[1, 1]
    for arm, tr in fig_data["draw18"].items():
        t, eul = np.array(tr["t"]), np.array(tr["euler"])
        ax.plot(t, np.degrees(eul[:, 1]), color=COLORS[arm], lw=0.7, label=arm)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pitch (deg)")
    ax.set_title("4. envelope draw 18 (b/m 1.70, wind, gust): pitch on the helix")
    ax.legend()
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle("Where the margin goes across the +-40 % envelope (in process, EKF)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rows(path: Path) -> dict[tuple[int, str], dict]:
    import csv

    out = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            out[(int(r["draw"]), r["arm"])] = r
    return out


def _f(r: dict, key: str) -> float:
    try:
        return float(r[key])
    except (KeyError, ValueError):
        return math.nan


def compare(before_csv: Path, after_csv: Path, out_png: Path, name: str, worst: int = 5) -> dict:
    """Before / after figures of one campaign on the same draws: the CDF of the RMS of ours
    before, ours after and the paper's controller; the paired ratio paper / ours before and
    after. Prints the table of docs/paper.md and the worst draws of ours after with their
    reproduce commands; returns the figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sitl.campaign_report import cdf_axes, plain_log_ticks

    before, after = _rows(before_csv), _rows(after_csv)
    draws = sorted({k[0] for k in after if (k[0], "ours") in before and (k[0], "ours") in after
                    and (k[0], "paper") in before})
    arms = {"ours before": [before[(d, "ours")] for d in draws], "ours after": [after[(d, "ours")] for d in draws],
            "paper": [after.get((d, "paper"), before[(d, "paper")]) for d in draws]}
    figures: dict = {"campaign": name, "draws": len(draws)}
    for label, rows in arms.items():
        ok = [r for r in rows if r["outcome"] == "ok"]
        rms = np.array([_f(r, "rms_error_m") for r in ok]) * 100
        figures[label] = {
            "flown": len(ok), "failed": len(rows) - len(ok),
            "tumbled": sum(1 for r in rows if "tumble" in r.get("reason", "")),
            "violations": int(sum(_f(r, "constraint_violations") for r in ok)),
            "rms_p50_cm": float(np.percentile(rms, 50)) if rms.size else math.nan,
            "rms_p95_cm": float(np.percentile(rms, 95)) if rms.size else math.nan,
            "rms_max_cm": float(rms.max()) if rms.size else math.nan,
        }
    for when in ("before", "after"):
        ours = arms[f"ours {when}"]
        ratio, worse = [], []
        for d, o, pp in zip(draws, ours, arms["paper"]):
            if o["outcome"] != "ok":
                worse.append(d)
                continue
            if pp["outcome"] == "ok" and _f(o, "rms_error_m") > 0:
                ratio.append(_f(pp, "rms_error_m") / _f(o, "rms_error_m"))
                if ratio[-1] < 1.0:
                    worse.append(d)
        ratio = np.array(ratio)
        figures[f"paired {when}"] = {"median": float(np.median(ratio)), "p5": float(np.percentile(ratio, 5)),
                                      "min": float(ratio.min()), "ours_worse_or_lost_on": worse, "ratios": ratio.tolist()}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    styles = {"ours before": {"color": "tab:red"}, "ours after": {"color": "tab:blue"}, "paper": {"color": "tab:gray"}}
    values = {k: [_f(r, "rms_error_m") for r in v if r["outcome"] == "ok"] for k, v in arms.items()}
    totals = {k: len(v) for k, v in arms.items()}
    cdf_axes(axes[0], values, totals, "helix RMS error (cm)", styles)
    axes[0].legend(loc="lower right")
    axes[0].set_title(f"{name}: CDF of the RMS error, {len(draws)} draws")
    cdf_axes(axes[1], values, totals, "helix RMS error (cm)", styles)
    axes[1].set_xlim(0.0, 3.0)
    axes[1].set_title("the same, 0 to 3 cm (the worst-draw target)")
    ax = axes[2]
    for when, color in (("before", "tab:red"), ("after", "tab:blue")):
        r = np.array(figures[f"paired {when}"]["ratios"])
        bins = np.logspace(np.log10(0.1), np.log10(max(100.0, float(r.max()) * 1.1)), 40)
        ax.hist(r, bins=bins, alpha=0.55, color=color,
                label=f"{when}: median {np.median(r):.1f}x, min {r.min():.2f}x")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    plain_log_ticks(ax.xaxis)
    ax.set_xlabel("RMS paper / RMS ours (same draw; > 1: ours better)")
    ax.set_ylabel("draws")
    ax.set_title("paired ratio")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    for label in arms:
        f = figures[label]
        print(f"{name:9s} {label:12s} flown {f['flown']}/{len(draws)}, tumbled {f['tumbled']}, violations "
              f"{f['violations']}, RMS p50 {f['rms_p50_cm']:.2f} p95 {f['rms_p95_cm']:.2f} max {f['rms_max_cm']:.2f} cm")
    for when in ("before", "after"):
        pr = figures[f"paired {when}"]
        print(f"{name:9s} paired {when:6s} median {pr['median']:.1f}x, p5 {pr['p5']:.1f}x, min {pr['min']:.2f}x, "
              f"ours worse or lost on draws {pr['ours_worse_or_lost_on']}")
    worst_rows = sorted((r for r in arms["ours after"]), key=lambda r: -_f(r, "rms_error_m"))[:worst]
    for r in worst_rows:
        print(f"  worst after: draw {r['draw']} RMS {100 * _f(r, 'rms_error_m'):.2f} cm, max "
              f"{100 * _f(r, 'max_error_m'):.2f} cm, b/m {_f(r, 'thrust_coeff') / _f(r, 'mass'):.2f}: {r['command']}")
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.robustness", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("docs/robustness.png"), help="the PNG to write")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds of each sweep run (helix)")
    p.add_argument("--json", action="store_true", help="print the sweep figures as JSON")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE_CSV", "AFTER_CSV"), default=None,
                   help="instead of the sweeps: before / after figures of two campaign results.csv on the same draws")
    p.add_argument("--name", default="campaign", help="campaign name for --compare")
    p.add_argument("--sweeps", type=Path, default=None, metavar="JSON",
                   help="reuse the sweep figures of a former run's --json output (fly only the traces)")
    args = p.parse_args(argv)
    if args.compare:
        figs = compare(args.compare[0], args.compare[1], args.out, args.name)
        if args.json:
            print(json.dumps({k: v for k, v in figs.items()}, default=float)[:100000])
        return 0
    data = measure(args.duration, json.loads(args.sweeps.read_text()) if args.sweeps else None)
    plot(data, args.out)
    print(f"figure: {args.out}")
    if args.json:
        print(json.dumps({k: data[k] for k in ("thrust_gain_sweep", "torque_gain_sweep")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
