"""Model-free score-function estimator of grad_phi I(tau_a, tau_x; tau_u) (paper section 3.3, Algorithm 2).

With a predictor p_psi(tau_u | tau_a, tau_x) and a marginal p_psi(tau_u),
R_psi(tau) = log p_psi(tau_u | tau_a, tau_x) - log p_psi(tau_u), and

    grad E[R_psi(tau)] = E[ R_psi(tau) grad log q_phi(tau) ] = E[ R_psi(tau) sum_t grad log q(a_t|s_t) ]

(the dynamics drop out of the trajectory score, so no model is needed; the derivative of R
itself has zero mean when p_psi matches q). The quantity upper-bounds I(a_t; u_t) for every t
but can be loose (the u-shielded appendix). Linear in the scores: one surrogate, one backward pass.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mipriv.estimators.model_based import leave_one_out_baseline


def model_free_mi_surrogate(log_pi_a: jax.Array, ratio: jax.Array, lam, baseline: bool = False) -> jax.Array:
    """Scalar whose gradient estimates lam * grad I(tau_a, tau_x; tau_u).

    Args:
      log_pi_a: float [B, T] log q(a_t|s_t) of the trajectories' actions (differentiable).
      ratio: float [B] R_psi(tau) per trajectory (treated as a constant).
      lam: scalar multiplier (constant).
      baseline: subtract the leave-one-out batch mean of R (unbiased: E[grad log q(tau)] = 0).
    """
    r = jax.lax.stop_gradient(ratio)
    if baseline:
        r = r - leave_one_out_baseline(r[:, None])[:, 0]
    return jax.lax.stop_gradient(lam) * jnp.mean(r * jnp.sum(log_pi_a, axis=1))


def trajectory_features(x: jax.Array, actions: jax.Array, num_actions: int) -> jax.Array:
    """float [B, T*(1+A)]: public states x_1..x_T [B, T] and one-hot actions a_1..a_T [B, T],
    flattened: the input of a predictor p_psi(tau_u | tau_a, tau_x). (Not the policy's
    observation, which may contain u.)"""
    feats = jnp.concatenate([x[..., None].astype(jnp.float32), jax.nn.one_hot(actions, num_actions)], axis=-1)
    return feats.reshape(feats.shape[0], -1)
