"""Lagrange multipliers for the per-timestep constraints I(a_t;u_t) <= eps_t (paper eq. 3).

A fixed multiplier vector is the special case of a zero dual step size. With a budget the
multipliers follow projected dual ascent on  min_{lam>=0} max_phi E[R] - sum_t lam_t (I_t - eps_t)
(the paper's "coordinate descent" on lambda): lam_t <- clip(lam_t + eta (I_t - eps_t), 0, lam_max).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class LagrangeState(NamedTuple):
    lam: jax.Array  # float [T]
    mi_avg: jax.Array  # float [T] smoothed estimate of I(a_t; u_t) that the dual step uses


def init_lagrange(lam0: jax.Array) -> LagrangeState:
    lam0 = jnp.asarray(lam0, jnp.float32)
    return LagrangeState(lam=lam0, mi_avg=jnp.zeros_like(lam0))


def dual_ascent_update(
    state: LagrangeState,
    mi_estimate: jax.Array,
    eps: jax.Array,
    lr: jax.Array,
    lam_max: float,
    ema: float = 0.0,
    first: jax.Array | bool = False,
) -> LagrangeState:
    """One projected dual-ascent step. ``lr`` = 0 keeps lambda fixed (a fixed-lambda arm).

    ``mi_estimate`` float [T] is this iteration's estimate of I(a_t;u_t); it is smoothed as
    mi_avg <- ema * mi_avg + (1 - ema) * estimate (initialised with the first estimate).
    """
    mi_avg = jnp.where(first, mi_estimate, ema * state.mi_avg + (1.0 - ema) * mi_estimate)
    lam = jnp.clip(state.lam + lr * (mi_avg - eps), 0.0, lam_max)
    return LagrangeState(lam=lam, mi_avg=mi_avg)
