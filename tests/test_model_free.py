"""The model-free estimator (Algorithm 2) against the exact gradient of I(tau_a, tau_x; tau_u),
computed by enumerating every trajectory of a small random MDP."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.algorithms.score_pg import rollout
from mipriv.estimators.model_free import model_free_mi_surrogate, trajectory_features
from tests.helpers import random_tabular_env
from tests.test_estimators import K, _setup, _z_scores

T = 3


def _trajectory_table(algo, params):
    """q(tau) over all (s_1..s_T, a_1..a_T): float [S^T * A^T] and the index tuples."""
    mdp = algo.env.tabular()
    pi = algo.policy_table(params)  # [T, S, A]
    S, A = algo.env.num_states, algo.env.num_actions
    paths = np.array(list(itertools.product(range(S), repeat=T)))
    acts = np.array(list(itertools.product(range(A), repeat=T)))
    s_idx = np.repeat(paths, len(acts), axis=0)
    a_idx = np.tile(acts, (len(paths), 1))
    logq = jnp.log(mdp.initial[s_idx[:, 0]])
    for t in range(T):
        logq = logq + jnp.log(pi[t, s_idx[:, t], a_idx[:, t]])
        if t + 1 < T:
            logq = logq + jnp.log(mdp.transition[s_idx[:, t], a_idx[:, t], s_idx[:, t + 1]])
    return jnp.exp(logq), s_idx, a_idx


def _group_log(p, keys):
    """log of the marginal of p over groups given by integer keys (per row)."""
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    sums = jax.ops.segment_sum(p, inv, num_segments=inv.max() + 1)
    return jnp.log(sums[inv])


def _exact_ratio(algo, params):
    q, s_idx, a_idx = _trajectory_table(algo, params)
    mdp = algo.env.tabular()
    u = np.asarray(mdp.u)[s_idx]
    x = np.asarray(mdp.x)[s_idx]
    log_u = _group_log(q, u)
    log_uax = _group_log(q, np.hstack([u, a_idx, x]))
    log_ax = _group_log(q, np.hstack([a_idx, x]))
    return q, log_uax - log_ax - log_u, s_idx, a_idx


def test_model_free_gradient_is_unbiased():
    env = random_tabular_env(seed=4, num_x=2, num_u=2, num_a=2, horizon=T)
    algo, params = _setup(env)

    def exact_mi(p):
        q, ratio, _, _ = _exact_ratio(algo, p)
        return jnp.sum(q * jnp.where(q > 0, ratio, 0.0))

    exact = jax.grad(exact_mi)(params)
    q, ratio_table, s_idx, a_idx = _exact_ratio(algo, params)
    S, A = env.num_states, env.num_actions
    flat = np.ravel_multi_index(tuple(s_idx.T) + tuple(a_idx.T), (S,) * T + (A,) * T)
    table = jnp.zeros(S**T * A**T).at[flat].set(ratio_table)
    ts = jnp.arange(T)

    def one_batch(k):
        batch = rollout(env, lambda obs, t: algo.log_pi(params, obs, t), k, 2000)
        states = jax.vmap(jax.vmap(lambda o: jnp.argmax(o[: env.num_x]) * env.num_u + jnp.argmax(o[env.num_x:])))(batch.obs)
        idx = jnp.ravel_multi_index(tuple(states.T) + tuple(batch.actions.T), (S,) * T + (A,) * T, mode="clip")
        ratio = table[idx]

        def surrogate(p):
            log_pi = algo.log_pi(p, batch.obs, ts[None, :])
            log_pi_a = jnp.take_along_axis(log_pi, batch.actions[..., None], -1)[..., 0]
            return model_free_mi_surrogate(log_pi_a, ratio, 1.0, baseline=True)

        return jax.grad(surrogate)(params)

    grads = jax.lax.map(one_batch, jax.random.split(jax.random.PRNGKey(5), K))
    z, mean, ref = _z_scores(grads, exact)
    assert np.mean(z**2) < 2.0 and np.max(np.abs(z)) < 5.5, (np.mean(z**2), np.max(np.abs(z)))
    assert mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref)) > 0.9
    assert float(exact_mi(params)) > 0.05  # a non-trivial case


def test_trajectory_features_shape():
    obs = jnp.zeros((4, 3, 5))
    a = jnp.ones((4, 3), jnp.int32)
    f = trajectory_features(obs, a, 2)
    assert f.shape == (4, 3 * 7) and float(f[0, 6]) == 1.0
