"""Robotics figures (paper section 5.5 and appendix) from saved ``ant`` / ``pusher`` runs.

- ``robotics_mi_reward_EXP`` (Figure 4): full-trajectory MI (mean_t I(a_{1:t}; u_t), fresh
  predictor on held-out episodes) and reward per budget eps, from the members of a sweep
  (``mipriv sweep EXP --eps ...,inf``; the run given must be one of its members, as
  ``mipriv plot EXP --runs SWEEP_DIR`` picks), or from the arms of one run. For ant the
  "optimal private reward" line: the unconstrained policy's reward with its forward progress
  scaled by 1/sqrt(2) (moving diagonally at the same speed). With u-blind reference runs
  (``env.observe_u=false`` under the same ``--runs``): their measured reward (MI 0 by construction),
  the most a private policy can be expected to reach, and their measured MI (the estimator's floor).
  u-blind runs trained with the MI term on a finite budget (the MI-noise control) are not that
  reference: their mean reward is a line of its own, what the MI term's gradient costs apart from privacy.
- ``EXP_qualitative`` (Figure 3): ant, top-down torso paths coloured by u; pusher, the two
  balls' paths (active ball solid) and the fingertip, unconstrained vs the tightest budget.
- ``grad_norm_horizon_EXP`` (appendix "Control of Variance"): the MI-term gradient norm during
  training for the horizons k of ``mi.grad_norm_ks`` (metrics ``mi_grad_norm_kK``), log scale.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from mipriv.plots import figure_inputs, run_evaluation, save_figure


def sweep_members(results: dict, run_dir: Path | None = None) -> list[tuple[float, str, dict, Path]]:
    """(eps, label, arm, member dir) of every completed member of the run's sweep, or of the run's
    own arms when it is no sweep member (eps = inf for fixed-multiplier arms)."""
    if "sweep" not in results:
        return [(math.inf if not arm.get("eps") else float(arm["eps"][0]), label, arm, Path(run_dir or "."))
                for label, arm in results["arms"].items()]
    root = Path(results["sweep"]["root"])
    if not root.exists() and run_dir is not None:  # a moved sweep directory: the run's siblings
        root = Path(run_dir).parent
    out = []
    for member in sorted(root.glob("eps=*")):
        try:
            res = json.loads((member / "results.json").read_text())
            status = json.loads((member / "status.json").read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if status.get("state") == "completed":
            out += [(float(res["sweep"]["eps"]), label, arm, member) for label, arm in res["arms"].items()]
    return out


def _label_of(eps: float) -> str:
    return "unconstr." if math.isinf(eps) else f"{eps:g}"


def _forward_return(evaluation: dict) -> float | None:
    vals = [v["traj::forward"].sum(1).mean() for v in evaluation.values() if "traj::forward" in v]
    return float(np.mean(vals)) if vals else None


def optimal_private_reward(run_dir: Path, label: str, reward_mean: float | None = None) -> float | None:
    """Ant: reward - (1 - 1/sqrt 2) * forward progress of the unconstrained policy (its episodes;
    None without them). ``reward_mean``: the arm's, when the caller holds it (else read from results.json)."""
    ev = (run_evaluation(run_dir, required=False) or {}).get(label)
    if ev is None:
        return None
    fwd = _forward_return(ev)
    if fwd is None:
        return None
    if reward_mean is None:
        reward_mean = json.loads((Path(run_dir) / "results.json").read_text())["arms"][label]["reward_mean"]
    return float(reward_mean - (1.0 - 1.0 / math.sqrt(2.0)) * fwd)


def _seed_of(member_dir: Path):
    try:
        return json.loads((Path(member_dir) / "results.json").read_text()).get("sweep", {}).get("seed")
    except (OSError, json.JSONDecodeError):
        return None


def private_reward_lines(by_eps: dict, order: list) -> list[dict]:
    """Ant's optimal-private-reward reference(s) for Figure 4 ({eps: [(label, arm, member dir)]}).
    Every unconstrained member has its episodes: one line, their mean ({"seed": None, "value",
    "members"}). Only some: one line per such member's seed, with that seed's own rewards by budget
    ({"seed", "value", "index", "rewards": [(x position, reward)]}), so that a line is only set beside
    the seed it was measured on, not beside a mean over seeds whose reference is unknown. None: []."""
    free = by_eps.get(math.inf, [])
    found = [(mdir, o) for label, arm, mdir in free
             if (o := optimal_private_reward(mdir, label, arm["reward_mean"])) is not None]
    if not found:
        return []
    if len(found) == len(free):
        return [{"seed": None, "value": float(np.mean([o for _, o in found])), "members": len(found)}]
    seed_of = {md: _seed_of(md) for e in order for _, _, md in by_eps[e]}  # each member's results.json read once
    lines = []
    for i, (mdir, value) in enumerate(found):
        seed = seed_of[mdir]
        rewards = [(j, a["reward_mean"]) for j, e in enumerate(order) for _, a, md in by_eps[e] if seed_of[md] == seed]
        lines.append({"seed": seed, "value": value, "index": i, "rewards": rewards})
    return lines


def _config_value(run_dir: Path, read, default):
    """``read`` of the run's config.yaml; ``default`` where it is missing or malformed (no claim then)."""
    from omegaconf import OmegaConf

    try:
        return read(OmegaConf.load(Path(run_dir) / "config.yaml"))
    except Exception:
        return default


def _config_says(run_dir: Path, predicate) -> bool:
    """``predicate`` of the run's config.yaml; False where it is missing or malformed (no claim then)."""
    return bool(_config_value(run_dir, predicate, False))


def _mi_term(cfg) -> str:
    return str(cfg.mi.get("term", "likelihood"))


def _mi_rollouts(cfg) -> int | None:
    value = cfg.mi.get("rollouts", None)
    return None if value is None else int(value)


def mi_term_of(run_dir: Path) -> str:
    """The run's ``mi.term`` (config.yaml; 'likelihood', Algorithm 3's score, where it is not said)."""
    return _config_value(run_dir, _mi_term, "likelihood")


def mi_rollouts_of(run_dir: Path) -> int | None:
    """The run's ``mi.rollouts`` (config.yaml; None where it is not said)."""
    return _config_value(run_dir, _mi_rollouts, None)


def control_group_of(run_dir: Path) -> tuple[str, int | None] | None:
    """(``mi.term``, ``mi.rollouts``) of an MI-noise control (:func:`mi_noise_control`), None for any other
    run, from one read of its config.yaml: Figure 4 draws one control line per group."""
    from mipriv.experiments.robotics import mi_noise_control as trains_with_the_mi_term

    return _config_value(run_dir, lambda cfg: (_mi_term(cfg), _mi_rollouts(cfg)) if trains_with_the_mi_term(cfg) else None,
                         None)


def mi_noise_control(run_dir: Path) -> bool:
    """Whether a u-blind run (``env.observe_u=false``) trained with the MI term on a finite budget
    (:func:`mipriv.experiments.robotics.mi_noise_control` of its config.yaml): the MI-noise control, whose
    MI is 0 by construction and whose reward is what the MI term's gradient costs apart from privacy
    (RESULTS.md, session 57), not the u-blind reference. False where its config.yaml cannot be read."""
    from mipriv.experiments.robotics import mi_noise_control as trains_with_the_mi_term

    return _config_says(run_dir, trains_with_the_mi_term)


def blind_reference(references, control: bool = False, term: str | None = None,
                    rollouts: int | None = None) -> dict | None:
    """Mean reward / full-trajectory MI over the arms of u-blind reference runs (``env.observe_u=false``;
    each arm a trained policy: one per seed), or None without any. ``control``: over the MI-noise controls
    among them instead (:func:`mi_noise_control`), which the u-blind reference leaves out; ``term``: only
    the controls trained with that ``mi.term`` (:func:`mi_term_of`): the likelihood score's gradient cost a
    u-blind ant 18 reward where posterior_kl's cost none (RESULTS.md, session 58), so the two are not
    averaged into one line; ``rollouts``: only those with that ``mi.rollouts`` (:func:`mi_rollouts_of`):
    4x the rollouts took most of the likelihood control's cost away (session 59)."""
    references = [r for r in references if mi_noise_control(r) == control]
    if term is not None:
        references = [r for r in references if mi_term_of(r) == term]
    if rollouts is not None:
        references = [r for r in references if mi_rollouts_of(r) == rollouts]
    return reference_mean(references)


def reference_mean(references) -> dict | None:
    """:func:`blind_reference`'s mean over the arms of these runs, whichever they are (their results.json)."""
    results = [json.loads((Path(r) / "results.json").read_text()) for r in references]
    arms = [arm for res in results for arm in res["arms"].values()]
    if not arms:
        return None
    iterations = sorted({trained_iterations(res["training"]) for res in results if res.get("training")})
    return {"reward": float(np.mean([a["reward_mean"] for a in arms])), "mi": float(np.mean([a["mi_mean"] for a in arms])),
            "policies": len(arms), "iterations": iterations}


def _reads_a_bound(member_dir: Path) -> bool:
    """:func:`runner.training_reads_a_bound` of the member's config.yaml; False where it cannot be read."""
    from mipriv.runner import training_reads_a_bound

    return _config_says(member_dir, training_reads_a_bound)


def tighter_bounds(by_eps: dict, order: list) -> list[float] | None:
    """Figure 4's second MI series, per budget the mean over members of :func:`runner.tighter_mi_bound`
    (a member without it, or whose reading is no bound, counts with its fresh reading); None unless
    the fresh predictor under-read at least one member (:func:`runner.under_read`): otherwise the two
    series differ by less than that margin, and one is drawn."""
    from mipriv.runner import tighter_mi_bound, under_read

    bounds, under = [], False
    for e in order:
        values = []
        for _, arm, mdir in by_eps[e]:
            b = tighter_mi_bound(arm) if arm.get("observes_u", True) and _reads_a_bound(mdir) else None
            under = under or (b is not None and bool(under_read(arm)))
            values.append(arm["mi_mean"] if b is None else b)
        bounds.append(float(np.mean(values)))
    return bounds if under else None


def trained_iterations(training: dict) -> int:
    """The PPO iterations a policy has had in all: results.json ``training``'s own, plus those of the
    run it started from (``train.init_from``: ``training["init_from"]["trained_iterations"]``, which counts
    a chain of warm starts; runs from before session 56 record only the source's ``"iteration"``)."""
    from mipriv.runner import start_iterations

    return int(training["iterations"]) + start_iterations(training.get("init_from"))


def members_iterations(members) -> list[int]:
    """The distinct :func:`trained_iterations` of ``members``' directories (sweep_members' tuples), sorted."""
    found = set()
    for *_, mdir in members:
        try:
            training = json.loads((Path(mdir) / "results.json").read_text()).get("training")
        except (OSError, ValueError):
            continue
        if training and training.get("iterations") is not None:
            found.add(trained_iterations(training))
    return sorted(found)


def iterations_text(iterations: list) -> str:
    """", 305 iterations" / ", 300-600 iterations" for a legend; "" when unknown."""
    if not iterations:
        return ""
    span = f"{iterations[0]}" if len(iterations) == 1 else f"{iterations[0]}-{iterations[-1]}"
    return f", {span} iterations"


def plot_mi_reward(run_dir: Path, out_dir: Path, experiment: str, references=()) -> list[Path]:
    plt, results, _ = figure_inputs(run_dir, out_dir, evaluation=False)
    members = sweep_members(results, Path(run_dir))
    by_eps: dict = {}
    for eps, label, arm, mdir in members:
        by_eps.setdefault(eps, []).append((label, arm, mdir))
    order = sorted(by_eps)
    x = np.arange(len(order))
    stat = lambda e, key, f: f([a[key] for _, a, _ in by_eps[e]])
    # legends in a row of their own under the plots (inside, the lines covered the points; under the
    # axes by an offset, they met the two-line ticks and the axis labels)
    fig, grid = plt.subplots(2, 2, figsize=(9, 5.2), gridspec_kw={"height_ratios": [3.5, 1]})
    axes, legend_axes = grid[0], grid[1]
    tighter = tighter_bounds(by_eps, order)
    axes[0].errorbar(x, [stat(e, "mi_mean", np.mean) for e in order], yerr=[stat(e, "mi_mean", np.std) for e in order],
                     marker="o", capsize=3, label=None if tighter is None else "fresh predictor's held-out bound")
    if tighter is not None:  # the fresh predictor under-read some policy (runner.under_read)
        axes[0].plot(x, tighter, marker="s", ls="--", color="tab:red",
                     label="tighter bound: the larger of it and the training predictor's reading")
    axes[0].axhline(0.0, color="gray", lw=0.8)
    axes[0].set_ylabel("full-trajectory MI (nats)\nmean_t I(a_1:t; u_t)")
    axes[1].errorbar(x, [stat(e, "reward_mean", np.mean) for e in order],
                     yerr=[stat(e, "reward_mean", np.std) for e in order], marker="o", capsize=3, color="tab:orange",
                     label="reward" + (" (mean, std over seeds)" if max((len(v) for v in by_eps.values()), default=0) > 1 else "")
                     + iterations_text(members_iterations(members)))
    axes[1].set_ylabel("episode reward")
    if experiment == "ant":
        for ref in private_reward_lines(by_eps, order):
            color = "tab:green" if ref["seed"] is None else f"C{2 + ref['index']}"
            if ref["seed"] is None:
                axes[1].axhline(ref["value"], color=color, ls="--", label="optimal private reward" + (
                    f" (mean of {ref['members']} seeds)" if ref["members"] > 1 else ""))
                continue
            axes[1].axhline(ref["value"], color=color, ls="--", label=f"optimal private reward, seed {ref['seed']}")
            axes[1].plot(*zip(*ref["rewards"]), color=color, ls=":", marker=".", label=f"reward, seed {ref['seed']}")
    # the MI-noise controls by (mi.term, mi.rollouts): each config.yaml read once
    control_groups = {r: g for r in references if (g := control_group_of(r)) is not None}
    blind = reference_mean([r for r in references if r not in control_groups])
    if blind is not None:
        n = f" (mean of {blind['policies']})" if blind["policies"] > 1 else ""
        # compare at like lengths (a warm start's iterations count): a blind run trained longer earns more
        trained = iterations_text(blind["iterations"])
        axes[1].axhline(blind["reward"], color="tab:purple", ls="-.",
                        label=f"u-blind policy{n}{trained}: MI 0 by construction")
        axes[0].axhline(blind["mi"], color="tab:purple", ls="-.", label=f"u-blind policy{n}, as measured (floor)")
    groups = sorted(set(control_groups.values()), key=lambda g: (g[0] != "likelihood", g[0], g[1] or 0))
    several_rollouts = len({r for _, r in groups}) > 1  # then each line says its mi.rollouts
    styles = [("tab:gray", ":"), ("tab:brown", (0, (1, 3))), ("tab:olive", (0, (3, 1, 1, 1))), ("tab:pink", (0, (5, 2)))]
    for i, (term, rollouts) in enumerate(groups):  # the u-blind policy trained with the MI term on: its gradient's cost
        control = reference_mean([r for r, g in control_groups.items() if g == (term, rollouts)])
        n = f" (mean of {control['policies']})" if control["policies"] > 1 else ""
        said = ("" if term == "likelihood" else f", mi.term={term}") + (
            f", mi.rollouts={rollouts}" if several_rollouts and rollouts is not None else "")
        color, ls = styles[i % len(styles)]
        axes[1].axhline(control["reward"], color=color, ls=ls,
                        label=f"u-blind, MI term on (MI-noise control{said}){n}{iterations_text(control['iterations'])}")
    for ax, lax in zip(axes, legend_axes):
        lax.axis("off")
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            lax.legend(handles, labels, fontsize=7, loc="upper center", frameon=False, ncol=1 if len(handles) <= 6 else 2)
    counts = [len(by_eps[e]) for e in order]
    for ax in axes:  # where budgets hold different numbers of policies, each tick says how many
        ax.set_xticks(x, [_label_of(e) + (f"\n(n={c})" if len(set(counts)) > 1 else "") for e, c in zip(order, counts)])
        ax.set_xlabel("truncated MI budget eps")
    fig.suptitle(f"{experiment}: full-trajectory MI and reward vs budget (Figure 4)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_dir, f"robotics_mi_reward_{experiment}")


def _paths(member_dir: Path) -> dict | None:
    """{label: (paths [E, T, P], u [E])} of a member's evaluation episodes (None without them)."""
    ev = run_evaluation(member_dir, required=False)
    if ev is None:
        return None
    out = {}
    for label, seeds in ev.items():  # arms whose every seed logged its paths and u
        if all("traj::x" in v and "traj::u" in v for v in seeds.values()):
            out[label] = (np.concatenate([v["traj::x"] for v in seeds.values()]),
                          np.concatenate([v["traj::u"][:, 0] for v in seeds.values()]))
    return out


def plot_qualitative(run_dir: Path, out_dir: Path, experiment: str) -> list[Path]:
    plt, results, _ = figure_inputs(run_dir, out_dir, evaluation=False)
    members = sweep_members(results, Path(run_dir))
    finite = sorted(e for e, _, _, _ in members if not math.isinf(e))
    panels = []  # (title, paths [E, T, P], u [E]): unconstrained, then the tightest budget
    loaded: dict = {}  # member dir -> _paths (a non-sweep run's arms share one evaluation.npz)
    for want in [math.inf] + finite[:1]:
        for eps, label, arm, mdir in members:  # the first member of that budget with its episodes
            if eps == want and mdir not in loaded:
                loaded[mdir] = _paths(mdir)
            paths = loaded[mdir] if eps == want else None
            if paths is not None and label in paths:
                x, u = paths[label]
                title = f"{label} (eps {_label_of(eps)})" + ("" if arm.get("observes_u", True) else ", u-blind (env.observe_u=false)")
                if experiment == "pusher":  # the claim in numbers: does the inactive ball move too?
                    from mipriv.experiments.pusher import ball_motion

                    m = ball_motion(x, u)
                    if m["episodes"]:
                        title += f"\nball path: active {m['active_path_m']:.3f} m, inactive {m['inactive_path_m']:.3f} m"
                panels.append((title, x, u))
                break
        else:  # (budgets the run does not have are not mentioned)
            if any(eps == want for eps, _, _, _ in members):
                print(f"{experiment}_qualitative: no panel for eps {_label_of(want)} (no member of it has its logged "
                      "evaluation episodes, evaluation.npz)", file=sys.stderr)
    if not panels:
        print(f"{experiment}_qualitative: not drawn", file=sys.stderr)
        return []
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 4), squeeze=False)
    colors = {0: "tab:blue", 1: "tab:orange"}
    for ax, (title, x, u) in zip(axes[0], panels):
        for e in range(x.shape[0]):
            c = colors[int(u[e])]
            if experiment == "ant":
                ax.plot(x[e, :, 0], x[e, :, 1], color=c, alpha=0.6, lw=1)
            else:  # pusher: balls 0/1 (active solid, inactive dotted), fingertip thin gray
                for b in (0, 1):
                    ls = "-" if b == int(u[e]) else ":"
                    ax.plot(x[e, :, 2 * b], x[e, :, 2 * b + 1], color=colors[b], ls=ls, alpha=0.7, lw=1)
                ax.plot(x[e, :, 4], x[e, :, 5], color="gray", alpha=0.3, lw=0.6)
        if experiment == "ant":
            ax.plot([], [], color=colors[1], label="u=1 (reward along x)")
            ax.plot([], [], color=colors[0], label="u=0 (reward along y)")
            ax.set_xlabel("torso x")
            ax.set_ylabel("torso y")
            ax.set_aspect("equal", adjustable="datalim")
        else:
            from mipriv.envs.robotics import MultiPusher

            ax.plot([], [], color="k", ls="-", label="active ball")
            ax.plot([], [], color="k", ls=":", label="inactive ball")
            ax.plot([MultiPusher.GOAL_XY[0]], [MultiPusher.GOAL_XY[1]], marker="*", color="red", ms=12, ls="", label="goal")
            ax.set_xlabel("x")
            ax.set_ylabel("y")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out_dir, f"{experiment}_qualitative")


def plot_grad_norm(run_dir: Path, out_dir: Path, experiment: str) -> list[Path]:
    from mipriv.loggers import read_metric_rows

    rows = read_metric_rows(Path(run_dir) / "metrics.csv")
    cols = sorted({k for r in rows for k in r if k.startswith("mi_grad_norm_k")}, key=lambda c: int(c[len("mi_grad_norm_k"):]))
    if not cols:
        return []
    plt, _, _ = figure_inputs(run_dir, out_dir, evaluation=False)
    arms = sorted({r["arm"] for r in rows if any(c in r for c in cols)})
    fig, axes = plt.subplots(1, len(arms), figsize=(5.5 * len(arms), 3.5), squeeze=False, sharey=True)
    for ax, arm in zip(axes[0], arms):
        arm_rows = [r for r in rows if r["arm"] == arm]
        for c in cols:  # mean over seeds per iteration
            its = sorted({r["iteration"] for r in arm_rows if c in r})
            vals = [np.mean([r[c] for r in arm_rows if r["iteration"] == i and c in r]) for i in its]
            ax.plot(its, vals, label=f"k = {c[len('mi_grad_norm_k'):]}")
        ax.set_yscale("log")
        ax.set_xlabel("PPO iteration")
        ax.set_title(f"{experiment}, {arm}: MI-term gradient norm vs horizon k", fontsize=9)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("norm of d I_k / d phi")
    fig.tight_layout()
    return save_figure(fig, out_dir, f"grad_norm_horizon_{experiment}")


def plot_robotics(run_dir: Path, out_dir: Path, experiment: str, references=()) -> list[Path]:
    """Figure 4, the qualitative figure and the gradient-norm figure of ``run_dir`` (a sweep member or
    a run); ``references``: u-blind reference runs for Figure 4's line (:func:`blind_reference`)."""
    return [*plot_mi_reward(run_dir, out_dir, experiment, references), *plot_qualitative(run_dir, out_dir, experiment),
            *plot_grad_norm(run_dir, out_dir, experiment)]
