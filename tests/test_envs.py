"""The VPN environment: its model, its analytic policies, and sampling consistent with the model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.envs import Env, make_env
from mipriv.envs.vpn import vpn_reference
from mipriv.errors import UserError
from mipriv.exact import exact_metrics
from tests.helpers import vpn_cfg


@pytest.fixture
def env():
    return make_env(vpn_cfg().env)


def _policy(env, choose):
    """pi[t, s, a] from a function choose(t, x, u) -> action."""
    mdp = env.tabular()
    T, S, A = env.horizon, env.num_states, env.num_actions
    pi = np.zeros((T, S, A))
    for t in range(T):
        for s in range(S):
            pi[t, s, choose(t, int(mdp.x[s]), int(mdp.u[s]))] = 1.0
    return jnp.asarray(pi)


def test_vpn_implements_the_protocol(env):
    assert isinstance(env, Env)
    assert (env.horizon, env.num_actions, env.num_u, env.obs_size) == (10, 5, 4, 6)
    mdp = env.tabular()
    np.testing.assert_allclose(mdp.transition.sum(-1), 1.0)
    np.testing.assert_allclose(mdp.initial.sum(), 1.0)


def test_vpn_analytic_policies(env):
    n, vpn = 4, 4
    ref = vpn_reference(4, 10, 1.0, 0.5, 0.9)
    greedy = exact_metrics(env.tabular(), _policy(env, lambda t, x, u: u), env.num_u)
    assert float(greedy.expected_return) == pytest.approx(ref["unconstrained_reward"]) == pytest.approx(10.0)
    np.testing.assert_allclose(greedy.mi_per_t, np.log(n), rtol=1e-5)
    private = exact_metrics(env.tabular(), _policy(env, lambda t, x, u: vpn if x == 0 else 0), env.num_u)
    assert float(private.expected_return) == pytest.approx(ref["private_reward"]) == pytest.approx(8.1)
    np.testing.assert_allclose(private.mi_per_t, 0.0, atol=1e-6)
    same = exact_metrics(env.tabular(), _policy(env, lambda t, x, u: 0), env.num_u)
    assert float(same.expected_return) == pytest.approx(ref["same_mirror_reward"]) == pytest.approx(6.25)


def test_vpn_step_follows_the_model(env):
    mdp = env.tabular()
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    for s in range(env.num_states):
        for a in range(env.num_actions):
            nxt, r = jax.vmap(lambda k: env.step(k, jnp.int32(s), jnp.int32(a)))(keys)
            assert np.all(np.asarray(mdp.transition)[s, a, np.asarray(nxt)] > 0)
            assert float(r[0]) == pytest.approx(float(mdp.reward[s, a]))
    x0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 4000))
    assert np.all(np.asarray(mdp.x)[np.asarray(x0)] == 0)
    freq = np.bincount(np.asarray(mdp.u)[np.asarray(x0)], minlength=4) / 4000
    np.testing.assert_allclose(freq, 0.25, atol=0.03)


def test_vpn_is_parameterised():
    env = make_env(vpn_cfg(**{"env.n_mirrors": 3, "env.horizon": 6}).env)
    assert (env.horizon, env.num_actions, env.num_u) == (6, 4, 3)
    with pytest.raises(UserError):
        make_env(vpn_cfg(**{"env.n_mirrors": 1}).env)
