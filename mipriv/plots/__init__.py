"""Paper figures regenerated from saved runs (``mipriv plot``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mipriv.errors import UserError

FIGURE_DIR = "figures"


def figure_inputs(run_dir: Path, out_dir: Path, evaluation: bool = True):
    """(pyplot, results.json, evaluation.npz by arm/seed) for a figure of a run; out_dir made.
    ``evaluation=False``: the figure reads no episodes, and None stands for them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    results = json.loads((Path(run_dir) / "results.json").read_text())
    return plt, results, run_evaluation(run_dir) if evaluation else None


def run_evaluation(run_dir: Path, required: bool = True) -> dict | None:
    """The run's evaluation.npz by arm/seed; if it is missing (a run copied without its episodes),
    a UserError, or None where ``required`` is false."""
    from mipriv.runner import load_evaluation

    if not (Path(run_dir) / "evaluation.npz").is_file():
        if required:
            raise UserError(f"{run_dir} has no evaluation.npz (its evaluation episodes), which this figure reads")
        return None
    return load_evaluation(run_dir)


def save_figure(fig, out_dir: Path, stem: str) -> list[Path]:
    """Write the figure as STEM.png and STEM.pdf; close it."""
    import matplotlib.pyplot as plt

    paths = [Path(out_dir) / f"{stem}.png", Path(out_dir) / f"{stem}.pdf"]
    for p in paths:
        fig.savefig(p, dpi=150)
    plt.close(fig)
    return paths


def completed_runs(root: Path, experiment: str | None = None) -> list[Path]:
    """Completed run directories under ``root`` (or ``root`` itself), newest first; evaluations of a
    run's earlier policy snapshot (``mipriv evaluate RUN --at``) are not runs of their own."""
    root = Path(root)
    if not root.exists():
        raise UserError(f"--runs {root} does not exist")
    candidates = [root] if (root / "results.json").exists() else [p.parent for p in root.rglob("results.json")]
    runs = []
    for run in candidates:
        try:
            status = json.loads((run / "status.json").read_text())
            results = json.loads((run / "results.json").read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if status.get("state") != "completed" or results.get("snapshot"):  # an earlier policy's evaluation
            continue
        if experiment is not None and results.get("experiment") != experiment:
            continue
        runs.append(run)
    return sorted(runs, key=lambda p: (p / "results.json").stat().st_mtime, reverse=True)


def run_observes_u(run_dir: Path) -> bool:
    """False for a u-blind reference run (``env.observe_u=false``: every arm's results.json entry says
    ``observes_u: false``); True otherwise, runs from before that key included."""
    arms = json.loads((Path(run_dir) / "results.json").read_text()).get("arms", {})
    return not arms or any(arm.get("observes_u", True) for arm in arms.values())


def figure_runs(found: list[Path]) -> tuple[Path, list[Path]]:
    """(subject, references) of an experiment's completed runs ``found`` (newest first): the subject,
    which the figures are drawn from, is the newest run that saw u (a u-blind reference run only when
    there is nothing else); the references are the other u-blind runs (Figure 4's u-blind line)."""
    blind = [r for r in found if not run_observes_u(r)]
    subject = next((r for r in found if r not in blind), found[0])
    return subject, [r for r in blind if r != subject]


def experiment_figures(module, subject: Path, references: list[Path], out: Path) -> list[Path]:
    """The experiment's figures of ``subject``, with ``references`` (:func:`figure_runs`) for the
    experiments whose ``figures`` take them (ant, pusher)."""
    import inspect

    if "references" in inspect.signature(module.figures).parameters:
        return module.figures(subject, out, references=references)
    return module.figures(subject, out)


# Every figure of the paper: (file stem, experiment, what it shows)
FIGURES = [
    ("vpn_trajectories", "vpn", "VPN: q(a_t|u) per timestep and I(a_t;u_t), lambda=0 vs lambda=1 (appendix)"),
    ("dpql_actions", "dpql-compare", "Figure 1: action distributions, ours vs DPQL sigma=0.1 / 5.0"),
    ("mirl_actions", "mirl-compare", "Section 5.3: action distributions, ours vs MIRL beta=0.1 (no paper figure)"),
    ("particle_trajectories", "particle", "Figure 2: particle trajectories with 1-sigma ellipses and per-t MI"),
    ("customer_timesteps", "customer", "Appendix: customer service per-timestep panels for three lambda vectors"),
    ("customer_model_free", "customer", "Appendix: customer service, model-free estimator trajectories"),
    ("snap_income", "snap", "Appendix: SNAP final income distributions by group and I(a_t;u)"),
    ("pusher_qualitative", "pusher", "Figure 3: multi-pusher ball paths, unconstrained vs constrained"),
    ("ant_qualitative", "ant", "Figure 3: turning-ant torso paths by u"),
    ("robotics_mi_reward_pusher", "pusher", "Figure 4 (left): multi-pusher full-trajectory MI and reward vs eps"),
    ("robotics_mi_reward_ant", "ant", "Figure 4 (right): turning-ant full-trajectory MI and reward vs eps"),
    ("grad_norm_horizon_ant", "ant", "Appendix: MI-term gradient norm during training for several truncation horizons k"),
]


def plot_command(experiment: str | None, runs: Path) -> int:
    from mipriv.experiments import EXPERIMENTS, load_experiment

    if experiment is not None:  # one experiment's figures, into its newest run's figures/
        module = load_experiment(experiment)
        found = completed_runs(runs, module.NAME)
        if not found:
            raise UserError(f"no completed {experiment} run under {runs}; make one with `mipriv run {experiment}`")
        # a sweep's figures (they draw on all its members) go to SWEEP/figures, not into one member
        subject, references = figure_runs(found)
        sweep_root = next((d for d in (Path(runs), subject.parent) if (d / "sweep.json").is_file()), None)
        out = (sweep_root or subject) / FIGURE_DIR
        for p in experiment_figures(module, subject, references, out):
            print(p)
        return 0
    # every figure, from the newest runs, into one folder with an index page
    out = Path(runs) / FIGURE_DIR
    out.mkdir(parents=True, exist_ok=True)
    made, sources = set(), {}
    for name, info in EXPERIMENTS.items():
        if not info.implemented:
            continue
        found = completed_runs(runs, name)
        if found:
            module = load_experiment(name)
            subject, references = figure_runs(found)
            for p in experiment_figures(module, subject, references, out):
                made.add(Path(p).stem)
                print(p)
            sources[name] = subject
    lines = ["# mipriv figures", "", f"Regenerated by `mipriv plot --runs {runs}` from the newest completed runs.", ""]
    for stem, exp, what in FIGURES:
        lines.append(f"## {stem}: {what}")
        if stem in made:
            lines += [f"From `{sources[exp]}`.", "", f"![{stem}]({stem}.png)  ([pdf]({stem}.pdf))", ""]
        else:
            info = EXPERIMENTS[exp]
            how = (f"`mipriv run {exp} && mipriv plot`" if info.implemented
                   else f"`mipriv run {exp} && mipriv plot` once {exp} exists ({info.planned_in})")
            lines += [f"**missing**: no completed {exp} run. Make it with {how}.", ""]
    (out / "index.md").write_text("\n".join(lines))
    print(out / "index.md")
    missing = [stem for stem, _, _ in FIGURES if stem not in made]
    print(f"mipriv: {len(made)} figure(s) written, {len(missing)} missing (listed in {out / 'index.md'})", file=sys.stderr)
    return 0
