"""How far each ball moves under a trained multi-pusher policy (issue 5's qualitative claim in
numbers: unconstrained, the arm pushes only the active ball; constrained, it moves both).

For every member of a pusher run or sweep, loads the policy from its checkpoint (or from the
run's last checkpoint when it stopped early), rolls out ``--episodes`` fresh episodes with the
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
    dirs = sorted(d for d in path.iterdir() if (d / "config.yaml").is_file() and (d / "checkpoint").is_dir())
    if not dirs:
        sys.exit(f"pusher_ball_motion: {path} holds no run with a checkpoint")
    return dirs


def motion(run_dir: Path, episodes: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from omegaconf import OmegaConf

    from mipriv.checkpoint import load_checkpoint
    from mipriv.config import typed_config
    from mipriv.experiments import load_experiment
    from mipriv.experiments.pusher import ball_motion
    from mipriv.runner import MemberSpec, checkpointed_part, env_fields, stack_members

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    if cfg.name != "pusher":
        sys.exit(f"pusher_ball_motion: {run_dir} is a {cfg.name!r} run, not pusher")
    cfg.ppo.num_envs = 8  # the template's env batch is not checkpointed (checkpoint_env=false) or is replaced
    _, algo = load_experiment(cfg.name).build(cfg)
    members = stack_members([MemberSpec("m", 0, [0.0], [0.01], None)], 1.0)
    fields = env_fields(algo, bool(cfg.checkpoint_env))
    template = checkpointed_part(jax.eval_shape(jax.vmap(algo.init), members), fields)
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
    state, iteration, _ = load_checkpoint(run_dir, template)
    params = jax.tree.map(lambda x: jnp.asarray(x[0]), state.policy_params)
    _, u, _, alive, pos, _ = jax.jit(lambda p, k: algo.episodes(p, k, episodes))(params, jax.random.PRNGKey(seed))
    return {"member": run_dir.name, "iteration": iteration, "alive_fraction": float(np.mean(alive)),
            **ball_motion(np.asarray(pos), np.asarray(u))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", type=Path)
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    rows = []
    for d in member_dirs(args.path):
        rows.append(motion(d, args.episodes, args.seed))
        print(json.dumps(rows[-1]), flush=True)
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
