"""Reward against full-trajectory MI for a set of robotics runs, beside the two reference policies.

    python benchmarks/privacy_frontier.py --blind RUN [RUN ...] --free RUN [RUN ...] --runs RUN [RUN ...] \
        [--out FIG.png] [--json OUT.json]

``--blind``: u-blind runs (``env.observe_u=false``: MI 0 by construction); ``--free``: unconstrained
runs (u seen, no MI term); ``--runs``: the constrained runs to place. Each is a run directory (or a
sweep member) with results.json; a run's arms are taken one by one.

The chord from the blind policy (0, R_blind) to the unconstrained one (I_free, R_free) is reachable
without any MI term: draw a private coin c ~ Bernoulli(p) at the episode start and act as the
unconstrained policy if c = 1, as the blind one otherwise. Then I(a_{1:t}; u) <= I(a_{1:t}; u | c)
= p * I_free, and the reward is p * R_free + (1 - p) * R_blind. A constrained policy below the chord
earns less at its MI than that coin flip does; one above it found a better trade-off. The table
prints each run's margin over the chord at its MI (reward units; > 0: above).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for a source checkout
from mipriv.plots import run_observes_u  # noqa: E402  (the one test of a u-blind run)


def arms_of(run: Path) -> list[dict]:
    """[{"run", "arm", "reward", "mi", "iterations", "observes_u"}] of a run directory's arms."""
    res = json.loads((Path(run) / "results.json").read_text())
    training = res.get("training") if isinstance(res.get("training"), dict) else {}
    return [{"run": str(run), "arm": label, "reward": float(a["reward_mean"]), "mi": float(a["mi_mean"]),
             "iterations": training.get("iterations"), "observes_u": a.get("observes_u", True)}
            for label, a in res["arms"].items()]


def mean_point(rows: list[dict]) -> tuple[float, float]:
    return sum(r["mi"] for r in rows) / len(rows), sum(r["reward"] for r in rows) / len(rows)


def chord_margin(point: tuple[float, float], blind: tuple[float, float], free: tuple[float, float]) -> float:
    """Reward of ``point`` (mi, reward) minus the blind-to-unconstrained chord's at its MI (clipped to
    the chord's ends: an MI above the unconstrained one is measured against R_free, below 0 against R_blind)."""
    mi, reward = point
    frac = min(max(mi / free[0], 0.0), 1.0) if free[0] > 0 else 1.0
    return reward - (blind[1] + frac * (free[1] - blind[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--blind", nargs="+", required=True)
    p.add_argument("--free", nargs="+", required=True)
    p.add_argument("--runs", nargs="*", default=[])
    p.add_argument("--labels", nargs="*", default=None, help="a short name per --runs entry (default: the directory name)")
    p.add_argument("--out", default=None, help="figure path (.png; a .pdf beside it)")
    p.add_argument("--json", default=None)
    p.add_argument("--title", default="reward vs full-trajectory MI")
    args = p.parse_args(argv)
    labels = args.labels or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        print("privacy_frontier: give one --labels entry per --runs entry", file=sys.stderr)
        return 2
    try:
        blind_rows = [r for run in args.blind for r in arms_of(Path(run))]
        free_rows = [r for run in args.free for r in arms_of(Path(run))]
        runs = [(label, r) for run, label in zip(args.runs, labels) for r in arms_of(Path(run))]
        sighted = [run for run in args.blind if run_observes_u(Path(run))]
    except (OSError, KeyError, json.JSONDecodeError) as e:
        print(f"privacy_frontier: cannot read a run's results.json: {e}", file=sys.stderr)
        return 2
    if sighted:
        print(f"privacy_frontier: --blind run {sighted[0]} saw u (its arms lack observes_u: false)", file=sys.stderr)
        return 2
    blind, free = mean_point(blind_rows), mean_point(free_rows)
    rows = []
    print(f"blind (n={len(blind_rows)}): MI {blind[0]:.3f}, reward {blind[1]:.2f}; "
          f"unconstrained (n={len(free_rows)}): MI {free[0]:.3f}, reward {free[1]:.2f}")
    print(f"{'run':<48} {'iters':>5} {'full MI':>8} {'reward':>8} {'vs chord':>9}")
    for label, r in runs:
        m = chord_margin((r["mi"], r["reward"]), blind, free)
        rows.append({**r, "label": label, "chord_margin": m})
        print(f"{label[:48]:<48} {str(r['iterations'] or '-'):>5} {r['mi']:8.3f} {r['reward']:8.2f} {m:+9.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"blind": blind_rows, "free": free_rows, "runs": rows}, indent=1))
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        ax.plot([blind[0], free[0]], [blind[1], free[1]], color="gray", ls="--",
                label="coin flip: blind / unconstrained (no MI term)")
        ax.scatter(*zip(*[(r["mi"], r["reward"]) for r in blind_rows]), color="tab:purple", marker="s", label="u-blind")
        ax.scatter(*zip(*[(r["mi"], r["reward"]) for r in free_rows]), color="tab:red", marker="^", label="unconstrained")
        if rows:
            ax.scatter([r["mi"] for r in rows], [r["reward"] for r in rows], color="tab:blue", label="constrained (ours)")
            for r in rows:
                ax.annotate(r["label"], (r["mi"], r["reward"]), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.set_xlabel("full-trajectory MI, mean_t I(a_1:t; u_t) (nats)")
        ax.set_ylabel("episode reward")
        ax.set_title(args.title, fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        out = Path(args.out)
        fig.savefig(out, dpi=150)
        fig.savefig(out.with_suffix(".pdf"))
        plt.close(fig)
        print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
