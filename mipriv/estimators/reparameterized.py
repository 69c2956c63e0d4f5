"""Reparameterised truncated MI term of Algorithm 3 (paper section 4.3 and 5.5).

From r start states (x_l, u_l) subsampled from the batch, roll the current policy out for k
steps through the differentiable simulator (the un-wrapped env's ``step``; no auto-reset),
with reparameterised actions a = tanh(mu_phi(s) + sigma_phi(s) * zeta), and score the
action prefixes with the predictor:

    I = mean_{l, c <= k} [ log p_psi(u_l | a'_{l,1:c}) - log p(u_l) ]          (Algorithm 3)

(or, ``mi.term=posterior_kl``, mean_{l, c} KL(p_psi(. | a'_{l,1:c}) || p(u)): the same I for the
posterior predictor, never below 0 for a wrong one; :func:`mipriv.estimators.predictor.mi_scores`)

with psi stop-gradiented, so d I / d phi flows through the actions *and* through the
simulated states they lead to (the path-wise estimator of section 4.3). Steps after the
env reports ``done`` or past the episode end T are masked out. Truncating the unroll at k
steps is what keeps the variance of this gradient under control (appendix "Control of
Variance with Truncated Predictor").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mipriv.estimators.predictor import mi_scores, predictor_log_probs, truncated_mi_estimate


@jax.custom_vjp
def finite_cotangent(x):
    """Identity whose backward pass replaces non-finite cotangent entries by 0.

    Around each simulated step's inputs it confines a NaN/inf that the simulator's reverse pass
    produces at a degenerate contact configuration (seen on the MJX pusher at GPU batch sizes) to the
    one rollout and step it came from, instead of poisoning the whole batch's d I / d phi."""
    return x


def _finite_fwd(x):
    return x, None


def _finite_bwd(_, g):
    clean = lambda c: jnp.where(jnp.isfinite(c), c, 0.0) if jnp.issubdtype(c.dtype, jnp.inexact) else c
    return (jax.tree.map(clean, g),)


finite_cotangent.defvjp(_finite_fwd, _finite_bwd)


def unroll_actions(env, policy_action, start, t0, k: int, horizon: int, key, remat: bool = False):
    """k differentiable steps of ``env`` (un-wrapped: brax State -> State) from ``start``.

    ``policy_action(obs, zeta) -> action`` is the reparameterised policy. Returns
    (actions float [k, A], t_index int [k], mask float [k]): mask_c = 1 while the episode is
    alive before step c and t0 + c < horizon. ``remat``: the reverse pass recomputes each
    physics step from its input state (``jax.checkpoint``) instead of storing the step's
    intermediates (contacts, solver iterates): memory per step falls to one state, for about
    one more forward step of time. Each step's inputs pass through :func:`finite_cotangent`.
    """
    step = jax.checkpoint(env.step) if remat else env.step

    def body(carry, zeta):
        s, alive, t = carry
        a = policy_action(s.obs, zeta)
        s2 = step(finite_cotangent(s), finite_cotangent(a))
        valid = alive * (t < horizon).astype(jnp.float32)
        alive2 = alive * (1.0 - s2.done.astype(jnp.float32))
        return (s2, alive2, t + 1), (a, t, valid)

    zetas = jax.random.normal(key, (k, env.action_size))
    _, (actions, t_index, mask) = jax.lax.scan(body, (start, jnp.float32(1.0), jnp.asarray(t0, jnp.int32)), zetas)
    return actions, t_index, mask


def unroll_batch(env, policy_action, starts, t0, k: int, horizon: int, key, remat: bool = False):
    """:func:`unroll_actions` from each of the r start states ``starts`` (t0 int [r]), one key each:
    (actions [r, k, A], t_index [r, k], mask [r, k])."""
    keys = jax.random.split(key, t0.shape[0])
    return jax.vmap(lambda s, t, kk: unroll_actions(env, policy_action, s, t, k, horizon, kk, remat))(starts, t0, keys)


def with_prefix(history, actions, t_index):
    """The episode's action sequence float [T, A] seen at the unroll's last step: the start state's
    recorded rows (< t0; later rows are zero) with the k unrolled actions written at rows ``t_index``
    (those >= T dropped). The recorded rows are data (stop-gradient); d/d phi flows through the
    unrolled ones only."""
    return jax.lax.stop_gradient(history).at[t_index].set(actions, mode="drop")


def prefix_log_probs(predictor_apply, params, history, actions, t_index):
    """log p_psi(. | a_{1:t}) float [r, k, num_u] at the unroll's positions t = t_index [r, k], the
    predictor reading the whole prefix (:func:`with_prefix` of ``history`` [r, T, A]); its causal
    mask keeps the zero rows after t out of position t's prediction."""
    T = history.shape[-2]
    seq = jax.vmap(with_prefix)(history, actions, t_index)  # [r, T, A]
    positions = jnp.broadcast_to(jnp.arange(T, dtype=jnp.int32), seq.shape[:-1])
    log_p = predictor_log_probs(predictor_apply, params, seq, positions)  # [r, T, num_u]
    return jnp.take_along_axis(log_p, jnp.clip(t_index, 0, T - 1)[..., None], axis=1)


def truncated_mi_term(env, policy_action, predictor_apply, predictor_params, starts, t0, u, k: int, horizon: int,
                      num_u: int, key, remat: bool = False, history=None, valid=None, term: str = "likelihood",
                      grad_temperature: float = 1.0):
    """Algorithm 3's approximate MI I over r rollouts (scalar), and the rollouts' (actions, t, mask).

    ``starts`` is a batch [r] of un-wrapped env states, ``t0`` int [r] their timesteps and
    ``u`` int [r] their sensitive values; p(u) is the uniform prior 1/num_u (u is drawn fairly
    at every reset in both robotics envs). ``history`` float [r, T, A] (``mi.context=episode``):
    the episode's actions before each start; the predictor then scores u from the whole prefix
    a_{1:t} (:func:`prefix_log_probs`) instead of the unroll's actions alone, and ``valid`` float [r]
    weights out starts whose history is incomplete (an episode begun part-way). ``term``: each
    position's score (``mi.term``, :func:`mi_scores`): Algorithm 3's 'likelihood' or 'posterior_kl'.
    ``grad_temperature`` T != 1 (``mi.grad_temperature``): the same value, but its gradient is T times
    that of the score of the tempered predictor log_softmax(log p_psi / T), which does not saturate
    as p_psi -> 1 (:func:`scored_mi`)."""
    actions, t_index, mask = unroll_batch(env, policy_action, starts, t0, k, horizon, key, remat)
    params = jax.lax.stop_gradient(predictor_params)
    if history is None:
        log_p = predictor_log_probs(predictor_apply, params, actions, t_index)  # [r, k, num_u]: the unroll's actions alone
    else:
        log_p = prefix_log_probs(predictor_apply, params, history, actions, t_index)
    if valid is not None:
        mask = mask * jnp.asarray(valid, mask.dtype)[:, None]
    mi = scored_mi(log_p, u, t_index, num_u, mask, term, grad_temperature)
    return mi, (actions, t_index, mask)


def scored_mi(log_p, u, t_index, num_u: int, mask, term: str = "likelihood", grad_temperature: float = 1.0):
    """Algorithm 3's approximate MI from the predictor's log-probabilities [r, k, num_u] (the mean score,
    ``mi_scores``, over unmasked positions). T = ``grad_temperature`` != 1 (a static Python float): the
    same value, with the gradient of T x the score of log_softmax(log_p / T) instead; for the likelihood
    score per logit (onehot(u) - p_T) rather than (onehot(u) - p): about equal near p = 1/2, not vanishing
    as p -> 1 (each position reweighted, its sign kept for binary u). Meant for 'likelihood' only
    (validate_robotics refuses it with 'posterior_kl', whose tempered gradient is ~T x weaker near 1/2)."""
    log_p_u = -jnp.log(float(num_u))
    mi = truncated_mi_estimate(mi_scores(log_p, u, t_index, log_p_u, term), 0.0, mask)
    if grad_temperature == 1.0:
        return mi
    log_pt = jax.nn.log_softmax(log_p / grad_temperature, axis=-1)
    mi_t = grad_temperature * truncated_mi_estimate(mi_scores(log_pt, u, t_index, log_p_u, term), 0.0, mask)
    return jax.lax.stop_gradient(mi) + (mi_t - jax.lax.stop_gradient(mi_t))


def truncated_mi_curve(env, policy_action, predictor_apply, predictor_params, starts, t0, u, ks, horizon: int,
                       num_u: int, key, remat: bool = False, term: str = "likelihood"):
    """I of Algorithm 3 for every horizon k in ``ks`` (float [len(ks)]) from ONE unroll of max(ks) steps:
    I_k averages the first k positions. Differentiating this vector (``jax.jacrev``) gives the MI
    gradient for every k with one reverse-mode program (the appendix's gradient-norm-vs-k figure)."""
    kmax = max(ks)
    actions, t_index, mask = unroll_batch(env, policy_action, starts, t0, kmax, horizon, key, remat)
    params = jax.lax.stop_gradient(predictor_params)
    scores = mi_scores(predictor_log_probs(predictor_apply, params, actions, t_index), u, t_index,
                       -jnp.log(float(num_u)), term)  # [r, kmax]
    positions = jnp.arange(kmax)
    return jnp.stack([truncated_mi_estimate(scores, 0.0, mask * (positions < k)) for k in ks])
