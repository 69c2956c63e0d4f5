"""SNAP final-income figure (paper appendix "SNAP Allocation"): for each arm, the density of
final incomes x_{T+1} per group (dashed: giving no SNAP), the poverty line, and I(a_t;u) per t."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure

COLORS = {"White": "tab:blue", "Black": "tab:orange"}
RANGE = (-20000.0, 120000.0)  # dollars shown; the top White incomes (> $1M) are off the right edge
BIN = 2500.0


def plot_snap(run_dir: Path, out_dir: Path) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = list(results["arms"])
    line = float(results["reference"]["poverty_line"])
    bins = np.arange(RANGE[0], RANGE[1] + BIN, BIN)
    none = evaluation.get("no_snap", {}).get(0)
    fig, axes = plt.subplots(2, len(labels), figsize=(4.5 * len(labels), 5), squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]}, sharey="row")
    for j, label in enumerate(labels):
        arm = results["arms"][label]
        seeds = evaluation[label]
        x = np.concatenate([v["final::x"] for v in seeds.values()])
        u = np.concatenate([v["final::u"] for v in seeds.values()])
        ax = axes[0, j]
        for g, name in enumerate(COLORS):
            dens, _ = np.histogram(x[u == g], bins=bins)
            ax.stairs(dens / max(1, (u == g).sum()) / BIN, bins, color=COLORS[name], label=name)
            if none is not None:
                d0, _ = np.histogram(none["final::x"][none["final::u"] == g], bins=bins)
                ax.stairs(d0 / max(1, (none["final::u"] == g).sum()) / BIN, bins, color=COLORS[name], ls="--", lw=0.8,
                          alpha=0.7, label=f"{name}, no SNAP" if j == 0 else None)
        ax.axvline(line, color="gray", lw=0.8)
        w1 = arm.get("final_income_w1")
        note = ("\nW1 to " + arm["final_income_w1_vs"] + ": " + ", ".join(f"{k} \\${v:,.0f}" for k, v in w1.items())
                if w1 else "")
        ax.set_title(f"{label}: reward {arm['reward_mean']:.3f}, mean $I(a_t;u)$ {arm['mi_mean']:.4f}{note}", fontsize=8)
        ax.set_xlabel("final household income $x_{T+1}$ (\\$1000)")
        ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v / 1000:.0f}"))
        if j == 0:
            ax.set_ylabel("density (per \\$)")
            ax.legend(fontsize=7)
        ax = axes[1, j]
        t = np.arange(1, len(arm["mi_per_t"]) + 1)
        bars = ax.bar(t, arm["mi_per_t"], color="tab:green")
        ax.bar_label(bars, fmt="%.4f", fontsize=7)
        ax.set_xlabel("timestep t")
        ax.set_xticks(t)
        if j == 0:
            ax.set_ylabel("$I(a_t; u)$")
    fig.tight_layout()
    return save_figure(fig, out_dir, "snap_income")
