"""DPQL's functional noise and MIRL's prior, both baselines' unregularised optimum, and the
comparison experiments end to end."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.algorithms.dpql import DPQL, gp_noise_init, gp_noise_query, gp_noise_query_many
from mipriv.algorithms.mirl import MIRL
from mipriv.envs import make_env
from mipriv.exact import joint_metrics, state_action_distribution
from tests.helpers import vpn_cfg
from tests.test_cli import mipriv

POINTS = jnp.array([0.8, 0.1, 0.95, 0.4, 0.35, 0.62])  # queried in this (unsorted) order


def test_gp_noise_has_the_ou_covariance():
    sigma, n, A = 1.5, 40_000, 2

    def path(key):
        _, g = gp_noise_query_many(gp_noise_init(16, A), POINTS, key, sigma)
        return g  # [P, A]

    g = np.asarray(jax.vmap(path)(jax.random.split(jax.random.PRNGKey(0), n)))
    target = sigma**2 * np.exp(-np.abs(np.asarray(POINTS)[:, None] - np.asarray(POINTS)[None, :]))
    tol = 5 * sigma**2 * np.sqrt(2.0 / n)
    for a in range(A):
        emp = np.cov(g[:, :, a].T)
        np.testing.assert_allclose(emp, target, atol=tol)
    np.testing.assert_allclose(g.mean(0), 0.0, atol=5 * sigma / np.sqrt(n))
    # the actions' paths are independent
    cross = np.mean(g[:, :, 0] * g[:, :, 1], axis=0)
    np.testing.assert_allclose(cross, 0.0, atol=tol)


def test_gp_noise_is_consistent_within_an_episode():
    noise = gp_noise_init(8, 5)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    noise, g1 = gp_noise_query(noise, 0.3, keys[0], 2.0)
    noise, _ = gp_noise_query(noise, 0.7, keys[1], 2.0)
    noise, g2 = gp_noise_query(noise, 0.3, keys[2], 2.0)
    np.testing.assert_array_equal(g1, g2)
    assert int(noise.count) == 2
    # a fresh episode draws a fresh path
    _, g3 = gp_noise_query(gp_noise_init(8, 5), 0.3, keys[3], 2.0)
    assert not np.allclose(g1, g3)


def test_mirl_prior_converges_to_the_policy_marginal():
    cfg = vpn_cfg(**{"mirl.episodes": 3000})
    env = make_env(cfg.env)
    algo = MIRL(env, cfg.mirl)
    state, _ = jax.jit(algo.train, static_argnums=())(jax.random.PRNGKey(0), 0.1)
    pi = algo.policy_table(state, 0.1)
    joint = state_action_distribution(env.tabular(), pi)  # [T, S, A]
    marginal = np.asarray(joint.sum((0, 1)) / env.horizon)
    np.testing.assert_allclose(np.exp(np.asarray(state.log_rho)), marginal, atol=0.03)
    m = joint_metrics(env.tabular(), joint, env.num_u)
    # beta = 0.1: one state-independent distribution over mirrors (analytic reward 6.25, MI 0)
    assert float(m["return"]) == pytest.approx(6.25, abs=0.15)
    assert float(np.mean(m["mi_state_per_t"])) < 0.005


def test_mirl_without_regularisation_finds_the_unconstrained_optimum():
    cfg = vpn_cfg(**{"mirl.beta_schedule": "linear", "mirl.beta_final": 100.0})
    env = make_env(cfg.env)
    algo = MIRL(env, cfg.mirl)
    states, _ = jax.jit(jax.vmap(algo.train, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), 2), 0.1)
    for i in range(2):
        st = jax.tree.map(lambda x: x[i], states)
        m = joint_metrics(env.tabular(), state_action_distribution(env.tabular(), algo.policy_table(st, 0.1)), env.num_u)
        assert float(m["return"]) > 9.9 and float(np.mean(m["mi_per_t"])) > 1.37


def test_dpql_without_noise_finds_the_unconstrained_optimum():
    cfg = vpn_cfg(**{"dpql.episodes": 1500})
    env = make_env(cfg.env)
    algo = DPQL(env, cfg.dpql)
    states, metrics = jax.jit(jax.vmap(algo.train, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), 2), 0.0)
    for i in range(2):
        params = jax.tree.map(lambda x: x[i], states.params)
        m = joint_metrics(env.tabular(), algo.exact_joint(params, jax.random.PRNGKey(1), 0.0, 16, 0.0), env.num_u)
        assert float(m["return"]) > 9.9 and float(np.mean(m["mi_per_t"])) > 1.37
    # the exploration schedule of the reference code: 0.9 at the start, 0.05 in the end
    assert float(metrics["epsilon"][0, -1]) == pytest.approx(0.05, abs=1e-3)


@pytest.mark.parametrize("experiment,baseline", [("dpql-compare", "dpql_sigma=5.0"), ("mirl-compare", "mirl_beta=0.1")])
def test_compare_experiments_smoke(experiment, baseline, tmp_path):
    run_dir = tmp_path / experiment
    proc = mipriv("run", experiment, "seeds=2", "train.epochs=300", "dpql.episodes=200", "mirl.episodes=300",
                  "eval.episodes=512", "dpql.eval_paths=200", "progress=false", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    res = json.loads((run_dir / "results.json").read_text())
    assert res["experiment"] == experiment
    assert "ours_lambda=1" in res["arms"] and baseline in res["arms"]
    arm = res["arms"][baseline]
    for key in ("reward_mean", "reward_std", "mi_mean", "mi_per_t", "mi_state_mean", "per_seed", "sampled"):
        assert key in arm
    assert arm["source"] == "exact" and len(arm["per_seed"]) == 2
    assert baseline in res["paper"] and baseline in proc.stdout
    plot = mipriv("plot", experiment, "--runs", str(run_dir))
    assert plot.returncode == 0, plot.stderr
    assert len(list((run_dir / "figures").glob("*.png"))) == 1
