"""Baseline arms for the comparison experiments: train each baseline over the run's seeds as
one vmapped program, evaluate it exactly (tabular forward recursion) and by sampling, and log
it into the run directory beside our policies.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.algorithms.dpql import DPQL
from mipriv.algorithms.mirl import MIRL
from mipriv.exact import joint_metrics, state_action_distribution
from mipriv.information import plugin_mi_per_t
from mipriv.runner import _flat_key, arm_from_seeds

BASELINE_KEY_OFFSET = 1_000_003  # baseline seeds draw from other streams than our policies'


def sampled_metrics(env, traj):
    """Monte-Carlo return and plug-in I(a_t;u_t) of rollouts (dict of [E, T] arrays)."""
    ret = jnp.sum(traj["r"], 1)
    return {"return_mean": jnp.mean(ret), "return_std": jnp.std(ret),
            "mi_per_t": plugin_mi_per_t(traj["a"], traj["u"], env.num_actions, env.num_u)}


def _keys(seeds):
    return jnp.stack([jax.random.PRNGKey(BASELINE_KEY_OFFSET + s) for s in seeds])


def _log_training(out, label, seeds, metrics) -> None:
    metrics = jax.device_get(metrics)
    for i, seed in enumerate(seeds):
        n = len(metrics["return"][i])
        out.log_rows([
            {"arm": label, "seed": seed, "iteration": e, **{k: float(v[i][e]) for k, v in metrics.items()}}
            for e in range(n)
        ])


def _finish_arm(out, cfg, label, seeds, exact, sampled, trajs, policy, **extra):
    """Per-seed rows -> arm; the first eval.log_episodes episodes to MCAP / rerun; arrays for plots."""
    exact, sampled, trajs, policy = jax.device_get((exact, sampled, trajs, policy))
    per_seed, arrays = [], {}
    keep = int(cfg.eval.log_episodes)
    for i, seed in enumerate(seeds):
        per_seed.append({
            "seed": seed,
            "reward_exact": float(exact["return"][i]),
            "mi_exact_mean": float(np.mean(exact["mi_per_t"][i])),
            "mi_exact_per_t": np.asarray(exact["mi_per_t"][i]).tolist(),
            "mi_state_exact_mean": float(np.mean(exact["mi_state_per_t"][i])),
            "reward_sampled": float(sampled["return_mean"][i]),
            "reward_sampled_episode_std": float(sampled["return_std"][i]),
            "mi_sampled_mean": float(np.mean(sampled["mi_per_t"][i])),
            "mi_sampled_per_t": np.asarray(sampled["mi_per_t"][i]).tolist(),
        })
        traj = {k: np.asarray(v[i][:keep]) for k, v in trajs.items()}
        out.mcap.log_trajectories(label, seed, traj, int(cfg.train.epochs))
        out.rerun.log_trajectories(label, seed, traj)
        arrays[_flat_key(label, seed, "exact", "action_given_u")] = np.asarray(exact["action_given_u"][i])
        arrays[_flat_key(label, seed, "exact", "mi_per_t")] = np.asarray(exact["mi_per_t"][i])
        arrays[_flat_key(label, seed, "exact", "policy")] = np.asarray(policy[i])
        arrays[_flat_key(label, seed, "sampled_mi_per_t")] = np.asarray(sampled["mi_per_t"][i])
    arm = arm_from_seeds(per_seed, **extra)
    arm["mi_state_mean"] = float(np.mean([r["mi_state_exact_mean"] for r in per_seed]))
    return arm, arrays


def _baseline_arms(cfg, env, out, name, values, train, evaluate, episodes, describe) -> tuple[dict, dict]:
    """Train one baseline at each setting in ``values`` (all seeds vmapped), evaluate, log.

    train(keys, value) -> (state, per-episode metrics); evaluate(state, keys, value) ->
    (exact metrics, trajectories, policy [S, A]); describe(value, state) -> extra arm fields.
    """
    seeds = [cfg.seed + k for k in range(cfg.seeds)]
    keys = _keys(seeds)
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)
    arms, arrays = {}, {}
    for value in values:
        label = f"{name}={float(value)}"
        t0 = time.time()
        state, metrics = train(keys, float(value))
        _log_training(out, label, seeds, metrics)
        exact, trajs, policy = evaluate(state, eval_keys, float(value))
        sampled = jax.vmap(lambda tr: sampled_metrics(env, tr))(trajs)
        arm, arr = _finish_arm(out, cfg, label, seeds, exact, sampled, trajs, policy, **describe(float(value), state))
        arms[label] = arm
        arrays.update(arr)
        print(f"[{cfg.name}] {label}: {episodes} episodes x {len(seeds)} seeds in {time.time() - t0:.1f}s", file=sys.stderr)
    return arms, arrays


def dpql_arms(cfg, env, out) -> tuple[dict, dict]:
    """Arms ``dpql_sigma=S`` for S in cfg.dpql.sigmas."""
    algo, d = DPQL(env, cfg.dpql), cfg.dpql

    def evaluate(st, k, sigma):
        return (
            joint_metrics(env.tabular(), algo.exact_joint(st.params, k, sigma, d.eval_paths, d.eval_epsilon), env.num_u),
            algo.rollouts(st.params, jax.random.fold_in(k, 1), sigma, int(cfg.eval.episodes), d.eval_epsilon),
            algo.noise_policy(st.params, k, sigma, d.eval_paths, d.eval_epsilon),
        )

    def describe(sigma, state):
        return {"method": "DPQL (Wang & Hegde 2019), functional noise", "sigma": sigma,
                "privacy": "sigma is the DP knob; (epsilon, delta) accounting not implemented"}

    return _baseline_arms(cfg, env, out, "dpql_sigma", d.sigmas, jax.jit(jax.vmap(algo.train, in_axes=(0, None))),
                          jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None))), d.episodes, describe)


def mirl_arms(cfg, env, out) -> tuple[dict, dict]:
    """Arms ``mirl_beta=B`` for B in cfg.mirl.betas."""
    algo, mdp = MIRL(env, cfg.mirl), env.tabular()

    def evaluate(st, k, beta):
        pi = algo.policy_table(st, beta)
        exact = joint_metrics(mdp, state_action_distribution(mdp, pi), env.num_u)
        return exact, _tabular_rollouts(env, pi, k, int(cfg.eval.episodes)), pi[0]

    def describe(beta, state):
        return {"method": "MIRL (Grau-Moya et al. 2019), soft Q-learning with a learned prior", "beta": beta,
                "beta_schedule": cfg.mirl.beta_schedule, "prior": np.exp(np.asarray(state.log_rho)).mean(0).tolist()}

    return _baseline_arms(cfg, env, out, "mirl_beta", cfg.mirl.betas, jax.jit(jax.vmap(algo.train, in_axes=(0, None))),
                          jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None))), cfg.mirl.episodes, describe)


def _tabular_rollouts(env, pi, key, episodes: int):
    """Episodes of a tabular policy table pi [T, S, A]: dict of [E, T] arrays a, u, x, r."""

    def one(k):
        k_reset, k_ep = jax.random.split(k)

        def step(s, inp):
            t, k = inp
            k_a, k_env = jax.random.split(k)
            a = jax.random.categorical(k_a, jnp.log(pi[t, s])).astype(jnp.int32)
            s2, r = env.step(k_env, s, a)
            return s2, (a, env.sensitive(s), env.public(s), r)

        _, out = jax.lax.scan(step, env.reset(k_reset), (jnp.arange(env.horizon), jax.random.split(k_ep, env.horizon)))
        return out

    a, u, x, r = jax.vmap(one)(jax.random.split(key, episodes))
    return {"a": a, "u": u, "x": x, "r": r}
