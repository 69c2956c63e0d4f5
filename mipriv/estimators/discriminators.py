"""Discriminators p_psi(u_t|a_t) and marginals p_psi(u_t) giving R_psi(u_t,a_t) (paper section 3.1).

Tabular: the minibatch's empirical frequency table of (a_t, u_t) for each t (paper 5.1:
"we use empirical frequencies of u_t, a_t over a minibatch to compute p(u_t, a_t)").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mipriv.information import joint_counts


def tabular_log_ratio(
    a: jax.Array,
    u: jax.Array,
    num_a: int,
    num_u: int,
    pseudocount: float = 0.0,
    counts: jax.Array | None = None,
    leave_one_out: bool = False,
) -> jax.Array:
    """float [B, T]: R(u_t, a_t) = log p(u_t|a_t) - log p(u_t) from the batch's counts.

    p(u|a) = (c_au + alpha) / (c_a + alpha U) and p(u) = (c_u + alpha A) / (N + alpha A U)
    (the conditional and marginal of the smoothed joint table).

    Args:
      a, u: int [B, T] actions and sensitive values.
      pseudocount: alpha, added to every (a, u) cell (0 = plain frequencies).
      counts: the batch's float [T, A, U] counts, if already computed.
      leave_one_out: each trajectory's R uses the counts of the other B-1 trajectories, so
        that R_i does not depend on its own draw (a_i, u_i). With the trajectory's own
        sample included, a rare pair gets a large R purely by chance, and the resulting
        gradient pushes every state towards one deterministic action (the plug-in MI of a
        deterministic policy is 0): that is the finite-sample bias of the plug-in MI
        (about (A-1)(U-1)/(2B) nats) acting as an anti-exploration force. Needs alpha > 0.
    """
    if counts is None:
        counts = joint_counts(a, u, num_a, num_u)
    t = jnp.arange(a.shape[1])[None, :]
    c_au = counts[t, a, u]  # [B, T]
    c_a = jnp.sum(counts, axis=2)[t, a]
    c_u = jnp.sum(counts, axis=1)[t, u]
    n = jnp.sum(counts, axis=(1, 2))[None, :]
    if leave_one_out:
        c_au, c_a, c_u, n = c_au - 1.0, c_a - 1.0, c_u - 1.0, n - 1.0
    alpha = pseudocount
    return (
        jnp.log(c_au + alpha)
        - jnp.log(c_a + alpha * num_u)
        - jnp.log(c_u + alpha * num_a)
        + jnp.log(n + alpha * num_a * num_u)
    )
