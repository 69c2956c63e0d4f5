"""Model-based score-function estimator of grad_phi I(a_t; u_t) (paper eq. 4, Appendix A, Algorithm 1).

For a fixed discriminator ratio R_psi(u_t, a_t) = log p_psi(u_t|a_t) - log p_psi(u_t),

    grad E[R_psi(u_t, a_t)] = E[ R_psi(u_t, a_t) ( grad log q(a_t|s_t)
                                  + sum_{t'<t} grad log q(s_{t'+1}|s_{t'}) ) ],

where q(s'|s) = sum_a' q(a'|s) p(s'|s,a') is the policy's state-transition marginal and
(Appendix A)  grad log q(s'|s) = E_{a'~q(.|s)}[ p(s'|s,a') / q(s'|s) * grad log q(a'|s) ].

The per-transition term w_{t'} pairs the density ratio of the transition t' -> t'+1 with
the score of an action at t'. Which action enters is the ``variant``:

- ``marginal``: the expectation over a' computed exactly (sum over the discrete actions),
  i.e. grad log q(s_{t'+1}|s_{t'}). Unbiased; the default.
- ``resampled``: a single fresh a' ~ q(.|s_{t'}), drawn independently of s_{t'+1}, as in
  the expectation above. Unbiased, noisier.
- ``paper``: the trajectory's own a_{t'} (Algorithm 1 read literally: w_t = g_t p(x_{t+1}|
  a_t, x_t, u_t) / v). That a_{t'} was drawn jointly with s_{t'+1}, so E[ratio * score |
  s, s'] = grad q(s'|s) / q(s'|s)^2 instead of grad log q(s'|s): biased whenever
  q(s'|s) < 1 (tests/test_estimators.py measures the bias against the exact gradient).
- ``reinforce``: the plain score sum_{t'<t} grad log q(a_{t'}|s_{t'}); unbiased, model-free.

Every variant is linear in the scores, so it is computed as the gradient of one surrogate
with stop-gradient coefficients (one backward pass, no per-sample gradients).
Shapes: B trajectories, T steps, A actions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

VARIANTS = ("marginal", "resampled", "paper", "reinforce")


def transition_log_marginal(log_pi: jax.Array, trans_logp: jax.Array) -> jax.Array:
    """log q(s_{t+1}|s_t) = log sum_a' q(a'|s_t) p(s_{t+1}|s_t, a'); inputs float [..., A]."""
    return jax.nn.logsumexp(log_pi + trans_logp, axis=-1)


def transition_scores(
    log_pi: jax.Array,
    actions: jax.Array,
    trans_logp: jax.Array,
    variant: str,
    key: jax.Array | None = None,
) -> jax.Array:
    """Per-transition surrogate terms c [B, T] whose gradient is w_t * grad log q(a_t|s_t).

    Args:
      log_pi: float [B, T, A] log q(.|s_t), differentiable in phi.
      actions: int [B, T] the trajectory's actions a_t.
      trans_logp: float [B, T, A] log p(s_{t+1}|s_t, a') for every a' (constant).
      variant: one of VARIANTS.
      key: PRNG key, needed by ``resampled``.
    """
    log_pi_a = jnp.take_along_axis(log_pi, actions[..., None], -1)[..., 0]
    if variant == "marginal":
        return transition_log_marginal(log_pi, trans_logp)
    if variant == "reinforce":
        return log_pi_a
    log_marg = jax.lax.stop_gradient(transition_log_marginal(log_pi, trans_logp))
    if variant == "paper":
        trans_a = jnp.take_along_axis(trans_logp, actions[..., None], -1)[..., 0]
        weight = jnp.exp(trans_a - log_marg)
        return jax.lax.stop_gradient(weight) * log_pi_a
    if variant == "resampled":
        if key is None:
            raise ValueError("the 'resampled' variant needs a PRNG key")
        fresh = jax.random.categorical(key, jax.lax.stop_gradient(log_pi))
        trans_f = jnp.take_along_axis(trans_logp, fresh[..., None], -1)[..., 0]
        log_pi_f = jnp.take_along_axis(log_pi, fresh[..., None], -1)[..., 0]
        weight = jnp.exp(trans_f - log_marg)
        return jax.lax.stop_gradient(weight) * log_pi_f
    raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")


def leave_one_out_baseline(ratio: jax.Array) -> jax.Array:
    """float [B, T]: for each trajectory the mean of R_t over the other B-1 trajectories."""
    b = ratio.shape[0]
    return (jnp.sum(ratio, axis=0, keepdims=True) - ratio) / jnp.maximum(b - 1, 1)


def model_based_mi_surrogate(
    log_pi: jax.Array,
    actions: jax.Array,
    trans_logp: jax.Array,
    ratio: jax.Array,
    lam: jax.Array,
    variant: str = "marginal",
    baseline: bool = False,
    key: jax.Array | None = None,
) -> jax.Array:
    """Scalar whose gradient estimates grad_phi sum_t lam_t I(a_t; u_t) (paper eq. 4).

    surrogate = 1/B sum_b sum_t lam_t sg(R_bt - b_bt) (log q(a_bt|s_bt) + sum_{t'<t} c_bt')

    Args:
      log_pi: float [B, T, A]; actions: int [B, T]; trans_logp: float [B, T, A] (entry t is
        the transition t -> t+1; the last step's is unused).
      ratio: float [B, T] R_psi(u_t, a_t), treated as a constant.
      lam: float [T] Lagrange multipliers, treated as constants.
      baseline: subtract the leave-one-out batch mean of R_t (keeps the estimator unbiased
        because E[grad log q(a_t, s_{1:t})] = 0).
    """
    ratio = jax.lax.stop_gradient(ratio)
    if baseline:
        ratio = ratio - leave_one_out_baseline(ratio)
    coef = ratio * jax.lax.stop_gradient(lam)[None, :]
    log_pi_a = jnp.take_along_axis(log_pi, actions[..., None], -1)[..., 0]
    c = transition_scores(log_pi, actions, trans_logp, variant, key)
    # sum_{t'<t} c_t' is an exclusive cumulative sum along time.
    history = jnp.cumsum(c, axis=1) - c
    return jnp.mean(jnp.sum(coef * (log_pi_a + history), axis=1))


def reward_surrogate(log_pi_a: jax.Array, advantages: jax.Array) -> jax.Array:
    """Scalar whose gradient is the REINFORCE-with-baseline estimate of grad E[R]/T.

    Algorithm 1 averages g_t A_t over the B*T samples (g_2 = 1/(BT) sum g'_2); advantages
    A_t = G_t - theta(s_t) are constants (float [B, T]).
    """
    return jnp.mean(log_pi_a * jax.lax.stop_gradient(advantages))
