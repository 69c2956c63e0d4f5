"""Predictor p_psi(u_t | a_{t-k:t}) of the sensitive variable from recent actions (paper section 5.5, Algorithm 3).

A causally masked transformer with learned timestep-specific position embeddings (appendix
"Reparameterised Estimator": "embeddings were learned for positions 1 to T"; trained on windows of
length k from absolute time t to t + k). Position j of a window sees the actions j' <= j only, so one
forward pass scores every prefix: logits[..., j, :] parameterises p_psi(u | a_{t0}, ..., a_{t0+j}).

With the predictor, the (truncated) MI of Algorithm 3 is the Barber-Agakov estimate

    I(a_{t-k:t}; u_t) ~= E[ log p_psi(u_t | a_{t-k:t}) - log p(u_t) ],

a lower bound on the MI for any psi, tight when p_psi is the true posterior. ``fit_predictor`` and
``heldout_mi`` train a fresh predictor by maximum likelihood and evaluate this estimate on held-out
sequences (the paper's full-trajectory evaluation of I(a_{1:t}; u_t), averaged over t).
"""

from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from mipriv.errors import UserError


MATMUL_PRECISIONS = ("default", "high", "highest")

# Predictor positions (sequences x their length) scored per slice by the readings below, which run
# over the leading (sequence) axis in slices of that many under lax.map: one slice's activations
# instead of all of them (the windowed reading of 4,096 ant episodes, 4.1M positions, needed 13 GB at
# once; at 8,192 it could not be allocated on a 24 GB CPU machine, session 51). ~3 KB per position at
# d_model 64, so ~0.4 GB a slice, per policy: a vmapped evaluation of M sweep members holds M slices.
READ_POSITIONS = 2 ** 17


def map_rows(fn, arrays: tuple, positions_per_row: int, max_positions: int | None = None):
    """``fn(*arrays)`` for a ``fn`` that works row by row on the arrays' leading axis, computed in
    slices of ``max(1, max_positions // positions_per_row)`` rows (default :data:`READ_POSITIONS`)
    under ``lax.map`` (the last slice padded with copies of the last row, dropped from the result):
    the same values, one slice's memory. Unsliced where all rows fit one slice. A 0-d array (e.g. one
    u for every sequence) is every row's: it is broadcast to the rows."""
    n = jnp.shape(arrays[0])[0]
    arrays = tuple(jnp.broadcast_to(x, (n,)) if jnp.ndim(x) == 0 else jnp.asarray(x) for x in arrays)
    if any(x.ndim == 0 or x.shape[0] != n for x in arrays):
        raise ValueError(f"map_rows: every array needs the leading (row) axis {n}, got {[x.shape for x in arrays]}")
    max_positions = READ_POSITIONS if max_positions is None else max_positions
    rows = max(1, int(max_positions) // max(1, int(positions_per_row)))
    if n <= rows:
        return fn(*arrays)
    c = -(-n // rows)
    pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], c * rows - n, 0)]) if c * rows > n else x
    sliced = tuple(pad(x).reshape(c, rows, *x.shape[1:]) for x in arrays)
    out = jax.lax.map(lambda xs: fn(*xs), sliced)
    return jax.tree.map(lambda y: y.reshape(c * rows, *y.shape[2:])[:n], out)


def matmul_precision(name, setting: str = "predictor precision"):
    """None (follow jax's default_matmul_precision) or a jax.lax.Precision by name: 'default' lets a
    GPU use TF32 / bf16 passes for these matmuls even when the process runs at 'highest'. A bad name
    is a UserError naming ``setting`` (config validation passes its key)."""
    if name is None:
        return None
    if name not in MATMUL_PRECISIONS:
        raise UserError(f"{setting}={name!r}: use one of {', '.join(MATMUL_PRECISIONS)} or null (jax's default)")
    return jax.lax.Precision[name.upper()]


class _CausalSelfAttention(nn.Module):
    num_heads: int
    d_model: int
    precision: object = None  # jax.lax.Precision or None

    @nn.compact
    def __call__(self, x):  # x float [..., K, d_model]
        head_dim = self.d_model // self.num_heads
        dense = lambda feats, **kw: nn.DenseGeneral(feats, precision=self.precision, **kw)
        q, k, v = (dense((self.num_heads, head_dim), name=n)(x) for n in ("query", "key", "value"))
        logits = jnp.einsum("...qhd,...khd->...hqk", q, k, precision=self.precision) / jnp.sqrt(head_dim).astype(x.dtype)
        length = x.shape[-2]
        causal = jnp.tril(jnp.ones((length, length), bool))
        logits = jnp.where(causal, logits, jnp.finfo(logits.dtype).min)
        weights = jax.nn.softmax(logits, axis=-1)
        out = jnp.einsum("...hqk,...khd->...qhd", weights, v, precision=self.precision)
        return dense(self.d_model, axis=(-2, -1), name="out")(out)


class CausalTransformerPredictor(nn.Module):
    """logits[..., j, u] of p_psi(u | a_{<=j}); pre-LayerNorm transformer blocks with a causal mask.

    ``horizon`` is the number of timestep embeddings: ``t_index`` (absolute env timesteps) must lie in
    [0, horizon) and is clipped into it (steps of a truncated rollout past the episode end are masked
    by the caller anyway). Use the episode length T (or T + k) for both the truncated training
    predictor and the full-trajectory one; the window length K is the input's, at most horizon.
    ``dropout`` > 0 needs ``deterministic=False`` and a 'dropout' rng when training. ``precision``:
    the matmuls' precision by name (``matmul_precision``; None follows jax's default), so the
    predictor can run at the GPU's fast float32 modes while the simulator's gradients run at 'highest'.
    """

    num_u: int
    horizon: int
    d_model: int = 64
    num_heads: int = 4
    num_layers: int = 2
    dropout: float = 0.0
    precision: str | None = None

    @nn.compact
    def __call__(self, actions, t_index, deterministic: bool = True):
        """actions float [..., K, act_dim], t_index int [..., K] -> logits float [..., K, num_u]."""
        if self.d_model % self.num_heads:
            raise UserError(f"predictor d_model={self.d_model} is not a multiple of num_heads={self.num_heads}")
        prec = matmul_precision(self.precision)
        t_index = jnp.clip(jnp.asarray(t_index, jnp.int32), 0, self.horizon - 1)
        x = nn.Dense(self.d_model, precision=prec, name="embed_actions")(actions)
        x = x + nn.Embed(self.horizon, self.d_model, name="embed_timestep")(t_index)
        for _ in range(self.num_layers):
            h = _CausalSelfAttention(self.num_heads, self.d_model, prec)(nn.LayerNorm()(x))
            x = x + nn.Dropout(self.dropout)(h, deterministic=deterministic)
            h = nn.Dense(self.d_model, precision=prec)(nn.gelu(nn.Dense(4 * self.d_model, precision=prec)(nn.LayerNorm()(x))))
            x = x + nn.Dropout(self.dropout)(h, deterministic=deterministic)
        # zero-initialised head: an untrained predictor is the uniform prior (NLL log num_u exactly, MI
        # estimate 0), the floor early stopping starts from; a random head scored ~0.9-1.1 nats on fair
        # binary u (0.2-0.4 below the no-information estimate)
        head = nn.Dense(self.num_u, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros, precision=prec,
                        name="head")
        return head(nn.LayerNorm()(x))


def _per_position_u(u, t_index):
    """u int [...] (one per sequence) or [..., K] -> int [..., K]."""
    u = jnp.asarray(u, jnp.int32)
    if u.ndim == t_index.ndim - 1:
        u = u[..., None]
    return jnp.broadcast_to(u, t_index.shape)


def predictor_log_prob(apply_fn, params, actions, t_index, u):
    """log p_psi(u | a_{<=j}) float [..., K]; ``apply_fn(params, actions, t_index)`` gives the logits
    (e.g. ``model.apply`` with params = {'params': ...}); u int [...] or [..., K]."""
    t_index = jnp.asarray(t_index)
    return log_prob_of(predictor_log_probs(apply_fn, params, actions, t_index), u, t_index)


def predictor_log_probs(apply_fn, params, actions, t_index):
    """log p_psi(. | a_{<=j}) float [..., K, num_u]: the predictor's log-probabilities of every u."""
    return jax.nn.log_softmax(apply_fn(params, actions, jnp.asarray(t_index)), axis=-1)


def log_prob_of(log_probs, u, t_index):
    """log_probs float [..., K, num_u] at u (int [...] or [..., K]): float [..., K]."""
    u = _per_position_u(u, t_index)
    return jnp.take_along_axis(log_probs, u[..., None], axis=-1)[..., 0]


def mi_scores(log_probs, u, t_index, log_p_u, term: str = "likelihood"):
    """Per-position MI scores float [..., K] from a predictor's log-probabilities [..., K, num_u]
    (p(u) = exp(log_p_u), uniform): 'likelihood' = log p_psi(u | a_{<=j}) - log p(u) at the true u
    (Algorithm 3's term; its mean is truncated_mi_estimate's); 'posterior_kl' = KL(p_psi(. | a_{<=j})
    || p(u)), which does not read u. For p_psi the true posterior both have mean I(a_{<=j}; u)
    (I = E_a KL(p(u | a) || p(u))); the KL score is >= 0 for any p_psi, so a policy cannot lower it by
    making the predictor confidently wrong, which still tells u. Held fixed at the posterior, only the
    likelihood score's gradient through a is dI/dphi (the predictor maximises it: envelope theorem);
    the KL score's is weaker near I = 0."""
    if term == "likelihood":
        return log_prob_of(log_probs, u, t_index) - log_p_u
    if term == "posterior_kl":
        return jnp.sum(jnp.exp(log_probs) * (log_probs - log_p_u), axis=-1)
    raise ValueError(f"mi_scores: term must be 'likelihood' or 'posterior_kl', got {term!r}")


def _masked_mean(x, mask):
    if mask is None:
        return jnp.mean(x)
    mask = jnp.broadcast_to(jnp.asarray(mask, x.dtype), x.shape)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def predictor_nll(apply_fn, params, actions, t_index, u, mask=None):
    """Maximum-likelihood loss of the predictor (L_psi of Algorithm 3): mean of -log p_psi(u | a_{<=j})
    over positions (over those with ``mask`` true, float/bool [..., K], e.g. steps before done)."""
    return -_masked_mean(predictor_log_prob(apply_fn, params, actions, t_index, u), mask)


def truncated_mi_estimate(log_p_u_given_a, log_p_u, mask=None):
    """The approximate MI I of Algorithm 3: mean of log p_psi(u|a) - log p(u) over positions (masked).

    ``log_p_u`` is the log prior of the true u (e.g. log 1/2 for a fair binary u), broadcastable."""
    return _masked_mean(log_p_u_given_a - log_p_u, mask)


class FittedPredictor(NamedTuple):
    model: CausalTransformerPredictor
    params: dict  # variables for model.apply
    losses: jax.Array  # float [steps] training NLL
    # int []: the step whose parameters were kept (early stopping; ``steps`` without validation), 0 =
    # the initial ones: a fresh predictor that never beat them on validation is the uniform prior, and
    # its MI bound reads exactly 0 whatever the actions tell of u (not measured, not "no MI")
    best_step: jax.Array | None = None
    # (shift, scale) float [K, act_dim] each: the predictor reads (a - shift) / scale (row j: sequence
    # position j; ``fit_predictor(standardize=True)``'s, or the training predictor's running [T, A]
    # statistics, :func:`stats_standardizer`, for whole episodes); None: raw actions
    standardizer: tuple | None = None


def position_standardizer(actions, mask=None, floor: float = 1e-6):
    """(shift, scale) float [K, A]: the mean and standard deviation of ``actions`` [N, K, A] at each
    sequence position and action dimension over the (``mask`` [N, K]-weighted) sequences; for whole
    episodes, per timestep. An invertible map of each a_t, so I(a_{1:t}; u) is unchanged by it; it lets
    a predictor resolve u-dependent differences far smaller than the actions' scale (tanh actions near
    saturation: RESULTS.md, session 52)."""
    actions = jnp.asarray(actions, jnp.float32)
    w = jnp.ones(actions.shape[:2], jnp.float32) if mask is None else jnp.asarray(mask, jnp.float32)
    n = jnp.maximum(jnp.sum(w, 0), 1.0)[:, None]  # [K, 1]
    mean = jnp.sum(actions * w[..., None], 0) / n
    var = jnp.sum(((actions - mean) ** 2) * w[..., None], 0) / n
    return mean, jnp.sqrt(var) + floor


def standardized(standardizer, actions):
    """actions [N, K, A] as a predictor with ``standardizer`` (:func:`position_standardizer`'s (shift,
    scale), or None: as they are) reads them: sequence position j by row j (:func:`standardized_at`)."""
    return standardized_at(standardizer, actions, jnp.arange(actions.shape[1]))


def predictor_inputs(fitted: "FittedPredictor", actions):
    """What ``fitted`` reads of actions [N, K, A]: standardised where it was fit so, else as they are."""
    return standardized(fitted.standardizer, actions)


# the training predictor's scale floor (``mi.standardize``): sqrt(var + floor^2) per (t, dim), so a timestep
# whose batch actions all sit at one value (a saturated deterministic action) is not divided by ~0
POSITION_STATS_FLOOR = 1e-4


def init_position_stats(horizon: int, act_dim: int) -> dict:
    """Running per-(timestep, dimension) action statistics of the training predictor (``mi.standardize``):
    mean 0, variance 1 (the identity map) and no batches seen yet."""
    return {"mean": jnp.zeros((horizon, act_dim)), "var": jnp.ones((horizon, act_dim)), "count": jnp.zeros(())}


def update_position_stats(stats: dict, actions, t_index, momentum: float) -> dict:
    """``stats`` (:func:`init_position_stats`) moved towards a batch: actions float [..., A] at episode
    timesteps t_index int [...]. Per timestep t the batch's mean m_b and variance v_b of the actions taken
    there, then mean <- beta mean + (1 - beta) m_b and var <- beta var + (1 - beta) v_b + beta (1 - beta)
    (m_b - mean)^2 (the variance of that mixture) with beta = ``momentum``; the first batch replaces the
    initial values (beta = 0), and a timestep the batch has no action at keeps its statistics (one the
    first batch misses is later mixed with the initial identity; with ~200 actions per timestep per
    batch on the ant and pusher, none is missed)."""
    horizon, act_dim = stats["mean"].shape
    a = jnp.asarray(actions, jnp.float32).reshape(-1, act_dim)
    t = jnp.clip(jnp.asarray(t_index, jnp.int32).reshape(-1), 0, horizon - 1)
    n = jax.ops.segment_sum(jnp.ones_like(t, jnp.float32), t, horizon)[:, None]  # [T, 1]
    mean_b = jax.ops.segment_sum(a, t, horizon) / jnp.maximum(n, 1.0)
    var_b = jax.ops.segment_sum((a - mean_b[t]) ** 2, t, horizon) / jnp.maximum(n, 1.0)
    beta = jnp.where(stats["count"] > 0, jnp.float32(momentum), 0.0)
    beta = jnp.where(n > 0, beta, 1.0)  # [T, 1]
    mean = beta * stats["mean"] + (1.0 - beta) * mean_b
    var = beta * stats["var"] + (1.0 - beta) * var_b + beta * (1.0 - beta) * (mean_b - stats["mean"]) ** 2
    stats = {"mean": mean, "var": var, "count": stats["count"] + 1.0}
    return jax.tree.map(jax.lax.stop_gradient, stats)  # data, not a function of the policy


def stats_standardizer(stats: dict, floor: float = POSITION_STATS_FLOOR) -> tuple:
    """(shift, scale) float [T, A] of running statistics (:func:`update_position_stats`): the mean and
    sqrt(var + floor^2), :class:`FittedPredictor`'s ``standardizer`` layout (row t: timestep t)."""
    return stats["mean"], jnp.sqrt(stats["var"] + floor**2)


def standardized_at(standardizer, actions, t_index):
    """actions [..., K, A] at episode timesteps t_index int [..., K] standardised with a per-timestep
    ``standardizer`` ((shift, scale) [T, A]; None: unchanged): (a - shift[t]) / scale[t], t clipped to
    [0, T - 1] as the predictor's timestep embedding clips it. For windows (a_{t-k+1..t}) as well as whole
    episodes (:func:`standardized`)."""
    if standardizer is None:
        return actions
    shift, scale = standardizer
    t = jnp.clip(jnp.asarray(t_index, jnp.int32), 0, shift.shape[0] - 1)
    return (actions - shift[t]) / scale[t]


def fit_predictor(key, actions, t_index, u, *, num_u, horizon, steps=300, batch_size=256, lr=3e-3,
                  d_model=32, num_heads=4, num_layers=2, mask=None, validation: float = 0.0,
                  init_params=None, standardize: bool = False) -> FittedPredictor:
    """Train a fresh predictor by maximum likelihood (Adam, minibatches drawn with replacement).

    actions float [N, K, act_dim], t_index int [N, K] (or [K]), u int [N] or [N, K], mask [N, K] or None.
    ``validation`` in (0, 1): that fraction of the sequences (the last ones) is held out of training
    and the parameters with the lowest validation NLL over the steps are returned (early stopping:
    without it a predictor that overfits sequences carrying no information about u scores far
    below 0 nats on new data, an uninformative lower bound).
    ``init_params``: start from these variables (a predictor of the same sizes, e.g. a training
    predictor to fine-tune) instead of a fresh initialisation; early stopping then starts from them.
    ``best_step`` of the result says which step's parameters were kept (0: the starting ones).
    ``standardize``: train on, and have :func:`heldout_mi` read, actions standardised per sequence position
    and dimension with the training sequences' statistics (:func:`position_standardizer`; ``mi.eval_standardize``).
    """
    actions = jnp.asarray(actions, jnp.float32)
    n = actions.shape[0]
    t_index = jnp.broadcast_to(jnp.asarray(t_index, jnp.int32), actions.shape[:2])
    u = _per_position_u(u, t_index)
    mask = jnp.ones(t_index.shape, jnp.float32) if mask is None else jnp.asarray(mask, jnp.float32)
    model = CausalTransformerPredictor(num_u=num_u, horizon=horizon, d_model=d_model, num_heads=num_heads,
                                       num_layers=num_layers)
    n_val = max(1, int(round(n * validation))) if validation > 0 else 0
    if validation and not n_val < n:
        raise UserError(f"fit_predictor: validation={validation} leaves no training or validation sequences of {n}")
    standardizer = position_standardizer(actions[: n - n_val], mask[: n - n_val]) if standardize else None
    actions = standardized(standardizer, actions)
    params, losses, best_step = _fit_jit(model, steps, min(batch_size, n - n_val), n_val, key, actions, t_index, u,
                                         mask, lr, init_params)
    return FittedPredictor(model, params, losses, best_step, standardizer)


def _make_fit(model, steps, batch_size, n_val):
    def fit(key, actions, t_index, u, mask, lr, init_params):
        init_key, key = jax.random.split(key)
        params = model.init(init_key, actions[:1], t_index[:1]) if init_params is None else init_params
        tx = optax.adam(lr)
        opt_state = tx.init(params)
        n_train = actions.shape[0] - n_val
        nll = lambda p, sl: predictor_nll(model.apply, p, actions[sl], t_index[sl], u[sl], mask[sl])
        val = slice(n_train, None)

        def step(carry, xs):
            p, o, best, best_loss, best_step = carry
            k, i = xs
            idx = jax.random.randint(k, (batch_size,), 0, n_train)
            loss, grads = jax.value_and_grad(nll)(p, idx)
            updates, o = tx.update(grads, o, p)
            p = optax.apply_updates(p, updates)
            if n_val:  # keep the parameters with the lowest validation NLL (early stopping)
                v = nll(p, val)
                # by more than rounding: a step that leaves the loss where it was (e.g. lr 0) is no
                # better, however the compiled sums round
                better = v < best_loss - 1e-6 * jnp.abs(best_loss)
                best = jax.tree.map(lambda a, b: jnp.where(better, a, b), p, best)
                best_loss = jnp.minimum(v, best_loss)
                best_step = jnp.where(better, i + 1, best_step)
            return (p, o, best, best_loss, best_step), loss

        init_loss = nll(params, val) if n_val else jnp.inf
        carry = (params, opt_state, params, init_loss, jnp.int32(0))
        (params, _, best, _, best_step), losses = jax.lax.scan(
            step, carry, (jax.random.split(key, steps), jnp.arange(steps, dtype=jnp.int32)))
        return (best, losses, best_step) if n_val else (params, losses, jnp.int32(steps))

    return fit


_FIT_CACHE: dict = {}


def _fit_jit(model, steps, batch_size, n_val, key, actions, t_index, u, mask, lr, init_params=None):
    cache_key = (model, steps, batch_size, n_val)
    if cache_key not in _FIT_CACHE:
        _FIT_CACHE[cache_key] = jax.jit(_make_fit(model, steps, batch_size, n_val))
    return _FIT_CACHE[cache_key](key, actions, t_index, u, mask, jnp.float32(lr), init_params)


def episode_windows(actions, alive, u, k: int, starts):
    """Length-k windows (a_{t0..t0+k-1}) of whole episodes, the training predictor's input of
    Algorithm 3 cut from evaluation rollouts: actions [N, T, A], alive [N, T] (1 before done), u [N]
    and window starts int [N, S] (t0 in [0, T - k]: a later start is clamped by ``dynamic_slice``
    while its t_index is not). Returns (actions [N*S, k, A], t_index [N*S, k],
    u [N*S], mask [N*S, k]) with the mask the alive flags of the window's steps."""
    actions, alive = jnp.asarray(actions, jnp.float32), jnp.asarray(alive, jnp.float32)
    starts = jnp.asarray(starts, jnp.int32)
    n, s = starts.shape
    cut = lambda x, t0: jax.lax.dynamic_slice_in_dim(x, t0, k, 0)
    per_episode = jax.vmap(lambda a, m, t0s: jax.vmap(lambda t0: (cut(a, t0), cut(m, t0)))(t0s))
    acts, mask = per_episode(actions, alive, starts)  # [N, S, k, A], [N, S, k]
    t_index = starts[..., None] + jnp.arange(k, dtype=jnp.int32)
    us = jnp.broadcast_to(jnp.asarray(u, jnp.int32)[:, None], (n, s))
    flat = lambda x: x.reshape(n * s, *x.shape[2:])
    return flat(acts), flat(t_index), flat(us), flat(mask)


def reading_mi_per_t(fitted: FittedPredictor, actions, u, log_p_u, window: int | None = None, mask=None,
                     term: str = "likelihood"):
    """The MI term's score per t float [T] as ``fitted`` reads whole episodes actions [N, T, A] (u
    int [N]): mean over episodes (those with ``mask`` [N, T] true at t) of :func:`mi_scores` ``term``
    (Algorithm 3's 'likelihood' log p_psi(u | read_t) - log p(u) by default), where read_t is the
    prefix a_{1:t} (``window=None``) or the ``window`` = k actions ending at t at their own time
    indices (:func:`episode_windows`; for t < k the first window, whose causal position t reads
    a_{1:t}): what a predictor trained on Algorithm 3's k-step windows sees of a full episode."""
    actions = predictor_inputs(fitted, jnp.asarray(actions, jnp.float32))
    n, T = actions.shape[:2]
    ts = jnp.arange(T)
    m = jnp.ones((n, T), jnp.float32) if mask is None else jnp.asarray(mask, jnp.float32)
    log_probs = lambda a, t: predictor_log_probs(fitted.model.apply, fitted.params, a, t)
    if window is None:
        def episode_scores(a, uu):  # [rows, T]
            t_index = jnp.broadcast_to(ts, a.shape[:2])
            return mi_scores(log_probs(a, t_index), uu, t_index, log_p_u, term)
        positions = T
    else:
        k = int(window)
        starts = jnp.clip(ts - k + 1, 0, T - k)  # [T] the window read at each t

        def episode_scores(a, uu):  # [rows, T]: episode_windows' T windows of each episode
            rows = a.shape[0]
            wa, wt, wu, _ = episode_windows(a, jnp.ones(a.shape[:2]), uu, k, jnp.broadcast_to(starts, (rows, T)))
            per_window = mi_scores(log_probs(wa, wt), wu, wt, log_p_u, term).reshape(rows, T, k)
            return jnp.take_along_axis(per_window, (ts - starts)[None, :, None], axis=-1)[..., 0]
        positions = T * k
    scores = map_rows(episode_scores, (actions, u), positions)  # [N, T], in slices of READ_POSITIONS; u [N] (or [N, T] for the prefix reading)
    return jnp.sum(scores * m, 0) / jnp.maximum(jnp.sum(m, 0), 1.0)


def heldout_mi(fitted: FittedPredictor, actions, t_index, u, log_p_u, mask=None):
    """Held-out MI estimate per window position and its mean: (float [K], scalar).

    Per position j: mean over sequences of log p_psi(u | a_{<=j}) - log p(u); for full trajectories
    starting at t = 0 this is I(a_{1:t}; u_t) per t, and the mean over positions is the paper's
    full-trajectory MI averaged over t."""
    actions = predictor_inputs(fitted, jnp.asarray(actions, jnp.float32))
    t_index = jnp.broadcast_to(jnp.asarray(t_index, jnp.int32), actions.shape[:2])
    terms = map_rows(lambda a, t, uu: predictor_log_prob(fitted.model.apply, fitted.params, a, t, uu),
                     (actions, t_index, u), actions.shape[1]) - log_p_u  # [N, K], in slices (map_rows)
    if mask is None:
        per_t = jnp.mean(terms, axis=0)
    else:
        m = jnp.asarray(mask, jnp.float32)
        per_t = jnp.sum(terms * m, axis=0) / jnp.maximum(jnp.sum(m, axis=0), 1.0)
    return per_t, truncated_mi_estimate(terms, 0.0, mask)
