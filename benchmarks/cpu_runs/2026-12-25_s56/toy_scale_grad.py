"""Session 56 record: mi.scale_grad true vs false on the toy turning task at the end-to-end test's sizes
(tests/test_robotics.py), seeds 0-2, members unconstrained / eps 0.01 / eps 0.001 with the PID; output in
toy_scale_grad.txt (120 iterations as written; 360 with train.epochs / log_every 360).
benchmarks/toy_mi_schedules.py --schedules ...,every1_mean is the maintained way to compare schedules."""
import sys, time
import jax, jax.numpy as jnp, numpy as np
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[3]))  # the repository root
from mipriv.algorithms.mi_ppo import MIPPO
from mipriv.envs.robotics import EpisodeEnv
from mipriv.envs.toy_turning import ToyTurning, toy_config
from tests.helpers import toy_member
for flag in (True, False):
    res = []
    for seed in range(3):
        cfg = toy_config(**{"train.epochs": 120, "train.log_every": 120, "ppo.num_envs": 64, "ppo.unroll_length": 8,
                            "ppo.num_minibatches": 4, "mi.k": 4, "mi.rollouts": 32, "mi.windows": 64, "mi.d_model": 16,
                            "mi.eval_steps": 200, "mi.eval_d_model": 16, "eval.episodes": 512, "mi.scale_grad": flag})
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
        members = jax.tree.map(lambda *x: jnp.stack(x), toy_member()._replace(key=jax.random.PRNGKey(seed)), toy_member(eps=0.01, dual_lr=1.0)._replace(key=jax.random.PRNGKey(seed)), toy_member(eps=0.001, dual_lr=1.0)._replace(key=jax.random.PRNGKey(seed)))
        t0 = time.time()
        state = jax.jit(jax.vmap(algo.init))(members)
        state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
        ev = jax.jit(jax.vmap(lambda p, k: algo.evaluate(p, k, 512, 64)))(state.policy_params, members.key)
        ent = np.asarray(metrics["entropy"])[:, -20:].mean(1)
        print(f"scale_grad={flag} seed={seed} ({time.time()-t0:.0f}s): entropy {np.round(ent,2)} return {np.round(np.asarray(ev['return_mean']),2)} "
              f"MI {np.round(np.asarray(ev['mi_per_t']).mean(1),4)} lam {np.round(np.asarray(state.lagrange.lam),2)}", flush=True)
