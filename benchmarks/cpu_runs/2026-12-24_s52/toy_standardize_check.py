"""Session 52: the fresh predictor on raw vs standardised vs atanh actions of one toy turning policy (every1,
T = 40, k = 4; seed and iterations as arguments), e.g. `python3 benchmarks/cpu_runs/2026-12-24_s52/toy_standardize_check.py 2 480`
(~3 min on 2 cores). Not vmapped, so its seed-2 policy is not the vmapped sweep's seed 2 (float differences)."""
import sys
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[3]))  # the repository root
import jax, jax.numpy as jnp, numpy as np
from mipriv.algorithms.mi_ppo import MIPPO
from mipriv.algorithms.score_pg import Member
from mipriv.envs.robotics import EpisodeEnv
from mipriv.envs.toy_turning import ToyTurning, toy_config
from mipriv.estimators.predictor import fit_predictor, heldout_mi
T, K = 40, 4
seed, iters = int(sys.argv[1]), int(sys.argv[2])
base = {"train.epochs": iters, "train.log_every": iters, "ppo.num_envs": 64, "ppo.unroll_length": 8, "ppo.num_minibatches": 4,
        "mi.k": K, "mi.rollouts": 32, "mi.windows": 64, "mi.d_model": 16, "mi.eval_steps": 200, "mi.eval_d_model": 16,
        "eval.episodes": 2048, "env.horizon": T, "mi.every": 1}
member = Member(key=jax.random.PRNGKey(100 + seed), lam0=jnp.zeros((T,)), eps=jnp.full((T,), 0.01), dual_lr=jnp.asarray(1.0))
algo = MIPPO(EpisodeEnv(ToyTurning(), T), toy_config(**base))
state = jax.jit(algo.init)(member)
state, metrics, _ = jax.jit(algo.run_chunk)(state, member)
a, u, r, alive, pos, fwd = jax.jit(lambda p, k: algo.episodes(p, k, 2048))(state.policy_params, jax.random.PRNGKey(11))
m = algo.cfg.mi; h = 1024; ts = jnp.arange(T)
def bound(x, steps):
    f = fit_predictor(jax.random.PRNGKey(5), x[:h], ts, u[:h], num_u=2, horizon=T, steps=steps, lr=float(m.eval_lr),
                      d_model=int(m.eval_d_model), num_heads=int(m.num_heads), num_layers=int(m.eval_layers), mask=alive[:h],
                      validation=float(m.eval_validation))
    per_t, _ = heldout_mi(f, x[h:], ts, u[h:], -jnp.log(2.0), mask=alive[h:])
    return float(jnp.mean(per_t)), np.round(np.asarray(per_t)[:6], 3), int(f.best_step)
mu = a[:h].mean(0, keepdims=True); sd = a[:h].std(0, keepdims=True) + 1e-6   # per t and action dim, from the fitting half
pre = jnp.arctanh(jnp.clip(a, -1 + 1e-6, 1 - 1e-6))
for name, x in [("raw tanh actions", a), ("standardised per (t, dim)", (a - mu) / sd), ("atanh (pre-squash)", pre)]:
    for steps in (200, 1000):
        print(f"{name:28s} steps {steps}: mean I {bound(x, steps)}")
