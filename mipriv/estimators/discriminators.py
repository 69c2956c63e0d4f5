"""Discriminators p_psi(u_t|a_t) and marginals p_psi(u_t) giving R_psi(u_t,a_t) (paper section 3.1).

Tabular: the minibatch's empirical frequency table of (a_t, u_t) for each t (paper 5.1:
"we use empirical frequencies of u_t, a_t over a minibatch to compute p(u_t, a_t)").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mipriv.information import joint_counts


def tabular_log_ratio(a: jax.Array, u: jax.Array, num_a: int, num_u: int, pseudocount: float = 0.0,
                      counts: jax.Array | None = None) -> jax.Array:
    """float [B, T]: R(u_t, a_t) = log p(u_t|a_t) - log p(u_t) from the batch's own counts.

    Args:
      a, u: int [B, T] actions and sensitive values.
      pseudocount: added to every (a, u) cell before normalising (0 = plain frequencies).
      counts: the batch's float [T, A, U] counts, if already computed.
    """
    if counts is None:
        counts = joint_counts(a, u, num_a, num_u)
    log_c = jnp.log(counts + pseudocount)  # [T, A, U]
    log_ratio = (
        log_c
        - jax.nn.logsumexp(log_c, axis=2, keepdims=True)
        - jax.nn.logsumexp(log_c, axis=1, keepdims=True)
        + jax.nn.logsumexp(log_c, axis=(1, 2), keepdims=True)
    )
    t = jnp.arange(a.shape[1])[None, :]
    return log_ratio[t, a, u]
