"""Mutual information of discrete variables: exact (from a joint table) and plug-in.

All values are in nats.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def mi_from_joint(joint: jax.Array) -> jax.Array:
    """I(A;U) of a joint probability table float [..., A, U] (rows/cols may be zero)."""
    joint = joint / jnp.sum(joint, axis=(-2, -1), keepdims=True)
    pa = jnp.sum(joint, axis=-1, keepdims=True)
    pu = jnp.sum(joint, axis=-2, keepdims=True)
    ratio = joint / jnp.where(pa * pu > 0, pa * pu, 1.0)
    terms = jnp.where(joint > 0, joint * jnp.log(jnp.where(joint > 0, ratio, 1.0)), 0.0)
    return jnp.sum(terms, axis=(-2, -1))


def joint_counts(a: jax.Array, u: jax.Array, num_a: int, num_u: int) -> jax.Array:
    """float [A, U] counts of the pairs (a_i, u_i) of two int vectors of equal length."""
    return jnp.zeros((num_a, num_u)).at[a, u].add(1.0)


def plugin_mi(a: jax.Array, u: jax.Array, num_a: int, num_u: int, miller_madow: bool = False) -> jax.Array:
    """Plug-in estimate of I(A;U) from paired samples int [N].

    With ``miller_madow`` the first-order bias (K_AU - K_A - K_U + 1) / (2N) is subtracted,
    where K are the numbers of occupied cells (Miller 1955, applied to the three entropies).
    """
    counts = joint_counts(a, u, num_a, num_u)
    mi = mi_from_joint(counts)
    if miller_madow:
        n = a.shape[0]
        k_au = jnp.sum(counts > 0)
        k_a = jnp.sum(jnp.sum(counts, 1) > 0)
        k_u = jnp.sum(jnp.sum(counts, 0) > 0)
        mi = mi - (k_au - k_a - k_u + 1) / (2.0 * n)
    return mi


def plugin_mi_per_t(a: jax.Array, u: jax.Array, num_a: int, num_u: int, miller_madow: bool = False) -> jax.Array:
    """float [T]: plug-in I(a_t;u_t) per timestep from int [N, T] samples."""
    return jax.vmap(lambda at, ut: plugin_mi(at, ut, num_a, num_u, miller_madow), in_axes=(1, 1))(a, u)
