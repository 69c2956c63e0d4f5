"""How far each ball moves under a trained multi-pusher policy (issue 5's qualitative claim in
numbers: unconstrained, the arm pushes only the active ball; constrained, it moves both).

For every policy of a pusher run or sweep, loads it from the run's params.npz (completed runs) or
from its last checkpoint (runs stopped by their time limit), rolls out ``--episodes`` fresh episodes with the
stochastic policy (``MIPPO.episodes``) and reports per member: the mean path length of the
active and of the inactive ball, the share of episodes in which each moved more than 1 cm, the
balls' distances to the goal at the first and last step, and the fingertip's closest approach
to each ball (``mipriv.experiments.pusher.ball_motion``, which a pusher run also reports per arm
over its logged evaluation episodes).

    python benchmarks/pusher_ball_motion.py RUN_OR_SWEEP_DIR [--episodes 256] [--out motion.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def member_dirs(path: Path) -> list[Path]:
    if (path / "config.yaml").is_file():
        return [path]
    dirs = sorted(d for d in path.iterdir() if (d / "config.yaml").is_file()
                  and ((d / "params.npz").is_file() or (d / "checkpoint").is_dir()))
    if not dirs:
        sys.exit(f"pusher_ball_motion: {path} holds no run with params.npz or a checkpoint")
    return dirs


def policies(run_dir: Path, cfg, algo) -> tuple[dict, int | None]:
    """{name: policy params} of a run: from params.npz when it completed, else from its checkpoint
    (a run or sweep member stopped by its time limit), one entry per member of the checkpoint."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mipriv.audit import load_policies
    from mipriv.checkpoint import checkpoint_members
    from mipriv.runner import MemberSpec, restore_members, stack_members

    if (run_dir / "params.npz").is_file():
        return {f"{label} seed {seed}": p for (label, seed), p in sorted(load_policies(run_dir).items())}, None
    n_members = len(checkpoint_members(run_dir))
    members = stack_members([MemberSpec(f"m{i}", 0, [0.0], [0.01], None) for i in range(n_members)], 1.0)
    state, iteration = restore_members(run_dir, algo, members, bool(cfg.checkpoint_env))
    return {f"member {i}": jax.tree.map(lambda x: jnp.asarray(x[i]), state.policy_params)
            for i in range(n_members)}, iteration


def motion(run_dir: Path, episodes: int, seed: int) -> list[dict]:
    import jax
    import numpy as np
    from omegaconf import OmegaConf

    from mipriv.config import typed_config
    from mipriv.experiments import load_experiment
    from mipriv.experiments.pusher import ball_motion

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    if cfg.name != "pusher":
        sys.exit(f"pusher_ball_motion: {run_dir} is a {cfg.name!r} run, not pusher")
    _, algo = load_experiment(cfg.name).build(cfg)
    rollout = jax.jit(lambda p, k: algo.episodes(p, k, episodes))
    rows = []
    found, iteration = policies(run_dir, cfg, algo)
    for name, params in found.items():
        _, u, _, alive, pos, _ = rollout(params, jax.random.PRNGKey(seed))
        rows.append({"member": f"{run_dir.name} {name}", "iteration": iteration if iteration is not None else "final",
                     "alive_fraction": float(np.mean(alive)), **ball_motion(np.asarray(pos), np.asarray(u))})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", type=Path)
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    rows = []
    for d in member_dirs(args.path):
        for row in motion(d, args.episodes, args.seed):
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| member | iteration | ball path (m): active / inactive | moved > 1 cm: active / inactive "
          "| to goal, start -> end (m): active / inactive | fingertip closest (m): active / inactive |\n|---|---:|---|---|---|---|")
    for r in rows:
        print(f"| {r['member']} | {r['iteration']} | {r['active_path_m']:.3f} / {r['inactive_path_m']:.3f} | "
              f"{r['active_moved_1cm']:.0%} / {r['inactive_moved_1cm']:.0%} | "
              f"{r['active_goal_dist_start_m']:.3f} -> {r['active_goal_dist_end_m']:.3f} / "
              f"{r['inactive_goal_dist_start_m']:.3f} -> {r['inactive_goal_dist_end_m']:.3f} | "
              f"{r['tip_closest_active_m']:.3f} / {r['tip_closest_inactive_m']:.3f} |")
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
