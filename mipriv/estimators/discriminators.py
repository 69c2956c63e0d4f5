"""Discriminators p_psi(u_t|a_t) and marginals p_psi(u_t) giving R_psi(u_t,a_t) (paper section 3.1).

Tabular: the minibatch's empirical frequency table of (a_t, u_t) for each t (paper 5.1:
"we use empirical frequencies of u_t, a_t over a minibatch to compute p(u_t, a_t)").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mipriv.information import joint_counts


def tabular_log_ratio(a: jax.Array, u: jax.Array, num_a: int, num_u: int, pseudocount: float = 0.0) -> jax.Array:
    """float [B, T]: R(u_t, a_t) = log p(u_t|a_t) - log p(u_t) from the batch's own counts.

    Args:
      a, u: int [B, T] actions and sensitive values.
      pseudocount: added to every (a, u) cell before normalising (0 = plain frequencies).
    """

    def per_t(at, ut):
        counts = joint_counts(at, ut, num_a, num_u) + pseudocount
        log_joint = jnp.log(counts[at, ut])
        log_a = jnp.log(jnp.sum(counts, axis=1))[at]
        log_u = jnp.log(jnp.sum(counts, axis=0))[ut]
        log_n = jnp.log(jnp.sum(counts))
        return log_joint - log_a - log_u + log_n

    return jax.vmap(per_t, in_axes=(1, 1), out_axes=1)(a, u)
