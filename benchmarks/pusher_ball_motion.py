"""How far each ball moves under a trained multi-pusher policy (issue 5's qualitative claim in
numbers: unconstrained, the arm pushes only the active ball; constrained, it moves both).

For every member of a pusher run or sweep, loads the policy from its checkpoint (or from the
run's last checkpoint when it stopped early), rolls out ``--episodes`` fresh episodes with the
stochastic policy (``MIPPO.episodes``) and reports per member: the mean path length of the
active and of the inactive ball, the share of episodes in which each moved more than 1 cm, the
active ball's final distance to the goal against its start, and the fingertip's closest approach
to each ball.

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
    u, pos, alive = np.asarray(u), np.asarray(pos), np.asarray(alive)  # pos [n, T, 6]: ball 0, ball 1, fingertip
    balls = pos[:, :, :4].reshape(episodes, -1, 2, 2)  # [n, T, ball, xy]
    idx = np.arange(episodes)
    active, inactive = balls[idx, :, u], balls[idx, :, 1 - u]  # [n, T, 2]
    path = lambda b: np.linalg.norm(np.diff(b, axis=1), axis=-1).sum(1)  # path length per episode
    moved = lambda b: np.linalg.norm(b - b[:, :1], axis=-1).max(1)  # farthest from its start
    goal = np.array([0.45, -0.05])  # the goal body's world xy (multi_pusher.xml; reset leaves it there)
    tip = pos[:, :, 4:6]
    closest = lambda b: np.linalg.norm(tip - b, axis=-1).min(1)
    out = {"member": run_dir.name, "iteration": iteration, "episodes": episodes,
           "active_path_m": float(path(active).mean()), "inactive_path_m": float(path(inactive).mean()),
           "active_moved_1cm": float((moved(active) > 0.01).mean()), "inactive_moved_1cm": float((moved(inactive) > 0.01).mean()),
           "active_goal_dist_start": float(np.linalg.norm(active[:, 0] - goal, axis=-1).mean()),
           "active_goal_dist_end": float(np.linalg.norm(active[:, -1] - goal, axis=-1).mean()),
           "tip_closest_active_m": float(closest(active).mean()), "tip_closest_inactive_m": float(closest(inactive).mean()),
           "alive_fraction": float(alive.mean())}
    return out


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
    print("\n| member | iteration | active ball path (m) | inactive ball path (m) | moved > 1 cm: active / inactive "
          "| active ball to goal: start -> end (m) | fingertip closest to active / inactive (m) |\n|---|---:|---:|---:|---|---|---|")
    for r in rows:
        print(f"| {r['member']} | {r['iteration']} | {r['active_path_m']:.3f} | {r['inactive_path_m']:.3f} | "
              f"{r['active_moved_1cm']:.0%} / {r['inactive_moved_1cm']:.0%} | {r['active_goal_dist_start']:.3f} -> "
              f"{r['active_goal_dist_end']:.3f} | {r['tip_closest_active_m']:.3f} / {r['tip_closest_inactive_m']:.3f} |")
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
