"""Particle figure (paper Figure 2): trajectories in the (x, u) plane with the 1-sigma ellipse of
their positions, one panel per arm (unconstrained, constrained), and I(a_t;u_t) per t under the
Gaussian discriminator and the kNN estimator (no Gaussian assumption)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, save_figure

N_DRAWN = 30  # trajectories drawn per panel (the ellipse uses every saved one)


def sigma_ellipse(points: np.ndarray):
    """(centre, width, height, angle in degrees) of the 1-sigma ellipse of points [N, 2]."""
    centre = points.mean(0)
    vals, vecs = np.linalg.eigh(np.cov(points.T))
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    return centre, 2 * np.sqrt(vals[-1]), 2 * np.sqrt(vals[0]), angle


def plot_particle(run_dir: Path, out_dir: Path) -> list[Path]:
    from matplotlib.patches import Ellipse

    plt, results, evaluation = figure_inputs(run_dir, out_dir)
    labels = list(results["arms"])
    fig, axes = plt.subplots(2, len(labels), figsize=(4.2 * len(labels), 7), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2]})
    lim = 0.0
    for j, label in enumerate(labels):
        arm = results["arms"][label]
        seeds = evaluation[label]
        x = np.concatenate([v["traj::x"] for v in seeds.values()])  # [E, T]
        u = np.concatenate([v["traj::u"] for v in seeds.values()])
        ax = axes[0, j]
        for e in range(min(N_DRAWN, len(x))):
            ax.plot(x[e], u[e], color="tab:blue", alpha=0.35, lw=0.8)
            ax.plot(x[e, -1], u[e, -1], ".", color="tab:blue", ms=3)
        centre, w, h, angle = sigma_ellipse(np.stack([x.ravel(), u.ravel()], 1))
        ax.add_patch(Ellipse(centre, w, h, angle=angle, fill=False, color="tab:red", lw=2, label="1-sigma"))
        lim = max(lim, np.abs(np.concatenate([x[:N_DRAWN].ravel(), u[:N_DRAWN].ravel()])).max())
        ax.set_aspect("equal")
        ax.set_xlabel("x (public)")
        if j == 0:
            ax.set_ylabel("u (sensitive)")
            ax.legend(fontsize=8, loc="upper right")
        ax.set_title(f"{label}\nreward {arm['reward_mean']:.2f}, var u / var x "
                     f"{np.mean(arm['u_var_per_t']):.2f} / {np.mean(arm['x_var_per_t']):.2f}", fontsize=9)
        ax = axes[1, j]
        t = np.arange(1, len(arm["mi_per_t"]) + 1)
        ax.bar(t - 0.2, arm["mi_per_t"], width=0.4, color="tab:green", label="Gaussian discriminator")
        ax.bar(t + 0.2, arm["mi_per_t_knn"], width=0.4, color="tab:purple", label="kNN (nonparametric)")
        ax.set_xlabel("timestep t")
        if j == 0:
            ax.set_ylabel("I(a_t; u_t) [nats]")
            ax.legend(fontsize=8)
    for j in range(len(labels)):
        axes[0, j].set_xlim(-lim * 1.05, lim * 1.05)
        axes[0, j].set_ylim(-lim * 1.05, lim * 1.05)
    ymax = max(max(max(a["mi_per_t"]), max(a["mi_per_t_knn"])) for a in results["arms"].values())
    for j in range(len(labels)):
        axes[1, j].set_ylim(min(0.0, axes[1, j].get_ylim()[0]), ymax * 1.1 + 1e-3)
    fig.tight_layout()
    return save_figure(fig, out_dir, "particle_trajectories")
