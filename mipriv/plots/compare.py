"""Action distributions of compared methods in VPN states (paper Figure 1 / appendix "dpql").

Rows: the run's arms (e.g. ours lambda=0, ours lambda=1, DPQL sigma=0.1, DPQL sigma=5.0);
columns: the states u in {0, 1} x VPN in {off, on} (u in {2, 3} look alike and are left out,
as in the paper); bars: q(a | state), averaged over seeds (for DPQL also over noise paths).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure


def plot_action_distributions(run_dir: Path, out_dir: Path, name: str) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = [lab for lab in results["arms"] if lab in evaluation]
    first = next(iter(evaluation[labels[0]].values()))
    S, A = first["exact::policy"].shape
    n = S // 2  # VPN states s = x * n + u
    states = [(u, x) for x in (0, 1) for u in (0, 1)]
    names = [f"m{m}" for m in range(A - 1)] + ["VPN"]
    fig, axes = plt.subplots(len(labels), len(states), figsize=(2.3 * len(states), 1.5 * len(labels) + 0.6),
                             squeeze=False, sharey=True)
    for i, label in enumerate(labels):
        policy = np.mean([v["exact::policy"] for v in evaluation[label].values()], axis=0)  # [S, A]
        arm = results["arms"][label]
        for j, (u, x) in enumerate(states):
            ax = axes[i, j]
            ax.bar(range(A), policy[x * n + u], color=["tab:blue"] * (A - 1) + ["tab:red"])
            ax.set_ylim(0, 1.05)
            ax.set_xticks(range(A))
            ax.set_xticklabels(names, fontsize=7)
            if i == 0:
                ax.set_title(f"u={u}, VPN {'on' if x else 'off'}", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{label}\nR={arm['reward_mean']:.2f}\nI={arm['mi_mean']:.3f}", fontsize=8)
    fig.suptitle("q(a | state) in four VPN states (mean over seeds)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_dir, name)
