"""Customer-service per-timestep figure (paper appendix, three panels): for each multiplier
vector, x over t (mean ± std per group u) and I(a_t;u) per t."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure


def plot_customer(run_dir: Path, out_dir: Path) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = list(results["arms"])
    fig, axes = plt.subplots(2, len(labels), figsize=(4 * len(labels), 5), squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]}, sharey="row")
    for j, label in enumerate(labels):
        seeds = evaluation[label]
        x = np.concatenate([v["traj::x"] for v in seeds.values()])  # [E, T]
        u = np.concatenate([v["traj::u"] for v in seeds.values()])
        T = x.shape[1]
        t = np.arange(1, T + 1)
        ax = axes[0, j]
        for group, color in ((0, "tab:blue"), (1, "tab:orange")):
            g = x[u[:, 0] == group]
            ax.plot(t, g.mean(0), color=color, label=f"u={group}")
            ax.fill_between(t, g.mean(0) - g.std(0), g.mean(0) + g.std(0), color=color, alpha=0.25)
        ax.axhline(0, color="gray", lw=0.8)
        arm = results["arms"][label]
        ax.set_title(f"{label}\nreward {arm['reward_mean']:.2f}", fontsize=9)
        if j == 0:
            ax.set_ylabel("x_t (mean ± std)")
            ax.legend(fontsize=8)
        ax = axes[1, j]
        ax.bar(t, arm["mi_per_t"], color="tab:green")
        ax.set_xlabel("timestep t")
        if j == 0:
            ax.set_ylabel("I(a_t; u)")
    fig.tight_layout()
    return save_figure(fig, out_dir, "customer_timesteps")
