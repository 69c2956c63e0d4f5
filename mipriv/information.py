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
    """float [..., A, U] counts of the pairs (a_i, u_i) along axis 0 of int arrays [N, ...].

    Computed as a one-hot contraction (a dense matmul, faster than a scatter on CPU).
    """
    return jnp.einsum("n...a,n...u->...au", jax.nn.one_hot(a, num_a), jax.nn.one_hot(u, num_u))


def mi_from_counts(counts: jax.Array, miller_madow: bool = False) -> jax.Array:
    """Plug-in I(A;U) of count tables float [..., A, U].

    With ``miller_madow`` the first-order bias (K_AU - K_A - K_U + 1) / (2N) is subtracted,
    where K are the numbers of occupied cells (Miller 1955, applied to the three entropies).
    """
    mi = mi_from_joint(counts)
    if miller_madow:
        n = jnp.sum(counts, axis=(-2, -1))
        k_au = jnp.sum(counts > 0, axis=(-2, -1))
        k_a = jnp.sum(jnp.sum(counts, -1) > 0, axis=-1)
        k_u = jnp.sum(jnp.sum(counts, -2) > 0, axis=-1)
        mi = mi - (k_au - k_a - k_u + 1) / (2.0 * n)
    return mi


def plugin_mi(a: jax.Array, u: jax.Array, num_a: int, num_u: int, miller_madow: bool = False) -> jax.Array:
    """Plug-in estimate of I(A;U) from paired samples int [N, ...] along axis 0 (see
    :func:`mi_from_counts`); trailing axes (e.g. time) give one estimate each."""
    return mi_from_counts(joint_counts(a, u, num_a, num_u), miller_madow)


def plugin_mi_per_t(a: jax.Array, u: jax.Array, num_a: int, num_u: int, miller_madow: bool = False) -> jax.Array:
    """float [T]: plug-in I(a_t;u_t) per timestep from int [N, T] samples."""
    return plugin_mi(a, u, num_a, num_u, miller_madow)
