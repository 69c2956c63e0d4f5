"""The README's example: a user's own JAX environment trains with the model-based estimator."""

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.algorithms.score_pg import Member, ScorePG
from mipriv.envs import Env
from tests.helpers import vpn_cfg


class MyEnv:  # copied from README.md "Using your own environment"
    horizon = 5; num_actions = 2; obs_size = 2; num_u = 2
    def reset(self, key):              return {"x": jnp.float32(0.0), "u": jax.random.bernoulli(key).astype(jnp.int32)}
    def step(self, key, s, a):         # -> (next_state, reward r(x_t, u_t, a_t))
        x = s["x"] + (2 * a - 1) + 0.5 * jax.random.normal(key)
        return {"x": x, "u": s["u"]}, -jnp.abs(s["x"])
    def transition_log_prob(self, s, a, s2):   # log p(s'|s, a), the model the estimator needs
        return jax.scipy.stats.norm.logpdf(s2["x"], s["x"] + (2 * a - 1), 0.5)
    def observe(self, s):              return jnp.stack([s["x"], s["u"].astype(jnp.float32)])
    def sensitive(self, s):            return s["u"]
    def public(self, s):               return s["x"]


def test_readme_environment_trains():
    env = MyEnv()
    assert isinstance(env, Env)
    cfg = vpn_cfg(**{"train.epochs": 200, "train.log_every": 100})
    algo = ScorePG(env, cfg)
    members = Member(
        key=jax.vmap(jax.random.PRNGKey)(jnp.arange(2)),
        lam0=jnp.array([[0.0] * 5, [5.0] * 5]),
        eps=jnp.zeros((2, 5)),
        dual_lr=jnp.zeros(2),
    )
    state = jax.jit(jax.vmap(algo.init))(members)
    chunk = jax.jit(jax.vmap(algo.run_chunk))
    for _ in range(2):
        state, metrics, summary = chunk(state, members)
    assert summary == {}  # not tabular: no exact evaluation
    assert np.all(np.isfinite(np.asarray(metrics["loss_policy"])))
    ev = jax.vmap(lambda p, k: algo.evaluate(p, k, 1024, 2))(state.policy_params, members.key)
    assert ev["mi_per_t"].shape == (2, 5) and "exact" not in ev
    # u is revealed by nothing but the initial x = 0 for both groups here: the reward does not depend on u
    assert np.all(np.asarray(ev["mi_per_t"]) < 0.05)
