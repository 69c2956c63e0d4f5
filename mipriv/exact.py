"""Exact evaluation of a policy on a tabular MDP (forward recursion over the state space).

For a finite MDP and a (possibly time-dependent) policy pi[t, s, a], the state-action
distribution q_t(s, a) follows from d_1 = p(s_1), q_t = d_t pi_t, d_{t+1}(s') =
sum_{s,a} q_t(s,a) p(s'|s,a). It gives the exact expected return, the exact I(a_t;u_t)
(paper eq. 1 constraint) and, by autodiff through the recursion, their exact gradients;
the Monte-Carlo estimators are tested against these.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mipriv.envs.base import TabularMDP
from mipriv.information import mi_from_joint


class ExactMetrics(NamedTuple):
    expected_return: jax.Array  # scalar E[sum_t r_t]
    mi_per_t: jax.Array  # float [T] I(a_t; u_t)
    action_given_u: jax.Array  # float [T, U, A] q(a_t | u_t)
    state_action: jax.Array  # float [T, S, A] q_t(s, a)


def state_action_distribution(mdp: TabularMDP, pi: jax.Array) -> jax.Array:
    """float [T, S, A]: q_t(s, a) under the policy pi float [T, S, A]."""

    def step(d, pi_t):
        q = d[:, None] * pi_t
        return jnp.einsum("sa,sab->b", q, mdp.transition), q

    _, q = jax.lax.scan(step, mdp.initial, pi)
    return q


def su_matrix(mdp: TabularMDP, num_u: int) -> jax.Array:
    """float [S, U]: indicator that state s has sensitive value u."""
    return jax.nn.one_hot(mdp.u, num_u)


def exact_metrics(mdp: TabularMDP, pi: jax.Array, num_u: int) -> ExactMetrics:
    q = state_action_distribution(mdp, pi)
    m = joint_metrics(mdp, q, num_u)
    return ExactMetrics(m["return"], m["mi_per_t"], m["action_given_u"], q)


def joint_metrics(mdp: TabularMDP, q: jax.Array, num_u: int) -> dict:
    """Exact figures of a state-action distribution q_t(s, a) float [T, S, A] (any policy,
    e.g. one averaged over noise paths): return, I(a_t;u_t), I(a_t;s_t) per t, q(a_t|u_t)."""
    joint_au = jnp.einsum("tsa,su->tau", q, su_matrix(mdp, num_u))  # [T, A, U]
    pu = jnp.sum(joint_au, axis=1)  # [T, U]
    return {
        "return": jnp.sum(q * mdp.reward[None]),
        "mi_per_t": mi_from_joint(joint_au),
        "mi_state_per_t": mi_from_joint(jnp.swapaxes(q, 1, 2)),
        "action_given_u": jnp.swapaxes(joint_au, 1, 2) / jnp.where(pu > 0, pu, 1.0)[..., None],
    }


def exact_log_ratio(mdp: TabularMDP, pi: jax.Array, num_u: int) -> jax.Array:
    """float [T, A, U]: log q(u_t|a_t) - log q(u_t), the exact R(u_t, a_t) of the policy."""
    q = state_action_distribution(mdp, pi)
    joint = jnp.einsum("tsa,su->tau", q, su_matrix(mdp, num_u))
    pa = jnp.sum(joint, axis=2, keepdims=True)
    pu = jnp.sum(joint, axis=1, keepdims=True)
    safe = lambda z: jnp.log(jnp.where(z > 0, z, 1.0))
    return safe(joint) - safe(pa) - safe(pu)
