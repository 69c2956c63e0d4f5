"""Inverse-CDF sampling from discrete distributions (one uniform per draw)."""

from __future__ import annotations

import jax.numpy as jnp


def inverse_cdf_sample(probs, uniform):
    """Index k ~ probs float [..., K] (unnormalised is fine) from uniforms in [0, 1) float [...].

    k = #{j : cdf_j <= v} with v = u * total kept strictly below total, so the chosen cell
    always has positive probability (cdf_{k-1} <= v < cdf_k), also for u = 0 exactly and
    for rows with trailing zeros. On CPU this is much cheaper than K Gumbel variates.
    """
    cdf = jnp.cumsum(probs, axis=-1)
    total = cdf[..., -1:]
    v = jnp.minimum(uniform[..., None] * total, jnp.nextafter(total, jnp.zeros_like(total)))
    return jnp.sum(cdf <= v, axis=-1).astype(jnp.int32)
