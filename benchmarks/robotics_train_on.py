"""Train a pusher / ant run on from its checkpoint, evaluating the policy as it goes.

Separates two things the run's training ``return`` mixes up. That metric is the unroll's mean
per-step reward x T, and an unroll of L steps sees episodes that began up to T / L iterations earlier,
under earlier policies. So it trails a sudden change of the policy by about T / L iterations. This
script first evaluates the checkpointed policy on fresh episodes, per u. ``--unrolls K`` then runs
K training unrolls with that policy held fixed and prints the training metric of each: how far it
lags. Last, it takes ``--iterations`` PPO iterations (``MIPPO.update``, with the config overrides
given, e.g. ``train.lr=1e-4``), logs each one's KL(pi_old || pi_new) on the training envs' states,
and evaluates every ``--eval-every``.

The run's checkpoint must hold the env states (``checkpoint_env=true``), so that training goes on
from where it stopped. Only the first member of a sweep's checkpoint is used. Nothing is written
into the run directory; with ``--out F.json`` the rows go to F.json and the final policy to
F.policy.npz (params.npz's layout, under the run's first arm).

    python benchmarks/robotics_train_on.py RUN_DIR [--iterations 120] [--eval-every 20]
        [--episodes 512] [--unrolls 0] [--out rows.json] [KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def build(run_dir: Path, overrides: list[str]):
    """(cfg, algo, state, member, arm label) of the run's first member, restored from its checkpoint."""
    from omegaconf import OmegaConf

    from mipriv.config import typed_config
    from mipriv.experiments import load_experiment
    from mipriv.runner import restore_first_member

    cfg = typed_config(OmegaConf.merge(OmegaConf.load(run_dir / "config.yaml"), OmegaConf.from_dotlist(overrides)))
    if cfg.name not in ("pusher", "ant"):
        sys.exit(f"robotics_train_on: {run_dir} is a {cfg.name!r} run, not pusher or ant")
    if not cfg.checkpoint_env:
        sys.exit(f"robotics_train_on: {run_dir} was run with checkpoint_env=false: its checkpoint has no env states")
    _, algo = load_experiment(cfg.name).build(cfg)
    state, member, label, _ = restore_first_member(run_dir, cfg, algo, True)
    return cfg, algo, state, member, label


def policy_kl(algo, old, new, obs):
    """Mean over ``obs`` of KL(pi_old || pi_new) between the pre-tanh diagonal Gaussians, in closed
    form: the size of one iteration's policy change on the training envs' current states."""
    import jax.numpy as jnp

    m0, s0 = algo.dist(old["net"], old["norm"], obs)
    m1, s1 = algo.dist(new["net"], new["norm"], obs)
    per_dim = jnp.log(s1 / s0) + (s0 ** 2 + (m0 - m1) ** 2) / (2.0 * s1 ** 2) - 0.5
    return jnp.mean(jnp.sum(per_dim, -1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("overrides", nargs="*", help="config overrides for the training that follows, KEY=VALUE")
    p.add_argument("--iterations", type=int, default=120)
    p.add_argument("--eval-every", type=int, default=20)
    p.add_argument("--episodes", type=int, default=512)
    p.add_argument("--unrolls", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not (args.run / "checkpoint" / "LATEST.json").is_file():
        sys.exit(f"robotics_train_on: {args.run} has no checkpoint")
    if args.eval_every < 1 or args.episodes < 2 or args.iterations < 0 or args.unrolls < 0:
        sys.exit("robotics_train_on: --eval-every >= 1, --episodes >= 2, --iterations and --unrolls >= 0")
    import jax

    cfg, algo, st, member, label = build(args.run, args.overrides)
    episodes = jax.jit(lambda params, key: algo.episodes(params, key, args.episodes))

    def evaluate(st) -> dict:
        _, u, r, _, _, _ = episodes(st.policy_params, jax.random.PRNGKey(3))
        ret, u = np.asarray(r).sum(1), np.asarray(u)
        per_u = {f"eval_u{v}": float(ret[u == v].mean()) for v in np.unique(u)}
        return {"eval": float(ret.mean()), **per_u, "eval_p5": float(np.percentile(ret, 5))}

    out = {"run": str(args.run), "overrides": args.overrides, "start_iteration": int(st.iteration),
           "start": evaluate(st), "unrolls": [], "iterations": []}
    print(f"iteration {int(st.iteration)} (checkpoint): {json.dumps(out['start'])}", flush=True)
    save = lambda: args.out and args.out.write_text(json.dumps(out, indent=1))

    collect = jax.jit(algo.collect)
    es, key = st.env_state, jax.random.PRNGKey(11)
    for i in range(args.unrolls):  # the training metric of unrolls with the checkpointed policy fixed
        key, k = jax.random.split(key)
        es, tr = collect(st.policy_params, st.critic_params, es, k)
        out["unrolls"].append(float(np.mean(tr.reward) * algo.T))
        print(f"unroll {i + 1} with the policy fixed: training return {out['unrolls'][-1]:.2f}", flush=True)
    save()

    update = jax.jit(algo.update)
    kl = jax.jit(lambda old, new, obs: policy_kl(algo, old, new, obs))
    for _ in range(args.iterations):
        t0 = time.time()
        obs = st.env_state.env.obs
        old = st.policy_params
        st, m = update(st, member)
        row = {"iteration": int(st.iteration), **{k: float(m[k]) for k in ("return", "lam", "mi_batch", "mi_grad_norm", "approx_kl", "kl_stopped_steps")},
               "kl": float(kl(old, st.policy_params, obs))}
        if int(st.iteration) % args.eval_every == 0:
            row.update(evaluate(st))
        row["s"] = round(time.time() - t0, 1)
        out["iterations"].append(row)
        print(json.dumps(row), flush=True)
        save()
    if args.out and args.iterations:  # the final policy in params.npz's layout (``mipriv evaluate`` of a copy of
        # the run with this as its params.npz evaluates it as the run's own evaluation would)
        from mipriv.runner import params_arrays

        np.savez(args.out.with_suffix(".policy.npz"),
                 **params_arrays(label, int(cfg.seed), {"policy": jax.device_get(st.policy_params)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
