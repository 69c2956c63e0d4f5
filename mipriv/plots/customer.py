"""Customer-service figures (paper appendix): the per-timestep figure (three multiplier vectors,
model-based estimator) and the model-free figure (Algorithm 2 arms on the alpha = 0.3 variant).
Each panel: x over t (mean ± std per group u) and, below it, I(a_t;u) per t."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure


def _is_model_free(arm: dict) -> bool:
    return arm.get("estimator") == "model_free"


def _panels(plt, results, evaluation, labels, title):
    fig, axes = plt.subplots(2, len(labels), figsize=(4 * len(labels), 5.4), squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]}, sharey="row")
    for j, label in enumerate(labels):
        seeds = evaluation[label]
        x = np.concatenate([v["traj::x"] for v in seeds.values()])  # [E, T]
        u = np.concatenate([v["traj::u"] for v in seeds.values()])
        t = np.arange(1, x.shape[1] + 1)
        ax = axes[0, j]
        for group, color in ((0, "tab:blue"), (1, "tab:orange")):
            g = x[u[:, 0] == group]
            ax.plot(t, g.mean(0), color=color, label=f"u={group}")
            ax.fill_between(t, g.mean(0) - g.std(0), g.mean(0) + g.std(0), color=color, alpha=0.25)
        ax.axhline(0, color="gray", lw=0.8)
        arm = results["arms"][label]
        ax.set_title(title(label, arm), fontsize=9)
        if j == 0:
            ax.set_ylabel("x_t (mean ± std)")
            ax.legend(fontsize=8)
        ax = axes[1, j]
        ax.bar(t, arm["mi_per_t"], color="tab:green")
        ax.set_xlabel("timestep t")
        if j == 0:
            ax.set_ylabel("I(a_t; u)")
    fig.tight_layout()
    return fig


def plot_customer(run_dir: Path, out_dir: Path) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = [k for k, a in results["arms"].items() if not _is_model_free(a)]
    fig = _panels(plt, results, evaluation, labels, lambda label, arm: f"{label}\nreward {arm['reward_mean']:.2f}")
    return save_figure(fig, out_dir, "customer_timesteps")


def plot_customer_model_free(run_dir: Path, out_dir: Path) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = [k for k, a in results["arms"].items() if _is_model_free(a)]
    if not labels:
        return []

    def title(label, arm):
        exact = arm.get("mi_traj_exact")
        mi = f"I(u;tau_a,tau_x) {exact:.3f}" if exact is not None else f"I(u;tau_a,tau_x) >= {arm['mi_traj']:.3f}"
        return f"{label} (alpha={arm.get('alpha', 0):g})\nreward {arm['reward_mean']:.2f}, {mi}"

    fig = _panels(plt, results, evaluation, labels, title)
    ref = results.get("reference", {})
    if "mi_x1_u" in ref:
        blind = f", any u-blind policy {ref['mi_traj_u_blind']:.3f}" if "mi_traj_u_blind" in ref else ""
        fig.suptitle(f"model-free constraint (Algorithm 2): I(u;tau_a,tau_x) >= I(u;x_1) = {ref['mi_x1_u']:.3f} "
                     f"for every policy{blind}", fontsize=9)
        fig.tight_layout()
    return save_figure(fig, out_dir, "customer_model_free")
