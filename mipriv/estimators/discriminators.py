"""Discriminators p_psi(u_t|a_t) and marginals p_psi(u_t) giving R_psi(u_t,a_t) (paper section 3.1).

Tabular: the minibatch's empirical frequency table of (a_t, u_t) for each t (paper 5.1:
"we use empirical frequencies of u_t, a_t over a minibatch to compute p(u_t, a_t)").

Gaussian MLP (paper 5.4, continuous u): p_psi(u_t|a_t) is a Gaussian whose mean and log-std an
MLP computes from (one-hot a_t, one-hot t), trained by maximum likelihood alongside the policy;
p(u_t) is the Gaussian with the batch's moments at t.

:class:`ScorePG` uses either through one interface (``estimator.discriminator``):
``init(key) -> state`` (a pytree kept in the training state, so checkpoints carry it),
``log_ratio(state, a, u) -> float [B, T]``, ``update(state, a, u) -> (state, metrics)``
and ``batch_mi(state, a, u) -> (mi [T] for the metrics, mi [T] for the dual step)``.
"""

from __future__ import annotations

from typing import Sequence

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax

from mipriv.errors import UserError
from mipriv.information import joint_counts, mi_from_counts
from mipriv.networks import MLP, time_features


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


class TabularDiscriminator:
    """The batch's frequency table (no state): :func:`tabular_log_ratio` and the plug-in MI."""

    def __init__(self, num_a: int, num_u: int, pseudocount: float, leave_one_out: bool, miller_madow: bool):
        self.num_a, self.num_u = num_a, num_u
        self.pseudocount, self.leave_one_out, self.miller_madow = pseudocount, leave_one_out, miller_madow

    def init(self, key):
        return ()

    def log_ratio(self, state, a, u):
        counts = joint_counts(a, u, self.num_a, self.num_u)
        return tabular_log_ratio(a, u, self.num_a, self.num_u, self.pseudocount, counts, self.leave_one_out)

    def update(self, state, a, u):
        return state, {}

    def batch_mi(self, state, a, u):
        """Plug-in I(a_t;u_t) of the batch; the dual step's with Miller-Madow if configured."""
        counts = joint_counts(a, u, self.num_a, self.num_u)  # [T, A, U]
        return mi_from_counts(counts), mi_from_counts(counts, miller_madow=self.miller_madow)


class GaussianDiscState(struct.PyTreeNode):
    params: dict
    opt_state: optax.OptState


def _standardize(u: jax.Array):
    """z = (u - m_t) / s_t with the batch's moments along axis 0 (u float [B, T])."""
    m = jnp.mean(u, axis=0, keepdims=True)
    s = jnp.std(u, axis=0, keepdims=True) + 1e-6
    return (u - m) / s


class GaussianMLPDiscriminator:
    """p_psi(u_t|a_t) = N(m_t + s_t mu_psi(a_t, t), (s_t sigma_psi(a_t, t))^2), p(u_t) = N(m_t, s_t^2).

    (m_t, s_t) are the batch's moments of u_t (the paper's Gaussian marginal). The MLP models
    the standardised z = (u - m_t)/s_t, so the log-ratio is scale-free:
        R_psi(u_t, a_t) = log N(z; mu_psi, sigma_psi^2) - log N(z; 0, 1)
    (the Jacobian 1/s_t cancels). Each iteration takes ``steps`` Adam steps on the batch's
    negative log-likelihood; :class:`ScorePG` computes R with the state *before* the update,
    so a trajectory's R does not depend on its own draw through psi.
    """

    def __init__(self, num_a: int, horizon: int, hidden: Sequence[int] = (32, 32), lr: float = 1e-2, steps: int = 1):
        self.num_a, self.T, self.steps = num_a, horizon, steps
        self.net = MLP(tuple(hidden), 2, out_scale=0.01)
        self.tx = optax.adam(lr)

    def _features(self, a):
        t = jnp.broadcast_to(jnp.arange(a.shape[-1]), a.shape)
        return jnp.concatenate([jax.nn.one_hot(a, self.num_a), time_features(t, self.T)], -1)

    def init(self, key) -> GaussianDiscState:
        params = self.net.init(key, self._features(jnp.zeros((1, self.T), jnp.int32)))
        return GaussianDiscState(params=params, opt_state=self.tx.init(params))

    def conditional(self, params, a):
        """(mu, log_sigma) float [B, T] of the standardised u given (a_t, t)."""
        out = self.net.apply(params, self._features(a))
        return out[..., 0], jnp.clip(out[..., 1], -5.0, 3.0)

    def _log_cond(self, params, a, z):
        mu, log_sigma = self.conditional(params, a)
        return jax.scipy.stats.norm.logpdf(z, mu, jnp.exp(log_sigma))

    def log_ratio(self, state, a, u):
        z = _standardize(u)
        return self._log_cond(state.params, a, z) - jax.scipy.stats.norm.logpdf(z)

    def update(self, state, a, u):
        z = jax.lax.stop_gradient(_standardize(u))
        loss_fn = lambda p: -jnp.mean(self._log_cond(p, a, z))

        def step(st, _):
            loss, grads = jax.value_and_grad(loss_fn)(st.params)
            upd, opt = self.tx.update(grads, st.opt_state, st.params)
            return GaussianDiscState(optax.apply_updates(st.params, upd), opt), loss

        state, losses = jax.lax.scan(step, state, None, length=self.steps)
        return state, {"loss_discriminator": losses[0]}

    def batch_mi(self, state, a, u):
        """Batch mean of R_psi per t: the trained discriminator's estimate of I(a_t;u_t)."""
        mi = jnp.mean(self.log_ratio(state, a, u), axis=0)
        return mi, mi


def gaussian_mi(a: jax.Array, u: jax.Array, num_a: int) -> jax.Array:
    """I(a;u) under the Gaussian discriminator fitted by maximum likelihood: float [...].

    For samples a int [N, ...], u float [N, ...] (trailing axes, e.g. t, give one value each):
    the MLE of p(u|a) = N(mu_a, s_a^2) is each action's sample moments, that of p(u) the
    pooled ones, and the sample mean of log p(u|a) - log p(u) is then
        I_G = 1/2 log s^2 - sum_a p_a 1/2 log s_a^2.
    This is the optimum of the Gaussian-MLP discriminator's training (its inputs are one-hot,
    so it can fit any per-(a, t) moments): a discriminator trained afresh, to convergence.
    It is exact when u given a is Gaussian and u itself is Gaussian; for a Gaussian mixture it
    exceeds the true MI by the negentropy of the mixture. Actions seen fewer than twice
    contribute nothing (their variance is taken as the pooled one).
    """
    onehot = jax.nn.one_hot(a, num_a, axis=-1)  # [N, ..., A]
    n_a = jnp.sum(onehot, axis=0)
    mean_a = jnp.sum(onehot * u[..., None], 0) / jnp.maximum(n_a, 1.0)
    var_a = jnp.sum(onehot * (u[..., None] - mean_a) ** 2, 0) / jnp.maximum(n_a, 1.0)
    var = jnp.var(u, axis=0)[..., None]
    var_a = jnp.where(n_a >= 2, jnp.maximum(var_a, 1e-12), var)
    p_a = n_a / a.shape[0]
    return 0.5 * jnp.sum(p_a * (jnp.log(var) - jnp.log(var_a)), axis=-1)


def make_discriminator(cfg, env):
    """The discriminator named by ``cfg.estimator.discriminator`` for ``env``."""
    est = cfg.estimator
    kind = str(est.discriminator)
    if kind == "tabular":
        if env.num_u is None:
            raise UserError("estimator.discriminator=tabular needs a discrete u; this env's u is continuous "
                            "(use estimator.discriminator=gaussian_mlp)")
        return TabularDiscriminator(int(env.num_actions), int(env.num_u), float(est.pseudocount),
                                    bool(est.leave_one_out), cfg.lagrange.mi_estimate == "plugin_mm")
    if kind == "gaussian_mlp":
        if env.num_u is not None:
            raise UserError("estimator.discriminator=gaussian_mlp models a continuous u; this env's u is discrete "
                            "(use estimator.discriminator=tabular)")
        return GaussianMLPDiscriminator(int(env.num_actions), int(env.horizon), tuple(est.disc_hidden),
                                        float(est.disc_lr), int(est.disc_steps))
    raise UserError(f"unknown estimator.discriminator {kind!r}")
