"""How far into tanh's flat tails do the trained ant policies act? For each run folder given, roll out
N episodes of its policy (stochastic, as evaluated) and report the distribution of the pre-tanh sample
|x| = |loc + scale * zeta|: the share beyond 3 (tanh slope < 1e-2), 5 (< 2e-4), and 7.25 (mi.pre_tanh's clip
at |a| = 1 - 1e-6), and the worst float32 rounding error of atanh(clip(tanh(x))) against x (what
mi.pre_tanh's rebuilt reading loses). Run record of session 54 (CPU):

    python benchmarks/cpu_runs/2026-12-25_s54/pre_tanh_saturation.py .gpu_eval/s54_kb0 ... --episodes 64
"""
import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from omegaconf import OmegaConf

from mipriv.algorithms.mi_ppo import PRE_TANH_CLIP, sum_loc_scale
from mipriv.audit import load_policies
from mipriv.config import typed_config
from mipriv.experiments import load_experiment


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    rows = {}
    for run in args.runs:
        d = Path(run)
        cfg = typed_config(OmegaConf.load(d / "config.yaml"))
        cfg.mi.enabled = False  # only the policy is needed
        env, algo = load_experiment(cfg.name).build(cfg)
        params = next(iter(load_policies(d).values()))
        inner = algo.env.env
        net, norm = params["net"], params["norm"]
        n = args.episodes

        @jax.jit
        def roll(key):
            k_reset, k_act = jax.random.split(key)
            s0 = jax.vmap(inner.reset)(jax.random.split(k_reset, n))

            def step(carry, zeta):
                s, alive = carry
                x = jax.vmap(lambda o, z: sum_loc_scale(algo.dist(net, norm, o), z))(s.obs, zeta)
                s2 = jax.vmap(inner.step)(s, jnp.tanh(x))
                return (s2, alive * (1.0 - s2.done)), (x, alive)  # alive before this step: x was acted

            _, (x, alive) = jax.lax.scan(step, (s0, jnp.ones((n,))), jax.random.normal(k_act, (algo.T, n, algo.A)))
            return x, alive

        x, alive = roll(jax.random.PRNGKey(0))
        x = np.asarray(x)[np.asarray(alive) > 0]  # [steps alive, A]
        ax = np.abs(x)
        rebuilt = np.asarray(jnp.arctanh(jnp.clip(jnp.tanh(jnp.asarray(x)), -PRE_TANH_CLIP, PRE_TANH_CLIP)))
        err = np.abs(rebuilt - x)
        rows[d.name] = {"actions": int(ax.size), "median_abs_x": float(np.median(ax)),
                        "p99_abs_x": float(np.quantile(ax, 0.99)), "max_abs_x": float(ax.max()),
                        "share_gt_3": float(np.mean(ax > 3)), "share_gt_5": float(np.mean(ax > 5)),
                        "share_gt_7.25": float(np.mean(ax > 7.25)),
                        "rebuild_err_max_below_5": float(err[ax <= 5].max()) if np.any(ax <= 5) else None,
                        "rebuild_err_max": float(err.max())}
        r = rows[d.name]
        print(f"{d.name:14s} median|x| {r['median_abs_x']:.2f}  p99 {r['p99_abs_x']:.2f}  max {r['max_abs_x']:.2f}  "
              f">3 {r['share_gt_3']:.4f}  >5 {r['share_gt_5']:.5f}  >7.25 {r['share_gt_7.25']:.5f}  "
              f"rebuild err max {r['rebuild_err_max']:.2e}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
