"""Causal transformer predictor p_psi(u | a_{<=j}): causality, shapes, and held-out MI on toy sequences
where u is recoverable (estimate near H(u) = log 2) and where it is not (estimate near 0)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.errors import UserError
from mipriv.estimators.predictor import (
    CausalTransformerPredictor,
    FittedPredictor,
    episode_windows,
    fit_predictor,
    heldout_mi,
    mi_scores,
    predictor_log_prob,
    predictor_nll,
    reading_mi_per_t,
    truncated_mi_estimate,
)
from tests.helpers import with_random_predictor_head

try:
    from jax.extend.core import jaxprs_in_params
except ImportError:  # older jax
    from jax.core import jaxprs_in_params

N, K, A = 1024, 6, 2
LOG2 = float(np.log(2.0))
FIT = dict(num_u=2, horizon=20, steps=250, batch_size=128, lr=3e-3, d_model=16, num_heads=2, num_layers=1)


def _toy(seed, reveal_at, t0_max=1, flip_after=None):
    """u ~ Bernoulli(1/2); a_j ~ N(0, 1) except at window positions in ``reveal_at``, where
    a_j[0] = s (2u - 1) + 0.1 N(0, 1) with s = +1, or s = -1 once the absolute time t0 + j >= flip_after."""
    rng = np.random.default_rng(seed)
    u = rng.integers(0, 2, N)
    t_index = rng.integers(0, t0_max, (N, 1)) + np.arange(K)
    actions = rng.normal(size=(N, K, A)).astype(np.float32)
    sign = np.ones((N, K)) if flip_after is None else np.where(t_index >= flip_after, -1.0, 1.0)
    cols = list(reveal_at)
    actions[:, cols, 0] = (sign * (2.0 * u[:, None] - 1.0))[:, cols] + 0.1 * actions[:, cols, 0]
    return actions, t_index, u


def _fit_and_score(seed, **toy):
    train = _toy(2 * seed, **toy)
    test = _toy(2 * seed + 1, **toy)
    fitted = fit_predictor(jax.random.PRNGKey(100 + seed), *train, **FIT)
    per_t, mean = heldout_mi(fitted, *test, log_p_u=jnp.log(0.5))
    return fitted, np.asarray(per_t), float(mean)


def test_causal_mask_and_shapes():
    model = CausalTransformerPredictor(num_u=3, horizon=10, d_model=16, num_heads=2, num_layers=2)
    actions = jax.random.normal(jax.random.PRNGKey(0), (4, 7, A))
    t_index = jnp.broadcast_to(jnp.arange(2, 9), (4, 7))
    params = jax.jit(model.init)(jax.random.PRNGKey(1), actions, t_index)
    apply = jax.jit(model.apply)
    # untrained: exactly the uniform prior (zero head), whatever the actions
    np.testing.assert_array_equal(np.asarray(apply(params, actions, t_index)), 0.0)
    params = with_random_predictor_head(params, jax.random.PRNGKey(2))  # to test what the body passes through
    logits = apply(params, actions, t_index)
    assert logits.shape == (4, 7, 3)
    changed = apply(params, actions.at[:, 4].add(5.0), t_index)
    np.testing.assert_allclose(changed[:, :4], logits[:, :4], atol=1e-5)  # earlier positions unaffected
    assert np.all(np.abs(np.asarray(changed[:, 4:] - logits[:, 4:])).max(axis=-1) > 1e-4)
    # the same actions at other absolute timesteps give other logits (timestep-specific embeddings)
    assert np.abs(np.asarray(apply(params, actions, t_index + 1) - logits)).max() > 1e-3
    # log-probs, loss and the MI term agree with each other
    u = jnp.array([0, 1, 2, 1])
    lp = predictor_log_prob(apply, params, actions, t_index, u)
    expected = np.asarray(jax.nn.log_softmax(logits))[np.arange(4)[:, None], np.arange(7), np.asarray(u)[:, None]]
    np.testing.assert_allclose(lp, expected, atol=1e-5)
    np.testing.assert_allclose(predictor_nll(apply, params, actions, t_index, u), -lp.mean(), atol=1e-6)
    mask = jnp.arange(7) < 3
    np.testing.assert_allclose(truncated_mi_estimate(lp, jnp.log(1 / 3), mask), (lp[:, :3] - jnp.log(1 / 3)).mean(), atol=1e-6)
    with pytest.raises(UserError):
        CausalTransformerPredictor(num_u=2, horizon=5, d_model=10, num_heads=4).init(jax.random.PRNGKey(0), actions, t_index)


def test_learns_u_where_it_is_recoverable_and_only_from_that_step_on():
    # u is revealed by the action at position 2: the held-out estimate is ~0 before it and ~log 2 from it on
    fitted, per_t, _ = _fit_and_score(0, reveal_at=[2])
    assert fitted.losses[-20:].mean() < fitted.losses[:20].mean()
    assert np.all(np.abs(per_t[:2]) < 0.05), per_t
    assert np.all(per_t[2:] > LOG2 - 0.05), per_t


def test_learns_nothing_where_u_is_not_recoverable():
    _, per_t, mean = _fit_and_score(1, reveal_at=[])
    assert abs(mean) < 0.03 and np.all(np.abs(per_t) < 0.06), per_t


def test_uses_absolute_timestep_embeddings():
    # the action's sign encodes u one way before absolute time 10 and the other way from it on;
    # windows start anywhere in [0, 14): only the absolute timestep tells the two apart
    _, per_t, mean = _fit_and_score(2, reveal_at=list(range(K)), t0_max=14, flip_after=10)
    assert mean > LOG2 - 0.08, per_t


def test_early_stopping_keeps_an_overfitting_predictor_near_zero_where_u_is_not_recoverable():
    """Few long sequences carrying no information about u: trained to convergence the predictor
    memorises its training set and the held-out estimate falls far below 0 nats (what the GPU ant
    evaluation showed before early stopping); with a validation split it stays near 0."""
    rng = np.random.default_rng(7)
    n, k = 96, 20
    make = lambda: (rng.normal(size=(n, k, A)).astype(np.float32), np.arange(k), rng.integers(0, 2, n))
    train, test = make(), make()
    fit = dict(FIT, steps=400, batch_size=64, d_model=32, horizon=k)
    scores = {}
    for validation in (0.0, 0.25):
        fitted = fit_predictor(jax.random.PRNGKey(3), *train, validation=validation, **fit)
        scores[validation] = float(heldout_mi(fitted, *test, log_p_u=jnp.log(0.5))[1])
    assert scores[0.0] < -0.1, scores
    assert scores[0.25] > -0.03, scores
    assert scores[0.25] <= 0.03, scores  # no information to find
    with pytest.raises(UserError):
        fit_predictor(jax.random.PRNGKey(0), train[0][:1], train[1], train[2][:1], validation=0.25, **fit)


def test_best_step_says_which_steps_parameters_were_kept_and_0_is_the_uniform_prior_reading_exactly_0():
    """FittedPredictor.best_step: the early-stopping step kept (1..steps), 0 where no step beat the
    initial parameters on validation (here lr = 0: none moves), whose bound is then exactly 0 nats
    whatever the actions tell of u (not measured); ``steps`` without a validation split."""
    train, test = _toy(20, reveal_at=[0]), _toy(21, reveal_at=[0])
    fit = dict(FIT, steps=60)
    learned = fit_predictor(jax.random.PRNGKey(0), *train, validation=0.25, **fit)
    stuck = fit_predictor(jax.random.PRNGKey(0), *train, validation=0.25, **dict(fit, lr=0.0))
    plain = fit_predictor(jax.random.PRNGKey(0), *train, **fit)
    assert 0 < int(learned.best_step) <= 60 and float(heldout_mi(learned, *test, log_p_u=jnp.log(0.5))[1]) > 0.3
    assert int(stuck.best_step) == 0
    assert float(jnp.abs(heldout_mi(stuck, *test, log_p_u=jnp.log(0.5))[0]).max()) == 0.0  # u is in a_0, unread
    assert int(plain.best_step) == 60


@pytest.mark.slow  # out of the default suite for its time (session 44); early stopping stays in it (test_early_stopping_keeps_an_overfitting_predictor_...), the initial parameters as its first candidate are checked here only
def test_early_stopped_estimate_starts_from_the_no_information_floor():
    """Long action sequences (T = 100, 8-dim: the ant's evaluation) that carry nothing about u, few
    episodes: the early-stopped held-out estimate is ~0, never the -0.1 to -0.2 nats that a randomly
    initialised head (NLL 0.9-1.1 before training) left when no checkpoint beat it on validation."""
    rng = np.random.default_rng(11)
    n, T, dim = 96, 100, 8
    make = lambda: (np.tanh(rng.normal(size=(n, T, dim))).astype(np.float32), np.arange(T), rng.integers(0, 2, n))
    scores = []
    for seed in range(2):
        train, test = make(), make()
        fitted = fit_predictor(jax.random.PRNGKey(seed), *train, num_u=2, horizon=T, steps=40, lr=1e-3,
                               d_model=32, num_heads=4, num_layers=2, validation=0.25)
        scores.append(float(heldout_mi(fitted, *test, log_p_u=jnp.log(0.5))[1]))
    assert min(scores) > -0.06 and np.mean(scores) > -0.03, scores


def _dot_precisions(jaxpr):
    """The precision parameter of every dot_general in a (closed) jaxpr, sub-jaxprs included."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            out.append(eqn.params["precision"])
        for sub in jaxprs_in_params(eqn.params):
            out += _dot_precisions(sub)
    return out


def test_precision_reaches_every_matmul_and_leaves_the_values_alone():
    actions = jax.random.normal(jax.random.PRNGKey(0), (4, 7, A))
    t_index = jnp.broadcast_to(jnp.arange(7), (4, 7))
    base = CausalTransformerPredictor(num_u=2, horizon=10, d_model=16, num_heads=2, num_layers=2)
    params = with_random_predictor_head(base.init(jax.random.PRNGKey(1), actions, t_index), jax.random.PRNGKey(2))
    fast = CausalTransformerPredictor(num_u=2, horizon=10, d_model=16, num_heads=2, num_layers=2, precision="default")
    with jax.default_matmul_precision("highest"):  # the process-wide setting the simulator runs at
        precisions = _dot_precisions(jax.make_jaxpr(lambda p: fast.apply(p, actions, t_index))(params).jaxpr)
        inherited = _dot_precisions(jax.make_jaxpr(lambda p: base.apply(p, actions, t_index))(params).jaxpr)
    # embed + 2 x (q, k, v, two attention einsums, out, two MLP) + head
    assert len(precisions) == len(inherited) == 1 + 2 * 8 + 1
    assert all(p == (jax.lax.Precision.DEFAULT, jax.lax.Precision.DEFAULT) for p in precisions)
    assert all(p == (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST) for p in inherited)  # jax's default
    np.testing.assert_allclose(fast.apply(params, actions, t_index), base.apply(params, actions, t_index), atol=1e-4)
    with pytest.raises(UserError, match="precision"):
        CausalTransformerPredictor(num_u=2, horizon=10, d_model=16, num_heads=2, precision="fp8").init(
            jax.random.PRNGKey(0), actions, t_index)


def test_episode_windows_cut_each_episodes_actions_at_their_starts_with_absolute_times_and_alive_mask():
    n, t, a_dim, k = 3, 7, 2, 3
    actions = np.arange(n * t * a_dim, dtype=np.float32).reshape(n, t, a_dim)
    alive = np.ones((n, t), np.float32)
    alive[1, 5:] = 0.0  # episode 1 ends after step 4
    u = np.array([0, 1, 0])
    starts = np.array([[0, 4], [3, 4], [2, 2]])
    acts, ts, us, mask = map(np.asarray, episode_windows(actions, alive, u, k, starts))
    assert acts.shape == (6, k, a_dim) and ts.shape == mask.shape == (6, k) and us.shape == (6,)
    for i in range(n):
        for j in range(2):
            w, t0 = 2 * i + j, starts[i, j]
            np.testing.assert_array_equal(acts[w], actions[i, t0:t0 + k])
            np.testing.assert_array_equal(ts[w], np.arange(t0, t0 + k))
            np.testing.assert_array_equal(mask[w], alive[i, t0:t0 + k])
            assert us[w] == u[i]
    np.testing.assert_array_equal(mask[3], [1.0, 0.0, 0.0])  # episode 1 from t0 = 4: only step 4 alive


def test_reading_mi_per_t_scores_each_step_from_its_prefix_or_the_window_ending_there():
    """The training predictor's reading of whole episodes (MI-PPO's ``mi_per_t_training_predictor``):
    window=None is heldout_mi's prefix reading; window=k reads at each t the k actions ending there
    (for t < k the first window, whose position t reads a_{1:t}) at their absolute times, so actions
    before the window do not move it; term= scores with mi_scores' other score."""
    n, T, k = 5, 8, 3
    model = CausalTransformerPredictor(num_u=2, horizon=T, d_model=16, num_heads=2, num_layers=1)
    actions = jax.random.normal(jax.random.PRNGKey(0), (n, T, A))
    params = with_random_predictor_head(model.init(jax.random.PRNGKey(1), actions, jnp.arange(T)[None]), jax.random.PRNGKey(2))
    fitted = FittedPredictor(model, params, None)
    u = jnp.array([0, 1, 1, 0, 1])
    alive = jnp.ones((n, T)).at[1, 5:].set(0.0)  # episode 1 ends after step 4
    log_p_u = jnp.log(0.5)
    prefix = reading_mi_per_t(fitted, actions, u, log_p_u, mask=alive)
    np.testing.assert_allclose(prefix, heldout_mi(fitted, actions, jnp.arange(T), u, log_p_u, mask=alive)[0], atol=1e-6)
    windowed = np.asarray(reading_mi_per_t(fitted, actions, u, log_p_u, window=k, mask=alive))
    for t in range(T):
        s0 = max(0, min(t - k + 1, T - k))
        pos = jnp.broadcast_to(jnp.arange(s0, s0 + k), (n, k))
        lp = np.asarray(predictor_log_prob(model.apply, params, actions[:, s0:s0 + k], pos, u))[:, t - s0] - np.log(0.5)
        np.testing.assert_allclose(windowed[t], (lp * alive[:, t]).sum() / alive[:, t].sum(), atol=1e-5, err_msg=str(t))
    np.testing.assert_allclose(windowed[:k], prefix[:k], atol=1e-5)  # the first window is the prefix
    kl = np.asarray(reading_mi_per_t(fitted, actions, u, log_p_u, window=k, mask=alive, term="posterior_kl"))
    assert np.all(kl >= -1e-6) and np.abs(kl - windowed).max() > 1e-4  # the constraint's own score, when it is the KL
    moved = np.asarray(reading_mi_per_t(fitted, actions.at[:, 2].add(3.0), u, log_p_u, window=k, mask=alive))
    np.testing.assert_allclose(moved[k + 2:], windowed[k + 2:], atol=1e-6)  # a_2 is outside the windows ending at t >= 5
    assert np.all(np.abs(moved[2:k + 2] - windowed[2:k + 2]) > 1e-5)  # and inside those ending at t = 2..4
    assert np.abs(np.asarray(prefix)[k + 2:] - windowed[k + 2:]).max() > 1e-4  # the prefix reads it there


def test_both_mi_scores_average_to_the_exact_mi_under_the_posterior_and_only_kl_stays_positive_when_flipped():
    """mi_scores on a tabular joint: u uniform on {0, 1}, a in {0, 1, 2} with p(a | u) below. With the
    exact posterior as predictor, E_{a,u}[likelihood score] = E_a[posterior KL score] = I(a; u) exactly;
    with the posterior's columns swapped (a predictor confidently wrong, the policy still revealing u)
    the likelihood score averages below 0 while the KL score still reads I."""
    p_a_u = np.array([[0.7, 0.2, 0.1], [0.1, 0.3, 0.6]])  # [u, a]
    joint = 0.5 * p_a_u
    p_a = joint.sum(0)
    exact = float(np.sum(joint * np.log(joint / (0.5 * p_a[None]))))
    post = (joint / p_a[None]).T  # [a, u]
    log_p_u = np.log(0.5)
    # one "sequence" per (a, u) cell, K = 1 position; weights = the joint
    log_probs = jnp.asarray(np.log(np.repeat(post, 2, axis=0))[:, None, :])  # [(a, u), 1, 2]
    u = jnp.tile(jnp.arange(2), 3)
    t_index = jnp.zeros((6, 1), jnp.int32)
    w = joint.T.reshape(-1)  # cell (a, u) in the same order
    mean = lambda x: float(np.sum(np.asarray(x)[:, 0] * w))
    assert exact > 0.1
    np.testing.assert_allclose(mean(mi_scores(log_probs, u, t_index, log_p_u)), exact, rtol=1e-6)
    np.testing.assert_allclose(mean(mi_scores(log_probs, u, t_index, log_p_u, "posterior_kl")), exact, rtol=1e-6)
    flipped = log_probs[..., ::-1]
    assert mean(mi_scores(flipped, u, t_index, log_p_u)) < -0.1
    np.testing.assert_allclose(mean(mi_scores(flipped, u, t_index, log_p_u, "posterior_kl")), exact, rtol=1e-6)
    with pytest.raises(ValueError, match="term must be"):
        mi_scores(log_probs, u, t_index, log_p_u, "entropy")


def test_against_a_flipped_predictor_the_likelihood_gradient_reveals_u_and_the_kl_gradient_hides_it():
    """The policy a = theta (2u - 1) + zeta against a fixed predictor that learnt the opposite sign
    (logit of u = 1: -2 a): descending the likelihood score pushes theta up (u told ever more
    clearly, the predictor ever more wrong); descending the KL score pushes theta to 0."""
    zeta = jax.random.normal(jax.random.PRNGKey(0), (4096,))
    u = jnp.tile(jnp.arange(2), 2048)

    def score(theta, term):
        a = theta * (2.0 * u - 1.0) + zeta
        logits = jnp.stack([jnp.zeros_like(a), -2.0 * a], -1)[:, None, :]  # [n, 1, 2]
        return jnp.mean(mi_scores(jax.nn.log_softmax(logits), u, jnp.zeros((4096, 1), jnp.int32), jnp.log(0.5), term))

    for theta in (0.3, 1.0):
        assert float(jax.grad(score)(theta, "likelihood")) < -0.05  # a descent step raises theta
        assert float(jax.grad(score)(theta, "posterior_kl")) > 0.05  # a descent step lowers it


def test_at_the_posterior_predictor_the_likelihood_gradient_is_the_mi_gradient_and_the_kl_one_is_weaker():
    """What mi.term=posterior_kl gives up (exact, by quadrature): a = theta (2u - 1) + zeta, whose
    posterior predictor has logit 2 theta a. With psi held at the posterior (as Algorithm 3 holds it),
    both scores average to I(theta), but only the likelihood score's gradient is dI/dtheta (the
    envelope theorem: psi is the likelihood's maximiser); the KL score's is the same sign and
    much smaller near I = 0 (quadratic in the predictor's logit there), so lambda must grow to press
    as hard."""
    z = jnp.linspace(-10.0, 10.0, 4001)
    wz = jnp.exp(-0.5 * z ** 2) / jnp.sqrt(2 * jnp.pi) * (z[1] - z[0])

    def average(theta, theta_psi, term):
        total = 0.0
        for u in (0, 1):
            a = theta * (2.0 * u - 1.0) + z
            logits = jnp.stack([jnp.zeros_like(a), 2.0 * theta_psi * a], -1)[:, None, :]
            sc = mi_scores(jax.nn.log_softmax(logits), jnp.full(z.shape, u), jnp.zeros((z.size, 1), jnp.int32),
                           jnp.log(0.5), term)[:, 0]
            total = total + 0.5 * jnp.sum(wz * sc)
        return total

    mi = lambda theta: average(theta, theta, "likelihood")  # the posterior moves with theta: I(theta)
    for theta0 in (0.3, 1.0):
        exact = float(jax.grad(mi)(theta0))
        held = lambda term: float(jax.grad(average)(theta0, jax.lax.stop_gradient(theta0), term))
        np.testing.assert_allclose(float(average(theta0, theta0, "posterior_kl")), float(mi(theta0)), rtol=1e-5)
        np.testing.assert_allclose(held("likelihood"), exact, rtol=1e-4)
        assert 0 < held("posterior_kl") < 0.5 * exact, (theta0, held("posterior_kl"), exact)
        if theta0 == 0.3:  # I = 0.043 nats: 13x weaker
            assert exact / held("posterior_kl") > 10, (held("posterior_kl"), exact)


def test_fit_predictor_from_init_params_fine_tunes_those_params_instead_of_a_fresh_start():
    # a predictor fit where u is revealed at position 2, then "fine-tuned" at lr 0: exactly the same
    # parameters (no re-initialisation); at a real lr on data where u is revealed at position 4
    # instead, it still trains from them and learns the new position
    fitted, _, _ = _fit_and_score(0, reveal_at=[2])
    train = _toy(0, reveal_at=[2])
    kept = fit_predictor(jax.random.PRNGKey(7), *train, **{**FIT, "steps": 5, "lr": 0.0}, init_params=fitted.params)
    jax.tree.map(np.testing.assert_array_equal, kept.params, fitted.params)
    moved = fit_predictor(jax.random.PRNGKey(7), *_toy(4, reveal_at=[4]), **FIT, init_params=fitted.params)
    moved_t, _ = heldout_mi(moved, *_toy(5, reveal_at=[4]), log_p_u=jnp.log(0.5))
    assert np.all(np.asarray(moved_t)[4:] > LOG2 - 0.1), moved_t


def test_readings_in_slices_equal_the_whole_batch_reading(monkeypatch):
    """reading_mi_per_t and heldout_mi score the episodes in slices of READ_POSITIONS predictor
    positions (map_rows; the windowed reading of 4,096 ant episodes needed 13 GB at once): with
    slices of 1 episode (windowed) and 2 episodes (prefix, the last slice padded) every reading gives
    the whole batch's values, u per position included, and the compiled readings' memory no longer
    grows with the number of episodes."""
    import mipriv.estimators.predictor as predictor

    n, T, k = 5, 8, 3
    model = CausalTransformerPredictor(num_u=2, horizon=T, d_model=16, num_heads=2, num_layers=1)
    actions = jax.random.normal(jax.random.PRNGKey(0), (n, T, A))
    params = with_random_predictor_head(model.init(jax.random.PRNGKey(1), actions, jnp.arange(T)[None]), jax.random.PRNGKey(2))
    fitted = FittedPredictor(model, params, None)
    u, alive, log_p_u = jnp.array([0, 1, 1, 0, 1]), jnp.ones((n, T)).at[1, 5:].set(0.0), jnp.log(0.5)
    u_per_t = jnp.broadcast_to(u[:, None], (n, T)).at[2, 4:].set(0)  # u changing within an episode
    readings = {
        "windowed": lambda: reading_mi_per_t(fitted, actions, u, log_p_u, window=k, mask=alive),
        "prefix kl": lambda: reading_mi_per_t(fitted, actions, u, log_p_u, mask=alive, term="posterior_kl"),
        "heldout": lambda: heldout_mi(fitted, actions, jnp.arange(T), u, log_p_u, mask=alive),
        "heldout u per t": lambda: heldout_mi(fitted, actions, jnp.arange(T), u_per_t, log_p_u)}
    whole = {name: read() for name, read in readings.items()}
    monkeypatch.setattr(predictor, "READ_POSITIONS", 2 * T)  # 2 episodes per prefix slice, 1 per windowed one
    real_map = jax.lax.map
    for name, read in readings.items():
        calls = []
        monkeypatch.setattr(jax.lax, "map", lambda f, xs: calls.append(jax.tree.leaves(xs)[0].shape[:2]) or real_map(f, xs))
        sliced = read()
        assert calls == [(5, 1) if name == "windowed" else (3, 2)], name
        for a, b in zip(jax.tree.leaves(whole[name]), jax.tree.leaves(sliced)):
            np.testing.assert_allclose(b, a, atol=1e-6, err_msg=name)
    monkeypatch.setattr(jax.lax, "map", real_map)
    temp = lambda f, m: jax.jit(f).lower(jnp.zeros((m, T, A))).compile().memory_analysis().temp_size_in_bytes
    windowed = lambda a: reading_mi_per_t(fitted, a, jnp.zeros(a.shape[0], jnp.int32), log_p_u, window=k)
    held = lambda a: heldout_mi(fitted, a, jnp.arange(T), jnp.zeros(a.shape[0], jnp.int32), log_p_u)[0]
    for f in (windowed, held):  # one slice's activations, not 8x of them
        assert temp(f, 64) < 2 * temp(f, 8)
    with pytest.raises(ValueError, match="leading"):
        predictor.map_rows(lambda a, b: a, (actions, jnp.zeros(3)), 1)


def test_a_standardised_fresh_predictor_sees_differences_far_below_the_actions_scale():
    """fit_predictor(standardize=True): u shifts a tanh-saturated action by 0.003 with noise 0.001 (a
    policy near a = 1, as the toy turning task's at 480 iterations), so I(a; u) is near log 2. The raw
    fit at the toy's 200 steps reads little of it; standardised per position (an invertible map: the
    same MI) it reads most; and heldout_mi applies the fitting half's statistics to the scored half."""
    from mipriv.estimators.predictor import fit_predictor, heldout_mi, position_standardizer

    key = jax.random.PRNGKey(0)
    n, K = 1024, 3
    u = jax.random.bernoulli(jax.random.fold_in(key, 1), 0.5, (n,)).astype(jnp.int32)
    a = 0.99 + 0.003 * u[:, None, None] + 0.001 * jax.random.normal(jax.random.fold_in(key, 2), (n, K, 2))
    ts = jnp.arange(K)

    def bound(standardize):
        f = fit_predictor(jax.random.PRNGKey(5), a[:512], ts, u[:512], num_u=2, horizon=K, steps=200, lr=1e-3,
                          d_model=16, num_heads=2, num_layers=1, validation=0.25, standardize=standardize)
        return float(heldout_mi(f, a[512:], ts, u[512:], -jnp.log(2.0))[1]), f

    raw, f_raw = bound(False)
    std, f_std = bound(True)
    assert f_raw.standardizer is None and f_std.standardizer[0].shape == (K, 2)
    assert std > 0.5 and std > raw + 0.2, (raw, std)
    shift, scale = position_standardizer(a[:384])  # the fitting sequences less the validation quarter
    np.testing.assert_allclose(np.asarray(f_std.standardizer[0]), np.asarray(shift), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(f_std.standardizer[1]), np.asarray(scale), rtol=1e-6)


def test_running_position_stats_are_each_timesteps_mixture_of_the_batches():
    """update_position_stats (mi.standardize): the first batch's per-timestep mean and variance exactly;
    after a second batch with momentum beta, the mean and variance of the mixture beta x (first batch's
    actions at t) + (1 - beta) x (second's), computed here from the samples; a timestep the second batch
    never visits keeps the first's statistics. standardized_at reads row t for windows and equals
    standardized on whole episodes."""
    from mipriv.estimators.predictor import (init_position_stats, standardized, standardized_at, stats_standardizer,
                                             update_position_stats)

    rng = np.random.default_rng(0)
    T, A = 5, 2
    a1 = rng.normal(size=(60, A)) * np.arange(1, A + 1) + 3.0
    t1 = np.arange(60) % T
    a2 = rng.normal(size=(40, A)) * 0.5 - 1.0
    t2 = np.arange(40) % (T - 1)  # never visits t = T - 1
    s1 = update_position_stats(init_position_stats(T, A), a1.reshape(12, 5, A), t1.reshape(12, 5), 0.75)
    for t in range(T):
        np.testing.assert_allclose(np.asarray(s1["mean"][t]), a1[t1 == t].mean(0), rtol=1e-5)
        np.testing.assert_allclose(np.asarray(s1["var"][t]), a1[t1 == t].var(0), rtol=1e-4)
    s2 = update_position_stats(s1, a2, t2, 0.75)
    for t in range(T - 1):
        x1, x2 = a1[t1 == t], a2[t2 == t]
        mean = 0.75 * x1.mean(0) + 0.25 * x2.mean(0)
        var = 0.75 * ((x1 - mean) ** 2).mean(0) + 0.25 * ((x2 - mean) ** 2).mean(0)
        np.testing.assert_allclose(np.asarray(s2["mean"][t]), mean, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(s2["var"][t]), var, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(s2["mean"][T - 1]), np.asarray(s1["mean"][T - 1]))
    np.testing.assert_allclose(np.asarray(s2["var"][T - 1]), np.asarray(s1["var"][T - 1]))
    assert float(s2["count"]) == 2.0

    st = stats_standardizer(s2)
    episodes = jnp.asarray(rng.normal(size=(3, T, A)), jnp.float32)
    np.testing.assert_allclose(np.asarray(standardized_at(st, episodes, jnp.arange(T))),
                               np.asarray(standardized(st, episodes)), rtol=1e-6)
    window_t = jnp.asarray([[2, 3, 4]])
    got = standardized_at(st, episodes[:1, 2:], window_t)
    np.testing.assert_allclose(np.asarray(got[0, 1]), np.asarray((episodes[0, 3] - st[0][3]) / st[1][3]), rtol=1e-6)
