"""Does a trained multi-pusher policy do worse from start states it never trained on?

Training's auto-reset restores each env's first physics state (``EpisodeEnv``, as Brax's
``AutoResetWrapper``) and redraws only u, so a run trains from ``ppo.num_envs`` fixed ball
layouts while its evaluation draws fresh ones. This script rolls out the run's final policy
(params.npz) from (a) fresh resets, as the evaluation does, and (b) the ball layouts training
used (the checkpoint's ``env_state.first``, so the run must have ``checkpoint_env=true``), with
fresh u in both, and prints the return distribution of each, per u, and the fresh episodes'
returns by their distance to the nearest training layout.

    python benchmarks/pusher_start_states.py RUN_DIR [--episodes 1024] [--seed 7] [--out starts.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def training_layouts(run_dir: Path) -> np.ndarray:
    """float [members, num_envs, 4]: the balls' slide offsets (qpos[7:11]) of every training env's
    episode start, from the run's checkpoint."""
    from mipriv.checkpoint import load_checkpoint_leaf

    qpos = load_checkpoint_leaf(run_dir, ".env_state.first.qpos")
    if qpos is None:
        sys.exit(f"pusher_start_states: {run_dir}'s checkpoint holds no env states (run with checkpoint_env=true)")
    return qpos[..., 7:11]


def summary(ret: np.ndarray) -> dict:
    return {"n": int(ret.size), "mean": float(ret.mean()), "median": float(np.median(ret)),
            "p5": float(np.percentile(ret, 5)), "p1": float(np.percentile(ret, 1)),
            "share_below_-35": float(np.mean(ret < -35.0))}


def compare(run_dir: Path, episodes: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp
    from omegaconf import OmegaConf

    from mipriv.audit import load_policies
    from mipriv.config import typed_config
    from mipriv.experiments import load_experiment

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    if cfg.name != "pusher":
        sys.exit(f"pusher_start_states: {run_dir} is a {cfg.name!r} run, not pusher")
    layouts = training_layouts(run_dir)
    _, algo = load_experiment(cfg.name).build(cfg)
    policies = load_policies(run_dir)
    if len(policies) != layouts.shape[0]:
        sys.exit(f"pusher_start_states: {len(policies)} policies but {layouts.shape[0]} checkpointed members")

    fresh = jax.jit(lambda p, k: algo.episodes(p, k, episodes))
    replay = jax.jit(lambda p, k, b: algo.episodes(p, k, episodes, reset_kwargs={"balls": b}))
    out = {"run": str(run_dir), "episodes": episodes, "seed": seed, "members": {}}
    for m, ((label, s), params) in enumerate(sorted(policies.items())):
        key = jax.random.PRNGKey(seed)
        pick = np.random.default_rng(seed).choice(layouts.shape[1], episodes, replace=episodes > layouts.shape[1])
        train_balls = layouts[m][pick]
        _, u_f, r_f, _, pos_f, _ = fresh(params, key)
        _, u_t, r_t, _, _, _ = replay(params, key, jnp.asarray(train_balls))
        ret_f, ret_t = np.asarray(r_f).sum(1), np.asarray(r_t).sum(1)
        u_f, u_t = np.asarray(u_f), np.asarray(u_t)
        # the fresh episodes' ball layouts as qpos[7:11] (each ball's slide y, then x: the model's joint
        # order) from the positions after the first step, which are within ~1 mm of the start
        xy = np.asarray(pos_f)[:, 0, :4] - np.tile(np.asarray(type(algo.env.env).GOAL_XY), 2)
        start_f = xy[:, [1, 0, 3, 2]]
        nearest = np.sqrt(((start_f[:, None, :] - layouts[m][None]) ** 2).sum(-1)).min(1)
        bins = np.quantile(nearest, [0.0, 0.25, 0.5, 0.75, 1.0])
        by_distance = []
        for lo, hi in zip(bins[:-1], bins[1:]):
            sel = (nearest >= lo) & (nearest <= hi)
            by_distance.append({"nearest_from": float(lo), "nearest_to": float(hi), **summary(ret_f[sel])})
        out["members"][f"{label} seed {s}"] = {
            "fresh": summary(ret_f), "training_layouts": summary(ret_t),
            "fresh_by_u": {int(v): summary(ret_f[u_f == v]) for v in np.unique(u_f)},
            "training_by_u": {int(v): summary(ret_t[u_t == v]) for v in np.unique(u_t)},
            "fresh_by_nearest_training_layout": by_distance,
            "worst_fresh": [{"return": float(ret_f[i]), "u": int(u_f[i]), "balls": start_f[i].round(3).tolist(),
                             "nearest": float(nearest[i])} for i in np.argsort(ret_f)[:10]],
        }
    return out


def table(out: dict) -> str:
    line = lambda name, what, r: (f"{name:<22} {what:<18} {r['mean']:7.2f} {r['median']:7.2f} {r['p5']:7.2f} "
                                  f"{r['p1']:7.2f} {r['share_below_-35']:6.1%}")
    rows = [f"{'member':<22} {'starts':<18} {'mean':>7} {'median':>7} {'p5':>7} {'p1':>7} {'<-35':>6}"]
    for name, m in out["members"].items():
        rows += [line(name, "fresh", m["fresh"]), line(name, "training layouts", m["training_layouts"])]
        rows += [line("", f"{what[:-5]} u={v}", r) for what in ("fresh_by_u", "training_by_u") for v, r in m[what].items()]
        rows += [line("", f"near {r['nearest_from']:.3f}-{r['nearest_to']:.3f}", r)
                 for r in m["fresh_by_nearest_training_layout"]]
    return "\n".join(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not (args.run / "params.npz").is_file():
        sys.exit(f"pusher_start_states: {args.run} has no params.npz (not a completed run?)")
    out = compare(args.run, args.episodes, args.seed)
    print(table(out))
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
