"""Full-trajectory MI I(a_1:t; u_t) against t for every arm of one or more robotics runs (results.json's
``mi_per_t``: a fresh predictor fit on held-out evaluation rollouts), one line per run and arm. Where
in the episode a constrained policy gives u away (a truncated-MI budget over k steps lets it leak
late in the episode, paper section 5.5).

    python benchmarks/plot_mi_per_t.py RUN_DIR [RUN_DIR ...] --out FIGURE.png [--labels A,B]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--labels", default=None, help="comma-separated, one per run (default: the run directory names)")
    args = ap.parse_args(argv)
    labels = args.labels.split(",") if args.labels else [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        sys.exit(f"plot_mi_per_t: {len(labels)} labels for {len(args.runs)} runs")
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for run, label in zip(args.runs, labels):
        try:
            arms = json.loads((run / "results.json").read_text())["arms"]
        except (OSError, ValueError, KeyError) as e:
            sys.exit(f"plot_mi_per_t: {run}/results.json cannot be read ({type(e).__name__})")
        for name, arm in arms.items():
            mi = arm["mi_per_t"]
            ax.plot(range(1, len(mi) + 1), mi, label=f"{label}: {name} (mean {sum(mi) / len(mi):.3f})")
    ax.set_xlabel("t")
    ax.set_ylabel("I(a_1:t; u_t) (nats, held-out predictor)")
    ax.axhline(0.6931, color="grey", lw=0.8, ls=":")
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=150)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
