"""VPN trajectory figure (paper appendix "Figures for Internet Connectivity Example").

One column per trained policy (lambda=0, lambda=1, ...): for each IP address u a heat map of
q(a_t | u) over timesteps t (actions: mirrors 0..n-1 and 'VPN'), and below the bars of
I(a_t;u_t) per t (exact, with the sampled plug-in estimate as dots).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure


def plot_vpn(run_dir: Path, out_dir: Path) -> list[Path]:
    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = list(results["arms"])
    first = evaluation[labels[0]][min(evaluation[labels[0]])]
    T, U, A = first["exact::action_given_u"].shape
    action_names = [f"mirror {m}" for m in range(A - 1)] + ["VPN"]

    fig, axes = plt.subplots(
        U + 1, len(labels), figsize=(4.2 * len(labels), 1.2 * U + 2.4), squeeze=False,
        gridspec_kw={"height_ratios": [1] * U + [1.6]},
    )
    for j, label in enumerate(labels):
        seeds = evaluation[label]
        seed0 = min(seeds)
        dist = seeds[seed0]["exact::action_given_u"]  # [T, U, A]
        arm = results["arms"][label]
        for u in range(U):
            ax = axes[u, j]
            ax.imshow(dist[:, u, :].T, aspect="auto", cmap="Blues", vmin=0, vmax=1, origin="lower")
            ax.set_yticks(range(A))
            ax.set_yticklabels(action_names if j == 0 else [], fontsize=7)
            ax.set_xticks([])
            ax.set_ylabel(f"u={u}" if j == 0 else "", fontsize=8)
            if u == 0:
                ax.set_title(f"{label}: reward {arm['reward_mean']:.2f}, mean MI {arm['mi_mean']:.4f}", fontsize=9)
        ax = axes[U, j]
        t = np.arange(T)
        exact = np.array([seeds[s]["exact::mi_per_t"] for s in seeds]).mean(0)
        sampled = np.array([seeds[s]["sampled_mi_per_t"] for s in seeds]).mean(0)
        ax.bar(t + 1, exact, color="tab:blue", label="exact")
        ax.plot(t + 1, sampled, "o", color="tab:orange", ms=4, label="sampled (plug-in)")
        ax.set_ylim(0, max(np.log(U) * 1.05, float(np.max(exact)) * 1.1 + 1e-3))
        ax.axhline(np.log(U), color="gray", lw=0.8, ls="--")
        ax.set_xlabel("timestep t")
        ax.set_xticks(t + 1)
        if j == 0:
            ax.set_ylabel("I(a_t; u_t) [nats]")
            ax.legend(fontsize=7, loc="center right")
    fig.suptitle(f"VPN: q(a_t | u) per timestep (seed {seed0}) and I(a_t;u_t)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_dir, "vpn_trajectories")
