"""Monte-Carlo gradient estimators against the exact gradients of the tabular evaluator.

For a fixed policy, the exact R(u_t, a_t) = log q(u_t|a_t) - log q(u_t) makes the model-based
estimator an unbiased estimate of grad_phi sum_t lam_t I(a_t;u_t) (paper eq. 4; the
derivative of R itself has zero mean). We draw K independent batches, and compare the mean
gradient with the exact one coordinate by coordinate in units of its standard error.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.algorithms.score_pg import ScorePG, returns_to_go, rollout
from mipriv.envs import make_env
from mipriv.estimators.model_based import model_based_mi_surrogate, reward_surrogate
from mipriv.exact import exact_log_ratio, exact_metrics
from tests.helpers import random_tabular_env, vpn_cfg

K = 40  # independent batches
B = 2000  # trajectories per batch


def _setup(env, seed=0):
    cfg = vpn_cfg(**{"policy.hidden": [8], "policy.time_input": True, "env.horizon": env.horizon})
    algo = ScorePG(env, cfg)
    params = algo.policy_net.init(jax.random.PRNGKey(seed), algo.policy_input(jnp.zeros(env.obs_size), 0))
    # push the random policy away from uniform so that every term matters
    params = jax.tree.map(lambda p: p * 4.0, params)
    return algo, params


def _exact_mi_objective(algo, lam):
    def objective(params):
        m = exact_metrics(algo.env.tabular(), algo.policy_table(params), algo.num_u)
        return jnp.sum(lam * m.mi_per_t)

    return objective


def _mc_mi_gradients(algo, params, lam, variant, key):
    mdp = algo.env.tabular()
    log_ratio_table = exact_log_ratio(mdp, algo.policy_table(params), algo.num_u)  # [T, A, U]
    ts = jnp.arange(algo.T)

    def one_batch(k):
        k_roll, k_est = jax.random.split(k)
        batch = rollout(algo.env, lambda obs, t: algo.log_pi(params, obs, t), k_roll, B)
        ratio = log_ratio_table[ts[None, :], batch.actions, batch.u]

        def surrogate(p):
            log_pi = algo.log_pi(p, batch.obs, ts[None, :])
            return model_based_mi_surrogate(log_pi, batch.actions, batch.trans_logp, ratio, lam, variant=variant, key=k_est)

        return jax.grad(surrogate)(params)

    grads = jax.lax.map(one_batch, jax.random.split(key, K))
    return grads


def _z_scores(grads, exact):
    flat = jnp.concatenate([g.reshape(K, -1) for g in jax.tree.leaves(grads)], axis=1)
    ref = jnp.concatenate([g.reshape(-1) for g in jax.tree.leaves(exact)])
    mean = flat.mean(0)
    se = flat.std(0, ddof=1) / np.sqrt(K)
    keep = se > 1e-6
    return np.asarray(((mean - ref) / jnp.where(keep, se, 1.0))[keep]), np.asarray(mean), np.asarray(ref)


ENVS = {
    "random_mdp": lambda: random_tabular_env(seed=1),
    "vpn": lambda: make_env(vpn_cfg(**{"env.horizon": 4}).env),
}


@pytest.mark.parametrize("env_name", list(ENVS))
@pytest.mark.parametrize("variant", ["marginal", "resampled", "reinforce"])
def test_model_based_mi_gradient_is_unbiased(env_name, variant):
    env = ENVS[env_name]()
    algo, params = _setup(env)
    lam = jnp.linspace(0.5, 1.5, env.horizon)
    exact = jax.grad(_exact_mi_objective(algo, lam))(params)
    grads = _mc_mi_gradients(algo, params, lam, variant, jax.random.PRNGKey(7))
    z, mean, ref = _z_scores(grads, exact)
    # Under the null (no bias) z ~ t_{K-1}: E[z^2] ~ 1.05 (the coordinates are correlated, so
    # the mean over them fluctuates more than for independent ones); the literal Algorithm 1
    # ratio gives ~75 on the VPN.
    assert np.mean(z**2) < 2.0, f"mean z^2 = {np.mean(z**2):.2f}, max |z| = {np.max(np.abs(z)):.1f}"
    assert np.max(np.abs(z)) < 5.5
    # and the estimate points where the exact gradient points
    cos = mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref))
    assert cos > 0.9


def test_literal_algorithm1_ratio_is_biased():
    """Pairing the ratio p(s'|s,a_t)/q(s'|s) with the trajectory's own a_t (Algorithm 1 as
    printed) over-weights the history term by 1/q(s'|s): visibly biased on an MDP with
    (VPN: q(s'|s) = 1 - q(VPN|s) < 1), giving ~60% relative error on the VPN. This is why
    ``variant=paper`` is not the default."""
    env = ENVS["vpn"]()
    algo, params = _setup(env)
    lam = jnp.linspace(0.5, 1.5, env.horizon)
    exact = jax.grad(_exact_mi_objective(algo, lam))(params)
    grads = _mc_mi_gradients(algo, params, lam, "paper", jax.random.PRNGKey(7))
    z, mean, ref = _z_scores(grads, exact)
    assert np.mean(z**2) > 10.0
    assert np.linalg.norm(mean - ref) / np.linalg.norm(ref) > 0.2


def test_reward_gradient_is_unbiased():
    env = random_tabular_env(seed=2)
    algo, params = _setup(env)
    mdp = env.tabular()
    ts = jnp.arange(env.horizon)

    def exact_objective(p):  # Algorithm 1's units: E[sum_t r_t] / T
        return exact_metrics(mdp, algo.policy_table(p), algo.num_u).expected_return / env.horizon

    exact = jax.grad(exact_objective)(params)

    def one_batch(k):
        batch = rollout(env, lambda obs, t: algo.log_pi(params, obs, t), k, B)
        g = returns_to_go(batch.rewards)
        baseline = jnp.mean(g, axis=0, keepdims=True) * 0.5  # any state-independent baseline

        def surrogate(p):
            log_pi = algo.log_pi(p, batch.obs, ts[None, :])
            log_pi_a = jnp.take_along_axis(log_pi, batch.actions[..., None], -1)[..., 0]
            return reward_surrogate(log_pi_a, jax.lax.stop_gradient(g - baseline))

        return jax.grad(surrogate)(params)

    grads = jax.lax.map(one_batch, jax.random.split(jax.random.PRNGKey(3), K))
    z, mean, ref = _z_scores(grads, exact)
    assert np.mean(z**2) < 2.0 and np.max(np.abs(z)) < 5.5
    assert mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref)) > 0.9


def test_exact_mi_matches_plugin_on_many_samples():
    """The exact I(a_t;u_t) agrees with the plug-in estimate from 200k rollouts."""
    from mipriv.information import plugin_mi_per_t

    env = random_tabular_env(seed=3)
    algo, params = _setup(env)
    exact = exact_metrics(env.tabular(), algo.policy_table(params), algo.num_u)
    batch = rollout(env, lambda obs, t: algo.log_pi(params, obs, t), jax.random.PRNGKey(0), 200_000)
    sampled = plugin_mi_per_t(batch.actions, batch.u, env.num_actions, env.num_u)
    np.testing.assert_allclose(sampled, exact.mi_per_t, atol=3e-3)
    np.testing.assert_allclose(jnp.mean(jnp.sum(batch.rewards, 1)), exact.expected_return, atol=0.03)
