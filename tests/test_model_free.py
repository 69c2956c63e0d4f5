"""The model-free estimator (Algorithm 2) against the exact gradient of I(tau_a, tau_x; tau_u),
computed by enumerating every trajectory of a small random MDP."""

import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.algorithms.score_pg import rollout
from mipriv.algorithms.model_free_pg import log_marginal
from mipriv.envs.customer import CustomerEnv, initial_state_mi, u_blind_trajectory_mi
from mipriv.estimators.model_free import model_free_mi_surrogate, trajectory_features
from tests.test_cli import mipriv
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


def test_trajectory_features_are_public():
    x = jnp.arange(12.0).reshape(4, 3)
    a = jnp.ones((4, 3), jnp.int32)
    f = trajectory_features(x, a, 2)
    assert f.shape == (4, 3 * 3)
    np.testing.assert_allclose(np.asarray(f[1]), [3, 0, 1, 4, 0, 1, 5, 0, 1])


def test_log_marginal_is_smoothed_batch_frequency():
    u = jnp.array([0, 0, 0, 1])
    np.testing.assert_allclose(np.exp(np.asarray(log_marginal(u, 2, 1.0))), [4 / 6, 4 / 6, 4 / 6, 2 / 6], rtol=1e-6)


def _customer_mi(alpha, log_pi_fn, n=20000, seed=0):
    """Monte-Carlo I(u; tau_a, tau_x) with the exact likelihoods, for a policy given as log_pi_fn."""
    env = CustomerEnv(alpha=alpha)
    batch = rollout(env, log_pi_fn, jax.random.PRNGKey(seed), n)
    per_u = jnp.stack([jax.vmap(lambda x, a: env.trajectory_log_prob(log_pi_fn, x, a, u))(batch.x, batch.actions)
                       for u in (0, 1)])
    own = jnp.take_along_axis(per_u, batch.u[None, :, 0], 0)[0]
    terms = np.asarray(own - jax.scipy.special.logsumexp(per_u, axis=0) + jnp.log(2.0))
    return terms.mean(), terms.std() / np.sqrt(n)


def test_exact_trajectory_mi_is_the_initial_state_mi_when_u_is_shielded():
    """alpha = 0 and a policy blind to u: tau beyond x_1 carries no information about u, so
    I(u; tau_a, tau_x) = I(u; x_1) (quadrature); alpha = 0.3 adds the drift's information."""
    floor = initial_state_mi(2.0, 0.5)
    assert abs(floor - 0.6327) < 1e-3
    blind = lambda obs, t: jax.nn.log_softmax(jnp.stack([obs[..., 0], -obs[..., 0]], -1))  # looks at x only
    mi, se = _customer_mi(0.0, blind)
    assert abs(mi - floor) < 4 * se + 1e-3
    mi_drift, se_drift = _customer_mi(0.3, blind)
    assert mi_drift > floor + 4 * se_drift
    assert abs(mi_drift - u_blind_trajectory_mi(2.0, 0.5, 0.3, 0.5, 6)) < 4 * se_drift + 1e-3
    # a policy that copies u into its actions reveals it all: I -> H(u) = log 2
    copy = lambda obs, t: jnp.log(jnp.clip(jnp.stack([1 - obs[..., 1], obs[..., 1]], -1), 1e-6, 1.0))
    mi_copy, _ = _customer_mi(0.0, copy, n=4000)
    assert abs(mi_copy - np.log(2)) < 1e-3


def test_customer_model_free_arms_run(tmp_path):
    """Smoke: the model-free arms train as RUN/model_free, report I(u; tau_a, tau_x) three ways
    (exact-likelihood >= the floor), and draw their figure."""
    run_dir = tmp_path / "mf"
    args = ["seeds=1", "only=[free]", "train.epochs=200", "eval.episodes=2048", "model_free.audit_steps=200",
            "progress=false", f"hydra.run.dir={run_dir}"]
    proc = mipriv("run", "customer", *args)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((run_dir / "results.json").read_text())
    floor = results["reference"]["mi_x1_u"]
    mf = {k: a for k, a in results["arms"].items() if a.get("estimator") == "model_free"}
    assert set(mf) == {"model_free_unconstrained", "model_free_lambda=10"}
    for arm in mf.values():
        assert arm["mi_traj_exact"] > floor - 0.02  # the floor holds for every policy
        assert 0.0 < arm["mi_traj"] < arm["mi_traj_exact"] + 0.05  # a held-out bound, from below
        assert arm["mi_traj_train"] is not None and len(arm["mi_per_t"]) == 6
    assert results["paper"]["model_free_unconstrained"]["mi_traj"] == 0.45
    assert mf["model_free_unconstrained"]["lam"] == [0.0] and mf["model_free_lambda=10"]["lam"] == [10.0]
    assert (run_dir / "model_free" / "checkpoint" / "LATEST.json").exists()
    assert "I(u;tau_a,tau_x)" in proc.stdout
    plot = mipriv("plot", "customer", "--runs", str(run_dir))
    assert plot.returncode == 0, plot.stderr
    assert (run_dir / "figures" / "customer_model_free.png").is_file()
    assert (run_dir / "figures" / "customer_timesteps.png").is_file()
    # the audit covers the sub-run's policies too (with their own env, alpha = 0.3)
    audit = mipriv("audit", str(run_dir), "--threat", "tau_a,tau_x", "--n", "1000")
    assert audit.returncode == 0, audit.stderr
    report = json.loads((run_dir / "audit.json").read_text())
    assert set(mf) <= set(report["arms"]) and report["skipped_arms"] == []
    for label in mf:
        assert report["arms"][label][0]["mean"]["knn"] > floor - 0.1  # x_1 alone gives 0.633
