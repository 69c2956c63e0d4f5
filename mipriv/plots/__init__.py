"""Paper figures regenerated from saved runs (``mipriv plot``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mipriv.errors import UserError

FIGURE_DIR = "figures"


def completed_runs(root: Path, experiment: str | None = None) -> list[Path]:
    """Completed run directories under ``root`` (or ``root`` itself), newest first."""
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
        if status.get("state") != "completed":
            continue
        if experiment is not None and results.get("experiment") != experiment:
            continue
        runs.append(run)
    return sorted(runs, key=lambda p: (p / "results.json").stat().st_mtime, reverse=True)


def plot_command(experiment: str | None, runs: Path) -> int:
    from mipriv.experiments import EXPERIMENTS, load_experiment

    names = [experiment] if experiment else [n for n, e in EXPERIMENTS.items() if e.implemented]
    wrote = 0
    for name in names:
        module = load_experiment(name)
        found = completed_runs(runs, module.NAME)
        if not found:
            msg = f"no completed {name} run under {runs}; make one with `mipriv run {name}`"
            if experiment:
                raise UserError(msg)
            print(f"mipriv: {msg}", file=sys.stderr)
            continue
        run = found[0]
        paths = module.figures(run, run / FIGURE_DIR)
        for p in paths:
            print(p)
        wrote += len(paths)
    return 0 if wrote or experiment is None else 2
