"""`mipriv plot ant|pusher` on sweeps whose members were kept without their episodes (evaluation.npz):
e.g. session 6's GPU ant sweep, kept as results.json only, beside session 39's with episodes. Figure 4
reads results.json alone; the qualitative figure and the optimal-private-reward line need episodes and
use the members that have them."""

from __future__ import annotations

import json
import math

import numpy as np

from mipriv.plots.robotics import optimal_private_reward, plot_robotics

T, E = 100, 4


def _member(root, eps, seed, reward, mi, episodes: bool, forward=50.0):
    d = root / f"eps={eps:g}_seed={seed}"
    d.mkdir(parents=True)
    label = f"eps={eps:g}"
    results = {"experiment": "ant", "sweep": {"eps": eps, "seed": seed, "root": "/elsewhere/runs/ant"},
               "arms": {label: {"reward_mean": reward, "reward_std": 0.0, "mi_mean": mi, "mi_per_t": [mi] * T}}}
    (d / "results.json").write_text(json.dumps(results))
    (d / "status.json").write_text(json.dumps({"state": "completed", "experiment": "ant"}))
    if episodes:
        rng = np.random.default_rng(seed)
        u = np.repeat(np.arange(E) % 2, T).reshape(E, T)
        np.savez(d / "evaluation.npz", **{
            f"{label}::{seed}::traj::x": np.cumsum(rng.normal(size=(E, T, 2)), axis=1),
            f"{label}::{seed}::traj::u": u,
            f"{label}::{seed}::traj::forward": np.full((E, T), forward / T)})
    return d


def test_plot_sweep_with_members_lacking_episodes(tmp_path, capsys):
    root = tmp_path / "ant"
    _member(root, 0.01, 0, 110.0, 0.08, episodes=False)
    _member(root, math.inf, 0, 125.0, 0.65, episodes=False)
    _member(root, 0.01, 1, 140.0, 0.06, episodes=True)
    free1 = _member(root, math.inf, 1, 157.0, 0.64, episodes=True, forward=80.0)

    assert optimal_private_reward(root / "eps=inf_seed=0", "eps=inf") is None  # no episodes: no line from it
    assert optimal_private_reward(free1, "eps=inf") == np.float64(157.0 - (1 - 1 / math.sqrt(2)) * 80.0)

    paths = plot_robotics(free1, tmp_path / "figs", "ant")
    names = {p.name for p in paths}
    assert {"robotics_mi_reward_ant.png", "ant_qualitative.png"} <= names
    assert all(p.stat().st_size > 0 for p in paths)


def test_plot_sweep_without_any_episodes_draws_figure_4_only(tmp_path, capsys):
    root = tmp_path / "ant"
    _member(root, 0.01, 0, 110.0, 0.08, episodes=False)
    free = _member(root, math.inf, 0, 125.0, 0.65, episodes=False)

    names = {p.name for p in plot_robotics(free, tmp_path / "figs", "ant")}
    assert "robotics_mi_reward_ant.png" in names and "ant_qualitative.png" not in names
    assert "ant_qualitative: not drawn (no member has its evaluation.npz)" in capsys.readouterr().err
