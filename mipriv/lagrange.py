"""Lagrange multipliers for the per-timestep constraints I(a_t;u_t) <= eps_t (paper eq. 3).

A fixed multiplier vector is the special case of a zero dual step size. With a budget the
multipliers follow projected dual ascent on  min_{lam>=0} max_phi E[R] - sum_t lam_t (I_t - eps_t)
(the paper's "coordinate descent" on lambda): lam_t <- clip(lam_t + eta (I_t - eps_t), 0, lam_max).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


def starting_multipliers(lam_init: float, eps) -> list[float]:
    """The multipliers a budget arm or sweep member starts at, per timestep: ``lagrange.lam_init``, but 0
    where eps_t is not finite (inf: unconstrained). MI-PPO holds an unconstrained member's PID state at
    ``init_pid(lam0)`` on every step (``pid_select``), so a starting lam_init would train it at that
    lambda throughout (session 55's eps=inf member of a lam_init=7 sweep did: reward 113.9, not an
    unconstrained policy); dual ascent would only take it to 0 at its first step."""
    return [float(lam_init) if math.isfinite(float(e)) else 0.0 for e in eps]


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


class PIDState(NamedTuple):
    """State of the PID Lagrangian (Algorithm 4; Stooke et al. 2020). All fields share one shape [...].

    ``prev_error`` holds delta_prev = I_prev - eps of the previous update. With a fixed budget eps
    the paper's derivative term max{0, I - I_prev} equals max{0, delta - delta_prev}, which is what
    ``pid_update`` computes; before the first update delta_prev = 0, i.e. I_prev is taken to be eps.
    """

    integral: jax.Array  # float [...] sigma, the integrated error, kept >= 0
    prev_error: jax.Array  # float [...] delta of the previous update
    lam: jax.Array  # float [...] current multiplier, >= 0


def init_pid(lam0, ki=None) -> PIDState:
    """PID state with multiplier ``lam0`` (clipped at 0) and no accumulated error; with the integral
    gain ``ki`` (> 0), the integral starts at lam0 / ki instead of 0, so that lambda stays at lam0 while
    I = eps. Algorithm 4's lambda is not state (each update recomputes it from the integral), so a
    starting multiplier (``lagrange.lam_init``) otherwise lasts one update only."""
    lam0 = jnp.maximum(jnp.asarray(lam0, jnp.float32), 0.0)
    integral = jnp.zeros_like(lam0) if not ki else lam0 / jnp.float32(ki)
    return PIDState(integral=integral, prev_error=jnp.zeros_like(lam0), lam=lam0)


def pid_update(state: PIDState, measurement, eps, kp=1.0, ki=0.1, kd=0.001) -> PIDState:
    """One PID-Update of Algorithm 4 (paper appendix), elementwise over [...], so it jits and vmaps over eps:

        delta  = I - eps
        d      = max{0, I - I_prev}            (= max{0, delta - delta_prev} for a fixed eps)
        sigma  = max{0, sigma + delta}
        lambda = max{0, k_p delta + k_i sigma + k_d d}

    ``measurement`` is the (truncated) MI estimate I after this gradient step; the paper's gains are
    k_p, k_i, k_d = 1, 0.1, 0.001 (PPO hyperparameter table). An infinite budget eps = inf (the
    unconstrained member of a sweep) keeps lambda at 0.
    """
    measurement = jnp.asarray(measurement, jnp.float32)
    delta = measurement - jnp.asarray(eps, jnp.float32)
    change = delta - state.prev_error  # nan only for eps = inf (inf - inf): no constraint, no D term
    derivative = jnp.where(jnp.isnan(change), 0.0, jnp.maximum(0.0, change))
    return _pid_step(state, delta, derivative, kp, ki, kd)


def pid_hold(state: PIDState, kp=1.0, ki=0.1) -> PIDState:
    """Algorithm 4's update with the previous measurement repeated (``mi.hold_pid``): delta =
    delta_prev, so the derivative term is 0, sigma = max{0, sigma + delta}, lambda = max{0, k_p delta +
    k_i sigma}. Equals ``pid_update(state, delta_prev + eps, eps, kp, ki, kd)`` without the round trip
    through eps (an eps = inf member's delta_prev is 0: it is never updated)."""
    return _pid_step(state, state.prev_error, 0.0, kp, ki, 0.0)


def _pid_step(state: PIDState, delta, derivative, kp, ki, kd) -> PIDState:
    """Algorithm 4's integral and multiplier from this update's error delta and derivative term."""
    integral = jnp.maximum(0.0, state.integral + delta)
    lam = jnp.maximum(0.0, kp * delta + ki * integral + kd * derivative)
    return PIDState(integral=integral, prev_error=delta, lam=lam)
