"""The report of a campaign: ``summary.json``, PNG figures and one ``report.html``.

Figures (matplotlib, Agg): the CDF and the histogram of RMS and max error per arm; the paired
ratio (second arm's RMS over the first's, per draw); the RMS of each arm against every drawn
quantity, ranked by the absolute Spearman correlation (which quantity hurts most); the five
worst draws with the command that reproduces each.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sitl.campaign_config import Campaign

WORST_N = 5


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def _stats(a: np.ndarray) -> dict[str, float]:
    return {"p50": _pct(a, 50), "p95": _pct(a, 95), "max": float(a.max()) if a.size else math.nan,
            "mean": float(a.mean()) if a.size else math.nan}


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def quantity_columns(rows: list[dict]) -> list[str]:
    """The drawn-value columns of the rows (everything between plant_seed and the figures)."""
    if not rows:
        return []
    keys = list(rows[0])
    start = keys.index("plant_seed") + 1
    end = keys.index("rms_error_m") if "rms_error_m" in keys else len(keys)
    return keys[start:end]


def summarize(campaign: Campaign, rows: list[dict]) -> dict[str, Any]:
    """Per-arm figures, the paired ratio of the first two arms, the quantity ranking, the worst runs."""
    arms = [a.name for a in campaign.arms]
    out: dict[str, Any] = {"campaign": campaign.name, "source": campaign.source, "scenario": campaign.config.scenario,
                           "estimator": campaign.config.estimator, "duration_s": campaign.config.duration_s,
                           "draws": campaign.config.draws, "seed": campaign.config.seed, "runs": len(rows),
                           "failed": sum(1 for r in rows if r["outcome"] != "ok"), "arms": {}}
    quantities = quantity_columns(rows)
    by_arm: dict[str, dict[int, dict]] = {a: {} for a in arms}
    for r in rows:
        by_arm.setdefault(r["arm"], {})[r["draw"]] = r
    for arm in arms:
        rs = list(by_arm.get(arm, {}).values())
        ok = [r for r in rs if r["outcome"] == "ok"]
        rms = np.array([r["rms_error_m"] for r in ok], float)
        mx = np.array([r["max_error_m"] for r in ok], float)
        ranking = []
        for q in quantities:
            rho = _spearman(np.array([r[q] for r in ok], float), rms)
            ranking.append({"quantity": q, "spearman_rms": rho})
        ranking.sort(key=lambda d: -abs(d["spearman_rms"]) if math.isfinite(d["spearman_rms"]) else 0.0)
        worst = sorted(ok, key=lambda r: -r["rms_error_m"])[:WORST_N]
        out["arms"][arm] = {
            "runs": len(rs), "ok": len(ok), "failed": len(rs) - len(ok),
            "failure_reasons": sorted({r["reason"] for r in rs if r["outcome"] != "ok"}),
            "rms_m": _stats(rms), "max_m": _stats(mx),
            "constraint_violations": int(sum(r.get("constraint_violations", 0) or 0 for r in ok)),
            "solver_fallbacks": int(sum(r.get("solver_fallbacks", 0) or 0 for r in ok)),
            "quantity_ranking": ranking,
            "worst": [{"draw": r["draw"], "rms_m": r["rms_error_m"], "max_m": r["max_error_m"],
                       "command": r["command"]} for r in worst],
            "wall_s_mean": float(np.mean([r["wall_s"] for r in rs])) if rs else math.nan,
        }
        out["arms"][arm]["failed_runs"] = [{"draw": r["draw"], "reason": r["reason"], "command": r["command"]}
                                           for r in rs if r["outcome"] != "ok"][:20]
    if len(arms) >= 2:
        a0, a1 = arms[0], arms[1]
        common = sorted(set(by_arm[a0]) & set(by_arm[a1]))
        ratios = np.array([by_arm[a1][k]["rms_error_m"] / by_arm[a0][k]["rms_error_m"] for k in common
                           if by_arm[a0][k]["outcome"] == "ok" and by_arm[a1][k]["outcome"] == "ok"
                           and by_arm[a0][k]["rms_error_m"] > 0], float)
        if ratios.size:
            out["paired"] = {"arms": [a0, a1], "n": int(ratios.size), "median": _pct(ratios, 50),
                             "p5": _pct(ratios, 5), "p95": _pct(ratios, 95)}
    return out


def plain_log_ticks(axis) -> None:
    """Plain numbers (0.5, 2, 30) on a log axis, major and minor, instead of 2x10^0."""
    import matplotlib.ticker

    fmt = matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}")
    axis.set_major_formatter(fmt)
    axis.set_minor_formatter(matplotlib.ticker.FuncFormatter(
        lambda x, _: f"{x:g}" if f"{x:.1e}"[0] in "25" else ""))


def cdf_axes(ax, values_m: dict[str, list[float]], totals: dict[str, int], xlabel: str,
             styles: dict[str, dict] | None = None) -> None:
    """Empirical CDFs on ``ax``: per label the values (m, drawn in cm) of the runs that flew,
    as a fraction of ``totals`` (all runs, so failed runs keep the curve below 1). Linear axis
    from 0 with plain ticks."""
    vmax = 0.0
    for label, vals in values_m.items():
        v = np.sort(np.asarray(vals, float)) * 100.0
        n = max(int(totals.get(label, v.size)), 1)
        if v.size:
            ax.step(np.r_[0.0, v], np.r_[0.0, np.arange(1, v.size + 1) / n], where="post",
                    label=f"{label} ({v.size}/{n} flown)", **(styles or {}).get(label, {}))
            vmax = max(vmax, float(v[-1]))
    ax.set_xlim(0.0, vmax * 1.03 if vmax > 0 else 1.0)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of draws")
    ax.grid(True, alpha=0.3)


def _figures(campaign: Campaign, rows: list[dict], summary: dict, out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    arms = [a.name for a in campaign.arms]
    ok = {a: [r for r in rows if r["arm"] == a and r["outcome"] == "ok"] for a in arms}
    figs: list[tuple[str, str]] = []

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, label in ((axes[0], "rms_error_m", "RMS error"), (axes[1], "max_error_m", "max error")):
        cdf_axes(ax, {a: [r[key] for r in ok[a]] for a in arms},
                 {a: sum(1 for r in rows if r["arm"] == a) for a in arms}, f"{label} (cm)")
    if any(ok.values()):
        axes[0].legend()
    fig.suptitle(f"campaign {campaign.name}: CDF of the tracking error per arm (failed runs never reach the top)")
    fig.tight_layout()
    fig.savefig(out / "cdf.png", dpi=110)
    plt.close(fig)
    figs.append(("cdf.png", "CDF of RMS and max tracking error per arm"))

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for a in arms:
        for ax, key, label in ((axes[0], "rms_error_m", "RMS error"), (axes[1], "max_error_m", "max error")):
            v = np.array([r[key] for r in ok[a]], float) * 100
            if v.size and np.all(v > 0):
                bins = np.logspace(np.log10(v.min()), np.log10(v.max()) + 1e-9, 30)
                ax.hist(v, bins=bins, alpha=0.6, label=a)
                ax.set_xscale("log")
                plain_log_ticks(ax.xaxis)
            ax.set_xlabel(f"{label} (cm)")
            ax.set_ylabel("draws")
    if any(ok.values()):
        axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "histogram.png", dpi=110)
    plt.close(fig)
    figs.append(("histogram.png", "Histogram of RMS and max tracking error per arm"))

    if summary.get("paired"):
        a0, a1 = summary["paired"]["arms"]
        r0 = {r["draw"]: r for r in ok[a0]}
        ratios = np.array([r["rms_error_m"] / r0[r["draw"]]["rms_error_m"] for r in ok[a1]
                           if r["draw"] in r0 and r0[r["draw"]]["rms_error_m"] > 0], float)
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.hist(ratios, bins=np.logspace(np.log10(max(ratios.min(), 1e-3)), np.log10(ratios.max()) + 1e-9, 30))
        ax.set_xscale("log")
        plain_log_ticks(ax.xaxis)
        ax.axvline(1.0, color="tab:red", lw=0.8, label="1x: equal")
        ax.axvline(summary["paired"]["median"], color="k", ls="--", label=f"median {summary['paired']['median']:.1f}x")
        ax.set_xlabel(f"RMS {a1} / RMS {a0} (same draw)")
        ax.set_ylabel("draws")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "paired_ratio.png", dpi=110)
        plt.close(fig)
        figs.append(("paired_ratio.png", f"Paired ratio: {a1} against {a0} on the same draws"))

    quantities = quantity_columns(rows)
    if quantities:
        first = arms[0]
        order = [d["quantity"] for d in summary["arms"][first]["quantity_ranking"]]
        n = len(order)
        cols = 4
        nrows = (n + cols - 1) // cols
        fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False)
        rho = {d["quantity"]: d["spearman_rms"] for d in summary["arms"][first]["quantity_ranking"]}
        for i, q in enumerate(order):
            ax = axes[i // cols][i % cols]
            for a in arms:
                ax.scatter([r[q] for r in ok[a]], [100 * r["rms_error_m"] for r in ok[a]], s=6, alpha=0.6, label=a)
            if any(r["rms_error_m"] > 0 for a in arms for r in ok[a]):
                ax.set_yscale("log")
                plain_log_ticks(ax.yaxis)
            ax.set_title(f"{q} (rho {rho[q]:+.2f})", fontsize=9)
            ax.tick_params(labelsize=7)
        for j in range(n, nrows * cols):
            axes[j // cols][j % cols].axis("off")
        axes[0][0].set_ylabel("RMS (cm)")
        if any(ok.values()):
            axes[0][0].legend(fontsize=7)
        fig.suptitle(f"RMS error against each drawn quantity (ranked by |Spearman rho| of {first})")
        fig.tight_layout()
        fig.savefig(out / "quantities.png", dpi=100)
        plt.close(fig)
        figs.append(("quantities.png", "Which drawn quantity hurts most"))
    return figs


def _html(campaign: Campaign, summary: dict, figs: list[tuple[str, str]]) -> str:
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>campaign {e(campaign.name)}</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}code{font-size:11px}</style></head><body>",
             f"<h1>Campaign {e(campaign.name)}</h1><p>{e(campaign.config.description)}</p>",
             f"<p>{summary['runs']} runs ({summary['draws']} draws x {len(campaign.arms)} arms), scenario "
             f"{e(summary['scenario'])}, estimator {e(summary['estimator'])}, {summary['duration_s']:g} s each, "
             f"campaign seed {summary['seed']}; {summary['failed']} failed.</p>",
             "<table><tr><th>arm</th><th>ok / runs</th><th>RMS p50 (cm)</th><th>RMS p95 (cm)</th><th>RMS max (cm)</th>"
             "<th>max error p95 (cm)</th><th>violations</th><th>fallbacks</th><th>most harmful quantity</th></tr>"]
    for arm, s in summary["arms"].items():
        top = s["quantity_ranking"][0] if s["quantity_ranking"] else {"quantity": "-", "spearman_rms": math.nan}
        parts.append(f"<tr><td>{e(arm)}</td><td>{s['ok']} / {s['runs']}</td><td>{100 * s['rms_m']['p50']:.2f}</td>"
                     f"<td>{100 * s['rms_m']['p95']:.2f}</td><td>{100 * s['rms_m']['max']:.2f}</td>"
                     f"<td>{100 * s['max_m']['p95']:.2f}</td><td>{s['constraint_violations']}</td>"
                     f"<td>{s['solver_fallbacks']}</td><td>{e(top['quantity'])} ({top['spearman_rms']:+.2f})</td></tr>")
    parts.append("</table>")
    if summary.get("paired"):
        pr = summary["paired"]
        parts.append(f"<p>Paired: RMS of <b>{e(pr['arms'][1])}</b> over <b>{e(pr['arms'][0])}</b> on the same "
                     f"draws: median {pr['median']:.1f}x (p5 {pr['p5']:.1f}x, p95 {pr['p95']:.1f}x, n = {pr['n']}).</p>")
    for name, caption in figs:
        parts.append(f"<h2>{e(caption)}</h2><img src='{e(name)}' style='max-width:100%'>")
    for arm, s in summary["arms"].items():
        parts.append(f"<h2>The {WORST_N} worst draws of {e(arm)}</h2><table><tr><th>draw</th><th>RMS (cm)</th>"
                     "<th>max (cm)</th><th>reproduce alone</th></tr>")
        for w in s["worst"]:
            parts.append(f"<tr><td>{w['draw']}</td><td>{100 * w['rms_m']:.2f}</td><td>{100 * w['max_m']:.2f}</td>"
                         f"<td><code>{e(w['command'])}</code></td></tr>")
        parts.append("</table>")
        if s["failed_runs"]:
            parts.append(f"<h3>Failed runs of {e(arm)}</h3><ul>")
            parts += [f"<li>draw {f['draw']}: {e(f['reason'])}<br><code>{e(f['command'])}</code></li>"
                      for f in s["failed_runs"]]
            parts.append("</ul>")
    stack = summary.get("through_stack")
    if stack:
        parts.append("<h2>Through the stack (two processes, MAVLink)</h2><table><tr><th>draw</th><th>arm</th>"
                     "<th>stack RMS (cm)</th><th>stack max (cm)</th><th>in-process RMS (cm)</th><th>outcome</th></tr>")
        for r in stack:
            parts.append(f"<tr><td>{r['draw']}</td><td>{e(r['arm'])}</td><td>{100 * r.get('rms_m', math.nan):.2f}</td>"
                         f"<td>{100 * r.get('max_m', math.nan):.2f}</td><td>{100 * r.get('in_process_rms_m', math.nan):.2f}</td>"
                         f"<td>{e(r['outcome'])}</td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(campaign: Campaign, rows: list[dict], out: Path, extra: dict | None = None) -> dict:
    """Write ``summary.json``, the PNG figures and ``report.html`` into ``out``; return the summary."""
    out = Path(out)
    summary = summarize(campaign, rows)
    prior = out / "summary.json"
    if prior.exists():  # keep the through-stack section of an earlier run
        try:
            old = json.loads(prior.read_text())
            if "through_stack" in old:
                summary["through_stack"] = old["through_stack"]
        except (OSError, ValueError):
            pass
    if extra:
        summary.update(extra)
    figs = _figures(campaign, rows, summary, out) if rows else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    (out / "report.html").write_text(_html(campaign, summary, figs))
    return summary
