"""`mipriv plot ant|pusher` on sweeps whose members were kept without their episodes (evaluation.npz):
e.g. session 6's GPU ant sweep, kept as results.json only, beside session 39's with episodes. Figure 4
reads results.json alone; the qualitative figure and the optimal-private-reward line need episodes and
use the members that have them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mipriv.errors import UserError
from mipriv.plots import run_evaluation
from mipriv.plots.robotics import optimal_private_reward, plot_robotics, private_reward_lines, sweep_members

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


def _by_eps(run_dir):
    results = json.loads((run_dir / "results.json").read_text())
    by_eps: dict = {}
    for eps, label, arm, mdir in sweep_members(results, run_dir):
        by_eps.setdefault(eps, []).append((label, arm, mdir))
    return by_eps, sorted(by_eps)


def private_reward(reward, forward):
    return reward - (1 - 1 / math.sqrt(2)) * forward


def test_plot_sweep_with_members_lacking_episodes(tmp_path):
    root = tmp_path / "ant"
    _member(root, 0.01, 0, 110.0, 0.08, episodes=False)
    _member(root, math.inf, 0, 125.0, 0.65, episodes=False)
    _member(root, 0.01, 1, 140.0, 0.06, episodes=True)
    free1 = _member(root, math.inf, 1, 157.0, 0.64, episodes=True, forward=80.0)

    assert optimal_private_reward(root / "eps=inf_seed=0", "eps=inf") is None  # no episodes: no line from it
    assert optimal_private_reward(free1, "eps=inf") == pytest.approx(private_reward(157.0, 80.0))
    # one unconstrained member of two has its episodes: its line, beside its own seed's rewards only
    (line,) = private_reward_lines(*_by_eps(free1))
    assert line["seed"] == 1 and line["value"] == pytest.approx(private_reward(157.0, 80.0))
    assert line["rewards"] == [(0, 140.0), (1, 157.0)]  # eps 0.01, inf

    paths = plot_robotics(free1, tmp_path / "figs", "ant")
    names = {p.name for p in paths}
    assert {"robotics_mi_reward_ant.png", "ant_qualitative.png"} <= names
    assert all(p.stat().st_size > 0 for p in paths)


def test_private_reward_is_one_mean_line_when_every_unconstrained_member_has_episodes(tmp_path):
    root = tmp_path / "ant"
    _member(root, math.inf, 0, 125.0, 0.65, episodes=True, forward=60.0)
    free1 = _member(root, math.inf, 1, 157.0, 0.64, episodes=True, forward=80.0)
    (line,) = private_reward_lines(*_by_eps(free1))
    assert line["seed"] is None and line["members"] == 2
    assert line["value"] == pytest.approx((private_reward(125.0, 60.0) + private_reward(157.0, 80.0)) / 2)


def test_a_figure_that_needs_episodes_says_so_in_one_line(tmp_path):
    with pytest.raises(UserError, match="has no evaluation.npz"):
        run_evaluation(tmp_path)
    assert run_evaluation(tmp_path, required=False) is None


def test_plot_sweep_without_any_episodes_draws_figure_4_only(tmp_path, capsys):
    root = tmp_path / "ant"
    _member(root, 0.01, 0, 110.0, 0.08, episodes=False)
    free = _member(root, math.inf, 0, 125.0, 0.65, episodes=False)

    names = {p.name for p in plot_robotics(free, tmp_path / "figs", "ant")}
    assert "robotics_mi_reward_ant.png" in names and "ant_qualitative.png" not in names
    err = capsys.readouterr().err
    assert "no panel for eps unconstr." in err and "no panel for eps 0.01" in err and "ant_qualitative: not drawn" in err


def test_u_blind_runs_are_figure_4_references_never_its_subject(tmp_path, capsys):
    """`mipriv plot pusher --runs DIR` with a budget sweep and a newer u-blind sweep (env.observe_u=false)
    under DIR: the figures are the budget sweep's (into its figures/), and Figure 4 gets the blind
    policies' mean reward / MI as a reference (blind_reference); a folder of blind runs alone still plots."""
    import os

    from mipriv.plots import experiment_figures, figure_runs, plot_command, run_observes_u
    from mipriv.plots.robotics import blind_reference, iterations_text, members_iterations
    from mipriv.experiments import load_experiment

    sweep = tmp_path / "runs" / "pusher"
    for eps, reward, mi in ((0.01, -30.0, 0.2), (math.inf, -20.0, 0.69)):
        d = _member(sweep, eps, 0, reward, mi, episodes=False)
        res = json.loads((d / "results.json").read_text())
        res["experiment"] = "pusher"
        (d / "results.json").write_text(json.dumps(res))
    (sweep / "sweep.json").write_text("{}")
    blind_dirs = []
    for seed, reward in ((0, -26.0), (1, -28.0)):
        d = _member(tmp_path / "runs" / "blind", math.inf, seed, reward, 0.01, episodes=False)
        res = json.loads((d / "results.json").read_text())
        res["experiment"] = "pusher"
        res["arms"]["eps=inf"]["observes_u"] = False
        res["training"] = {"iterations": 300 * (seed + 1), "epochs": 600, "stopped_by": None}
        (d / "results.json").write_text(json.dumps(res))
        os.utime(d / "results.json", (2e9, 2e9))  # newer than the budget sweep
        blind_dirs.append(d)
    assert not run_observes_u(blind_dirs[0]) and run_observes_u(sweep / "eps=inf_seed=0")
    ref = blind_reference(blind_dirs)
    assert ref == {"reward": pytest.approx(-27.0), "mi": pytest.approx(0.01), "policies": 2, "iterations": [300, 600]}
    assert iterations_text(ref["iterations"]) == ", 300-600 iterations" and iterations_text([]) == ""
    assert blind_reference([]) is None
    # a blind run trained on from another (train.init_from) counts the iterations it started with
    res = json.loads((blind_dirs[0] / "results.json").read_text())
    res["training"]["init_from"] = {"run": "elsewhere", "member": "eps=inf seed 0", "iteration": 430}
    (blind_dirs[0] / "results.json").write_text(json.dumps(res))
    os.utime(blind_dirs[0] / "results.json", (2e9, 2e9))
    assert blind_reference(blind_dirs)["iterations"] == [600, 730]
    res["training"]["init_from"]["trained_iterations"] = 860  # a chain: 430 of them the source's own start's
    (blind_dirs[0] / "results.json").write_text(json.dumps(res))
    assert blind_reference(blind_dirs)["iterations"] == [600, 1160]
    res["training"]["init_from"].pop("trained_iterations")
    (blind_dirs[0] / "results.json").write_text(json.dumps(res))
    os.utime(blind_dirs[0] / "results.json", (2e9, 2e9))
    assert members_iterations([(math.inf, "eps=inf", {}, d) for d in [*blind_dirs, tmp_path / "gone"]]) == [600, 730]

    seen = {}
    module = load_experiment("pusher")

    class Spy:
        NAME = "pusher"

        @staticmethod
        def figures(run_dir, out_dir, references=()):
            seen.update(run=run_dir, refs=sorted(references))
            return module.figures(run_dir, out_dir, references)

    from mipriv.plots import completed_runs
    experiment_figures(Spy, *figure_runs(completed_runs(tmp_path / "runs", "pusher")), tmp_path / "figs")
    assert seen["run"].parent == sweep and seen["refs"] == sorted(blind_dirs)
    assert plot_command("pusher", tmp_path / "runs") == 0
    assert (sweep / "figures" / "robotics_mi_reward_pusher.png").stat().st_size > 0
    assert not (tmp_path / "runs" / "blind" / "figures").exists()
    experiment_figures(Spy, *figure_runs(completed_runs(tmp_path / "runs" / "blind", "pusher")), tmp_path / "figs2")
    assert seen["run"].parent == tmp_path / "runs" / "blind" and len(seen["refs"]) == 1


def test_an_mi_noise_control_is_its_own_figure_4_line_not_part_of_the_u_blind_reference(tmp_path, monkeypatch):
    """A u-blind run trained with the MI term on a finite budget (config.yaml mi.enabled, an arm with a
    finite eps: session 57's MI-noise control) is left out of blind_reference's u-blind line and drawn as a
    line of its own (blind_reference(..., control=True)), one per mi.term and mi.rollouts (session 58's
    posterior_kl control and session 59's 4x-rollout one are not averaged with the likelihood one); a u-blind run with the MI term off, or one without a
    readable config.yaml, stays the reference."""
    import matplotlib.axes

    from mipriv.plots.robotics import (blind_reference, control_group_of, mi_noise_control, mi_rollouts_of, mi_term_of,
                                       plot_mi_reward)

    sweep = tmp_path / "ant"
    for eps, reward, mi in ((0.001, 100.0, 0.004), (math.inf, 200.0, 0.6)):
        _member(sweep, eps, 0, reward, mi, episodes=False)
    runs = {}
    for name, mi_on, eps, reward in (("blind", False, math.inf, 180.0), ("control", True, 0.001, 150.0),
                                     ("blind_mi_inf", True, math.inf, 178.0), ("no_config", None, 0.001, 170.0),
                                     ("control_pkl", True, 0.001, 168.0), ("control_r4", True, 0.001, 162.0)):
        d = _member(tmp_path / name, eps, 0, reward, 0.0, episodes=False)
        res = json.loads((d / "results.json").read_text())
        arm = res["arms"][f"eps={eps:g}"]
        arm.update(observes_u=False, eps=[eps] * T)
        (d / "results.json").write_text(json.dumps(res))
        if mi_on is not None:
            eps_yaml = ".inf" if math.isinf(eps) else eps
            term = {"control_pkl": "  term: posterior_kl\n", "control_r4": "  rollouts: 4096\n"}.get(name, "")
            (d / "config.yaml").write_text(f"mi:\n  enabled: {str(mi_on).lower()}\n{term}arms:\n  a:\n    eps:\n    - {eps_yaml}\n")
        runs[name] = d
    assert [mi_noise_control(d) for d in runs.values()] == [False, True, False, False, True, True]
    assert [mi_term_of(d) for d in runs.values()] == ["likelihood"] * 4 + ["posterior_kl", "likelihood"]
    assert [mi_rollouts_of(d) for d in runs.values()] == [None] * 5 + [4096]
    assert [control_group_of(d) for d in runs.values()] == [None, ("likelihood", None), None, None,
                                                           ("posterior_kl", None), ("likelihood", 4096)]
    refs = list(runs.values())
    assert blind_reference(refs)["reward"] == pytest.approx((180.0 + 178.0 + 170.0) / 3)
    assert blind_reference(refs, control=True)["reward"] == pytest.approx((150.0 + 168.0 + 162.0) / 3)
    likelihood = blind_reference(refs, control=True, term="likelihood")
    assert likelihood["reward"] == pytest.approx(156.0) and likelihood["policies"] == 2
    assert blind_reference(refs, control=True, term="likelihood", rollouts=4096)["reward"] == 162.0
    assert blind_reference(refs, control=True, term="posterior_kl")["reward"] == 168.0
    assert blind_reference([runs["blind"]], control=True) is None
    from mipriv.cli import compose_config
    from mipriv.experiments.robotics import BLIND_NOTE, CONTROL_NOTE, paper_block

    # results.json's paper note, on the ant's own arms (unconstrained, and constrained at eps 0.01)
    note = lambda *o: paper_block({}, [], compose_config("ant", ["env.observe_u=false", *o])[0])["note"]
    assert note().endswith(CONTROL_NOTE) and note("mi.enabled=false").endswith(BLIND_NOTE)
    assert note("arms.constrained.eps=[inf]").endswith(BLIND_NOTE)  # no finite budget: lambda stays 0

    lines = []
    real = matplotlib.axes.Axes.axhline
    monkeypatch.setattr(matplotlib.axes.Axes, "axhline",
                        lambda self, y=0, *a, **k: (lines.append((y, k.get("label", ""))), real(self, y, *a, **k))[1])
    plot_mi_reward(sweep / "eps=0.001_seed=0", tmp_path / "figs", "ant", references=refs)
    labels = {label: y for y, label in lines}
    control = {label: y for label, y in labels.items() if "MI-noise control" in label}  # one per mi.term, mi.rollouts
    assert sorted(control.values()) == [150.0, 162.0, 168.0]
    assert [y for label, y in control.items() if "mi.term=posterior_kl" in label] == [168.0]
    assert [y for label, y in control.items() if "mi.rollouts=4096" in label] == [162.0]
    assert any(label.startswith("u-blind policy (mean of 3)") and y == pytest.approx(176.0) for label, y in labels.items())


def test_figure_4_adds_the_tighter_mi_bound_where_the_fresh_predictor_under_read(tmp_path, monkeypatch):
    """plots.robotics.tighter_bounds: per budget the mean over members of the larger of the fresh and the
    training predictor's readings (runner.tighter_mi_bound), drawn as a second series; a member without the training reading
    or with mi.term=posterior_kl (no bound) counting with its fresh reading; None (no second series) unless
    some member was under-read (session 55's eps 0.1 / 0.3 ant members)."""
    from mipriv.plots.robotics import tighter_bounds

    def member(eps, seed, fresh, training=None, term="likelihood"):
        d = _member(tmp_path / "ant", eps, seed, 100.0, fresh, episodes=False)
        res = json.loads((d / "results.json").read_text())
        if training is not None:
            res["arms"][f"eps={eps:g}"]["mi_per_t_training_predictor"] = [training] * T
        (d / "results.json").write_text(json.dumps(res))
        (d / "config.yaml").write_text(f"mi:\n  term: {term}\n")
        return d

    member(0.001, 0, 0.001, training=-0.005)
    member(0.1, 1, 0.03)  # no training reading: its fresh one
    under = member(0.1, 0, 0.03, training=0.09)
    assert tighter_bounds(*_by_eps(under)) == pytest.approx([0.001, 0.06])
    import matplotlib.axes

    drawn = []  # the labels of the lines Figure 4 draws
    plot = matplotlib.axes.Axes.plot
    monkeypatch.setattr(matplotlib.axes.Axes, "plot", lambda ax, *a, **k: drawn.append(k.get("label")) or plot(ax, *a, **k))
    assert "robotics_mi_reward_ant.png" in {p.name for p in plot_robotics(under, tmp_path / "figs", "ant")}
    assert "tighter bound: the larger of it and the training predictor's reading" in drawn
    (under / "config.yaml").write_text("mi:\n  term: posterior_kl\n")  # its score is no bound on the MI
    assert tighter_bounds(*_by_eps(under)) is None
