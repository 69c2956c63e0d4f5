"""Robotics (issue 5): episode wrapper, truncated MI term and MI-PPO on a tiny differentiable toy env
(fast to compile), then the Brax envs themselves (gradients through k MJX steps) and a CPU smoke run."""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from omegaconf import OmegaConf

from mipriv.envs.robotics import EpisodeEnv
from mipriv.envs.toy_turning import ToyTurning, toy_config
from mipriv.estimators.predictor import CausalTransformerPredictor
from mipriv.estimators.reparameterized import truncated_mi_curve, truncated_mi_term, unroll_actions
from tests.helpers import toy_member, with_random_predictor_head


def test_episode_env_redraws_u_and_restarts_at_the_time_limit():
    env = EpisodeEnv(ToyTurning(), horizon=3)
    es = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 256), jnp.zeros(256, jnp.int32))
    step = jax.jit(jax.vmap(env.step))
    a = jnp.ones((256, 2))
    u_first = np.asarray(es.env.info["u"])
    for t in range(3):
        es, tr = step(es, a)
        np.testing.assert_array_equal(np.asarray(tr["t"]), t)
        np.testing.assert_array_equal(np.asarray(tr["u"]), u_first)  # u fixed within the episode
    assert np.all(np.asarray(tr["truncated"]) == 1) and np.all(np.asarray(tr["done"]) == 1)
    np.testing.assert_array_equal(np.asarray(es.t), 0)
    u_new = np.asarray(es.env.info["u"])
    np.testing.assert_array_equal(np.asarray(es.env.obs[:, -1]), u_new)  # u in the observation follows
    assert 0.3 < np.mean(u_new != u_first) < 0.7  # redrawn per episode, not the first reset's u
    np.testing.assert_allclose(np.asarray(es.env.pipeline_state["pos"]), np.asarray(es.first["pos"]))  # restored
    # the pre-reset observation is kept for the value bootstrap at the time limit
    assert np.all(np.abs(np.asarray(tr["final_obs"][:, 0]) - np.asarray(es.env.obs[:, 0])) > 0.1)


def test_truncated_mi_term_masks_after_done_and_past_the_episode_end():
    env = ToyTurning(fall=0.25)
    s0 = env.reset(jax.random.PRNGKey(1))
    act = lambda obs, zeta: jnp.ones(2)  # runs away: |pos| passes 0.25 at the 2nd step
    actions, t, mask = unroll_actions(env, act, s0, 0, 5, horizon=100, key=jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(t), np.arange(5))
    np.testing.assert_array_equal(np.asarray(mask), [1, 1, 0, 0, 0])
    _, _, mask = unroll_actions(ToyTurning(), act, s0, 97, 5, horizon=100, key=jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(mask), [1, 1, 1, 0, 0])


def test_truncated_mi_gradient_is_pathwise_through_the_dynamics():
    """d I / d phi flows through the actions and the states they lead to; psi gets no gradient."""
    env = ToyTurning()
    pred = CausalTransformerPredictor(num_u=2, horizon=10, d_model=8, num_heads=2, num_layers=1)
    psi = pred.init(jax.random.PRNGKey(0), jnp.zeros((1, 3, 2)), jnp.zeros((1, 3), jnp.int32))
    psi = with_random_predictor_head(psi, jax.random.PRNGKey(1))  # untrained = uniform: no gradient to phi
    starts = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), 6))
    u = starts.info["u"]

    def mi(w, psi, remat=False):
        # policy: a = tanh(W obs + zeta); obs holds u and the (action-driven) velocity
        policy = lambda obs, zeta: jnp.tanh(w @ obs + 0.1 * zeta)
        return truncated_mi_term(env, policy, pred.apply, psi, starts, jnp.zeros(6, jnp.int32), u, 3, 10, 2,
                                 jax.random.PRNGKey(3), remat=remat)[0]

    w = 0.3 * jax.random.normal(jax.random.PRNGKey(4), (2, 5))
    g_w, g_psi = jax.jit(jax.grad(mi, argnums=(0, 1)))(w, psi)
    # mi.remat (recompute each step in the reverse pass) gives the same value and gradient
    v_r, g_r = jax.jit(jax.value_and_grad(lambda w: mi(w, psi, remat=True)))(w)
    mi = jax.jit(mi)
    assert np.all(np.isfinite(np.asarray(g_w))) and float(jnp.linalg.norm(g_w)) > 0
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g_psi))  # stop-gradient on psi
    # velocity columns get gradient only through the dynamics (obs velocity depends on earlier actions)
    assert float(jnp.abs(g_w[:, 2:4]).max()) > 0
    # the several-k curve (gradient-norm diagnostic) shares one unroll: its last entry is I at k = max(ks)
    policy = lambda obs, zeta: jnp.tanh(w @ obs + 0.1 * zeta)
    curve = truncated_mi_curve(env, policy, pred.apply, psi, starts, jnp.zeros(6, jnp.int32), u, (1, 3), 10, 2,
                               jax.random.PRNGKey(3))
    np.testing.assert_allclose(float(curve[1]), float(mi(w, psi)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(v_r), float(mi(w, psi)), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(g_r), np.asarray(g_w), rtol=1e-5, atol=1e-7)
    eps = 1e-3
    e = jnp.zeros_like(w).at[0, 4].set(eps)
    fd = (mi(w + e, psi) - mi(w - e, psi)) / (2 * eps)
    np.testing.assert_allclose(float(g_w[0, 4]), float(fd), rtol=0.05, atol=1e-4)


def test_grad_temperature_keeps_the_mi_value_and_unsaturates_its_gradient():
    """mi.grad_temperature T (scored_mi): the same I; per logit the likelihood score's gradient is
    (onehot(u) - p_T) / n instead of (onehot(u) - p) / n: equal at T = 1, about equal near p = 1/2, and
    far larger for a saturated predictor, with the same sign per position (binary u)."""
    from mipriv.estimators.reparameterized import scored_mi

    # [r, k, num_u]: saturated, ~1/2, confidently wrong, and a masked-out position
    z = jnp.array([[[10.0, 0.0], [0.1, 0.0], [-3.0, 0.0], [5.0, 0.0]]])
    u, t, mask = jnp.array([0]), jnp.arange(4)[None], jnp.array([[1.0, 1.0, 1.0, 0.0]])
    mi = lambda z, temp, term="likelihood": scored_mi(jax.nn.log_softmax(z), u, t, 2, mask, term, temp)
    for term in ("likelihood", "posterior_kl"):
        assert float(mi(z, 4.0, term)) == pytest.approx(float(mi(z, 1.0, term)), rel=1e-6)
    g1, g4 = jax.grad(mi)(z, 1.0), jax.grad(mi)(z, 4.0)
    onehot, live = jnp.array([1.0, 0.0]), mask[..., None]
    np.testing.assert_allclose(g1, live * (onehot - jax.nn.softmax(z)) / 3, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(g4, live * (onehot - jax.nn.softmax(z / 4.0)) / 3, rtol=1e-5, atol=1e-7)
    assert float(g4[0, 0, 0]) > 1000 * float(g1[0, 0, 0]) > 0  # 1 - sigmoid(2.5) vs 1 - sigmoid(10)
    assert float(g4[0, 1, 0]) == pytest.approx(float(g1[0, 1, 0]), rel=0.05)
    np.testing.assert_array_equal(np.sign(g4), np.sign(g1))
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    for bad in ({"mi.grad_temperature": 0.0}, {"mi.grad_temperature": float("inf")}):
        with pytest.raises(UserError, match="mi.grad_temperature must be finite and > 0"):
            validate_robotics(toy_config(**bad))
    with pytest.raises(UserError, match="needs mi.term=likelihood"):
        validate_robotics(toy_config(**{"mi.grad_temperature": 4.0, "mi.term": "posterior_kl"}))
    validate_robotics(toy_config(**{"mi.grad_temperature": 4.0}))


def test_episode_env_with_history_records_the_episodes_actions():
    """keep_history: row t of the state's history is the action taken at step t of this episode, later
    rows zero; an auto-reset clears it; history_from is t0 for an episode begun part-way, then 0."""
    env = EpisodeEnv(ToyTurning(), horizon=3).with_history()
    es = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2), jnp.asarray([0, 1], jnp.int32))
    assert es.history.shape == (2, 3, 2) and es.history_from.tolist() == [0, 1]
    step = jax.jit(jax.vmap(env.step))
    acts = [jnp.full((2, 2), 0.1 * (i + 1)) for i in range(4)]
    es, _ = step(es, acts[0])  # env 0 at t 0, env 1 at t 1
    np.testing.assert_allclose(np.asarray(es.history[0]), [[0.1, 0.1], [0, 0], [0, 0]])
    np.testing.assert_allclose(np.asarray(es.history[1]), [[0, 0], [0.1, 0.1], [0, 0]])
    es, _ = step(es, acts[1])  # env 1 reaches T = 3: auto-reset
    np.testing.assert_allclose(np.asarray(es.history[0]), [[0.1, 0.1], [0.2, 0.2], [0, 0]], rtol=1e-6)
    assert float(jnp.abs(es.history[1]).max()) == 0 and es.history_from.tolist() == [0, 0]
    es, _ = step(es, acts[2])
    np.testing.assert_allclose(np.asarray(es.history[1]), [[0.3, 0.3], [0, 0], [0, 0]], rtol=1e-6)
    assert EpisodeEnv(ToyTurning(), horizon=3).reset(jax.random.PRNGKey(0)).history is None  # off by default


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_prefix_mi_term_scores_u_from_the_recorded_actions_then_the_unrolled_ones():
    """mi.context=episode: the MI term's log p(u | .) at the unroll's step t0 + c is the predictor's on
    the whole prefix (recorded a_0..a_{t0-1}, then the c + 1 unrolled actions), which differs from
    the window's; d I / d phi is finite, non-zero, and flows through the unrolled actions only."""
    from mipriv.estimators.predictor import log_prob_of, predictor_log_prob, truncated_mi_estimate
    from mipriv.estimators.reparameterized import prefix_log_probs

    env = ToyTurning()
    T, k, r = 10, 3, 4
    pred = CausalTransformerPredictor(num_u=2, horizon=T, d_model=8, num_heads=2, num_layers=1)
    psi = with_random_predictor_head(pred.init(jax.random.PRNGKey(0), jnp.zeros((1, k, 2)), jnp.zeros((1, k), jnp.int32)),
                                     jax.random.PRNGKey(1))
    starts = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), r))
    u, t0 = starts.info["u"], jnp.asarray([0, 2, 5, 8], jnp.int32)  # the last unroll runs past T
    recorded = jax.random.uniform(jax.random.PRNGKey(5), (r, T, 2), minval=-1, maxval=1)
    history = recorded * (jnp.arange(T)[None, :, None] < t0[:, None, None])
    w = 0.3 * jax.random.normal(jax.random.PRNGKey(4), (2, 5))

    def mi(w, history, context=True):
        policy = lambda obs, zeta: jnp.tanh(w @ obs + 0.1 * zeta)
        extra = {"history": history, "valid": jnp.asarray([1.0, 1.0, 1.0, 0.0])} if context else {}
        return truncated_mi_term(env, policy, pred.apply, psi, starts, t0, u, k, T, 2, jax.random.PRNGKey(3), **extra)

    value, (actions, t_index, mask) = jax.jit(mi)(w, history)
    np.testing.assert_array_equal(np.asarray(mask), [[1, 1, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0]])  # valid = 0
    expect = np.zeros((r, k))
    for i in range(r):
        for c in range(k):
            t = int(t0[i]) + c
            if t >= T:
                continue
            prefix = jnp.concatenate([history[i, :t0[i]], actions[i, :c + 1]])  # a_0 .. a_t
            expect[i, c] = float(predictor_log_prob(pred.apply, psi, prefix[None], jnp.arange(t + 1)[None], u[i:i + 1])[0, -1])
    got = np.asarray(log_prob_of(prefix_log_probs(pred.apply, psi, history, actions, t_index), u, t_index))
    live = np.asarray(t_index) < T
    np.testing.assert_allclose(got[live], expect[live], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(value), float(truncated_mi_estimate(jnp.asarray(got), -jnp.log(2.0), mask)),
                               rtol=1e-5, atol=1e-7)
    window = np.asarray(predictor_log_prob(pred.apply, psi, actions, t_index, u))
    assert np.abs(got[1:3] - window[1:3]).max() > 1e-3  # the recorded prefix changes the reading
    g_w, g_h = jax.jit(jax.grad(lambda w, h: mi(w, h)[0], argnums=(0, 1)))(w, history)
    assert np.all(np.isfinite(np.asarray(g_w))) and float(jnp.linalg.norm(g_w)) > 0
    assert float(jnp.abs(g_h).max()) == 0.0  # the recorded actions are data


def test_mi_constraint_hides_u_on_the_toy_turning_task():
    """Algorithm 3 end to end on the toy turning task (the turning-ant in miniature): unconstrained PPO
    moves along the active axis and its actions reveal u (fresh held-out predictor: I(a_1:t; u_t) ~ log 2);
    with eps = 0.01 and the PID lambda it moves diagonally for both u, I ~ 0, at little cost in reward."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**{"train.epochs": 120, "train.log_every": 120, "ppo.num_envs": 64, "ppo.unroll_length": 8,
                        "ppo.num_minibatches": 4, "mi.k": 4, "mi.rollouts": 32, "mi.windows": 64, "mi.d_model": 16,
                        "mi.eval_steps": 200, "mi.eval_d_model": 16, "eval.episodes": 512, "mi.grad_norm_ks": [1, 4]})
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
    # members: unconstrained, eps = 0.01 (PID), eps = inf (the sweep's unconstrained member), fixed lambda = 2
    members = jax.tree.map(lambda *x: jnp.stack(x), toy_member(), toy_member(eps=0.01, dual_lr=1.0),
                           toy_member(eps=float("inf"), dual_lr=1.0), toy_member(lam0=2.0))
    state = jax.jit(jax.vmap(algo.init))(members)
    assert len(np.unique(np.asarray(state.env_state.t))) > 1  # desynchronised episode clocks
    state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
    for key in ("return", "mi_batch", "loss_policy", "loss_critic", "grad_norm", "mi_grad_norm", "loss_predictor",
                "mi_grad_norm_k1", "mi_grad_norm_k4"):
        assert np.all(np.isfinite(np.asarray(metrics[key]))), key
    assert np.asarray(metrics["mi_grad_norm_k4"])[:, :5].min() > 0
    assert np.asarray(state.iteration).tolist() == [120] * 4
    lam = np.asarray(state.lagrange.lam)
    assert lam[0] == 0.0 and lam[2] == 0.0 and lam[3] == 2.0  # fixed multipliers and eps = inf keep lam0
    assert lam[1] > 0.0
    ev = jax.jit(jax.vmap(lambda p, k: algo.evaluate(p, k, 512, 64)))(state.policy_params, members.key)
    assert np.asarray(ev["trajectories"]["x"]).shape == (4, 64, 8, 2)
    mi = np.asarray(ev["mi_per_t"])
    ret = np.asarray(ev["return_mean"])
    assert mi[0, -4:].mean() > 0.5  # unconstrained: u read off the actions (log 2 = 0.69)
    assert mi[1].mean() < 0.08  # constrained: hidden over the whole trajectory, not just k steps
    assert ret[1] > 0.75 * ret[0] and ret[0] > 8.0
    best = np.asarray(ev["predictor_best_step"])  # the fresh predictor's kept step: 0 = its uniform start
    assert best[0] > 0 and np.all(mi[best == 0] == 0.0) and np.asarray(ev["eval_episodes"]).tolist() == [512] * 4
    x = np.asarray(ev["trajectories"]["x"])[:, :, -1]  # final positions [member, episode, 2]
    u = np.asarray(ev["trajectories"]["u"])[:, :, 0]
    ends = [[x[m][u[m] == v].mean(0) for v in (0, 1)] for m in range(2)]
    assert np.linalg.norm(ends[0][0] - ends[0][1]) > 1.0  # unconstrained: the paths part by u
    assert np.linalg.norm(ends[1][0] - ends[1][1]) < 0.5 and np.all(ends[1][0] > 0.3)  # constrained: one diagonal


# The held-gradient / mi.every tests share their runs (one compile each, cached per worker; the
# xdist group keeps both tests on one worker): 40 iterations of 8 gradient steps on the toy turning
# task, members lambda = 0, fixed lambda = 2, and eps = 0.01 with the PID.
HELD_BASE = {"train.epochs": 40, "train.log_every": 40, "ppo.num_envs": 64, "ppo.unroll_length": 8,
             "ppo.num_minibatches": 4, "mi.k": 4, "mi.rollouts": 64, "mi.windows": 64, "mi.d_model": 16,
             "mi.eval_steps": 200, "mi.eval_d_model": 16, "eval.episodes": 512}


def _held_members():
    return jax.tree.map(lambda *x: jnp.stack(x), toy_member(), toy_member(lam0=2.0), toy_member(eps=0.01, dual_lr=1.0))


@functools.lru_cache(maxsize=None)
def _held_run(hold: bool, predictor_every: int, every: int):
    """(algo, final state, metrics) of one toy MI-PPO run with mi.hold / mi.predictor_every / mi.every."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**HELD_BASE, **{"mi.hold": hold, "mi.predictor_every": predictor_every, "mi.every": every})
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
    members = _held_members()
    state = jax.jit(jax.vmap(algo.init))(members)
    state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
    return algo, state, jax.device_get(metrics)


@functools.lru_cache(maxsize=None)
def _held_evaluator():
    """Fresh-predictor evaluation of the members' policies (512 episodes): the same program for every
    run above (evaluation reads none of mi.hold / mi.every / mi.predictor_every), compiled once."""
    algo = _held_run(True, 1, 8)[0]
    return jax.jit(jax.vmap(lambda p, k: algo.evaluate(p, k, 512, 8)))


def _held_full_mi(state):
    """Full-trajectory MI per member, averaged over t (held-out fresh predictor)."""
    return np.asarray(_held_evaluator()(state.policy_params, _held_members().key)["mi_per_t"]).mean(-1)


@pytest.mark.slow  # out of the default suite for its time (session 42); the held path stays in it via test_hold_pid_skips_a_dropped_unroll_...[8]
@pytest.mark.xdist_group("toy_held_runs")
def test_held_mi_gradient_acts_on_the_steps_between_unrolls():
    """mi.hold with mi.every = n: the unroll's d I / d phi, times lambda, is added on the n - 1 steps
    after it too. With lambda = 0 holding changes nothing (up to float rounding); with a fixed lambda = 2 the
    held policy differs from the unheld one and hides u on the toy turning task (full-trajectory MI
    0.05 vs 0.67 at lambda = 0; unheld at lambda = 2 it stayed at 0.67, see benchmarks/RESULTS.md).
    mi.predictor_every = 4 (2 predictor steps of 4 x the windows per 8 gradient steps) changes the
    run, and its predictor still learns u at lambda = 0 (NLL 0.69 -> ~0.02) while u stays hidden at 2."""
    out, mi, nll = {}, {}, {}
    for hold, pe in ((False, 1), (True, 1), (True, 4)):
        _, state, metrics = _held_run(hold, pe, 8)
        out[hold, pe] = jax.tree.leaves(state.policy_params["net"])
        nll[hold, pe] = np.asarray(metrics["loss_predictor"])[:, -1]
        if hold:
            mi[pe] = _held_full_mi(state)  # unheld at lambda = 2 measured 0.67 (RESULTS.md)
    p0, p1, p4 = out[False, 1], out[True, 1], out[True, 4]
    for a, b in zip(p0, p1):
        np.testing.assert_allclose(np.asarray(a)[0], np.asarray(b)[0], rtol=1e-4, atol=1e-5)  # lambda = 0: same
    assert max(float(np.abs(np.asarray(a)[1] - np.asarray(b)[1]).max()) for a, b in zip(p0, p1)) > 1e-3
    assert max(float(np.abs(np.asarray(a)[1] - np.asarray(b)[1]).max()) for a, b in zip(p1, p4)) > 1e-3  # lambda = 2
    for pe in (1, 4):  # held: u hidden (unheld, the penalty acts on 1/8 of the steps)
        assert mi[pe][0] > 0.5 and mi[pe][1] < 0.15, (pe, mi[pe])
        assert nll[True, pe][0] < 0.15, (pe, nll)  # lambda = 0: the training predictor has learned u


@pytest.mark.slow  # out of the default suite for its time (session 42); the held path stays in it via test_hold_pid_skips_a_dropped_unroll_...[8]
@pytest.mark.xdist_group("toy_held_runs")
def test_mi_every_beyond_one_iteration_unrolls_every_few_iterations_and_holds_across_them():
    """mi.every = 2 x the gradient steps per iteration: the k-step unroll and the PID step run on every
    second iteration only, and mi.hold carries that unroll's d I / d phi (in the train state) over the
    next iteration's steps. With lambda = 0 the run equals mi.every = steps per iteration (the same PPO
    and predictor steps); with a PID lambda it changes only after unroll iterations, the iterations
    between report the last unroll's MI, and with a fixed lambda = 2 the held gradient hides u."""
    from mipriv.algorithms.mi_ppo import MIPPO

    members = _held_members()
    runs = {every: _held_run(True, 1, every) for every in (8, 16)}  # 8 gradient steps per iteration
    assert runs[8][0].mi_cycle == 1 and runs[16][0].mi_cycle == 2
    leaves = {e: jax.tree.leaves(runs[e][1].policy_params["net"]) for e in runs}
    for a, b in zip(leaves[8], leaves[16]):  # lambda = 0: the same run
        np.testing.assert_allclose(np.asarray(a)[0], np.asarray(b)[0], rtol=1e-4, atol=1e-5)
    algo, state, metrics = runs[16]
    mi, lam = np.asarray(metrics["mi_batch"]), np.asarray(metrics["lam"])
    np.testing.assert_array_equal(mi[:, 1::2], mi[:, 0::2])  # between unrolls: the last unroll's MI
    assert np.all(np.diff(mi[2, 0::2]) != 0)  # a fresh unroll on every second iteration
    # "lam" is lambda at an iteration's first step (an unroll's: before its PID step): the PID steps
    # once per unroll (then the iteration between shows the new lambda) and not between unrolls
    assert np.sum(lam[2, 1::2] != lam[2, 0::2]) >= 15
    np.testing.assert_array_equal(lam[2, 2::2], lam[2, 1:-1:2])
    assert float(jnp.abs(jax.tree.leaves(state.mi_held)[0][1]).max()) > 0  # the held gradient is kept
    mi_full = _held_full_mi(state)
    # lambda = 0 reveals u (~0.67 nats of ln 2 = 0.69); held lambda = 2 hides it: 0.12-0.16 over five
    # evaluation draws of the same trained policy (session 17), so the bound leaves room for the draw
    assert mi_full[0] > 0.5 and mi_full[1] < 0.2, mi_full

    # directly: an iteration between unrolls applies lambda x the state's held gradient on its steps
    # (lambda = 2 member: moved by it; lambda = 0 member: not), and with mi.hold=false it does not
    between = jax.jit(jax.vmap(lambda s, m: algo.update(s, m, False)[0].policy_params["net"]))
    zero = state.replace(mi_held=jax.tree.map(jnp.zeros_like, state.mi_held))
    held, unheld = jax.tree.leaves(between(state, members)), jax.tree.leaves(between(zero, members))
    gap = lambda i: max(float(np.abs(np.asarray(a)[i] - np.asarray(b)[i]).max()) for a, b in zip(held, unheld))
    assert gap(1) > 1e-5 and gap(0) < 1e-7, (gap(0), gap(1))  # (one iteration of AdamW steps: ~3e-4)
    no_hold = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{**HELD_BASE, "mi.every": 16, "mi.hold": False}))
    between = jax.jit(jax.vmap(lambda s, m: no_hold.update(s, m, False)[0].policy_params["net"]))
    for a, b in zip(jax.tree.leaves(between(state, members)), unheld):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow  # out of the default suite for its time (session 42)
def test_a_dropped_unroll_keeps_the_last_good_held_gradient_across_iterations():
    """mi.every = 2 iterations' steps and the unroll of iteration 4 non-finite (debug.nan_mi_at_iteration):
    it is dropped (mi_dropped, MI shown 0 there), and the iteration after it holds iteration 2's
    gradient and shows its MI, instead of no penalty and an MI of 0."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**{"train.epochs": 6, "train.log_every": 2, "mi.every": 8, "mi.hold": True,
                        "debug.nan_mi_at_iteration": 4})  # 4 gradient steps per iteration: unrolls at 0, 2, 4
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(lam0=1.0))
    state = jax.jit(jax.vmap(algo.init))(members)
    chunk = jax.jit(jax.vmap(algo.run_chunk))
    rows = []
    for _ in range(3):
        state, m, _ = chunk(state, members)
        rows.append(m)
        if len(rows) == 2:
            held_2 = jax.tree.leaves(state.mi_held)
    mi, dropped = (np.concatenate([np.asarray(r[k]) for r in rows], 1)[0] for k in ("mi_batch", "mi_dropped"))
    assert dropped.tolist() == [0, 0, 0, 0, 1, 0] and mi[4] == 0 and mi[2] != 0, (dropped, mi)
    assert mi[3] == mi[2] and mi[5] == mi[2]
    assert any(float(np.abs(np.asarray(a)).max()) > 0 for a in held_2)
    for a, b in zip(jax.tree.leaves(state.mi_held), held_2):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _hold_pid_run(members, every: int, hold_pid: bool, **cfg_items):
    """(cfg, initial state, final state, metrics) of a toy MI-PPO run with mi.hold and mi.every = ``every``."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**{"mi.every": every, "mi.hold": True, "mi.hold_pid": hold_pid, **cfg_items})
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
    state0 = jax.jit(jax.vmap(algo.init))(members)
    state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state0, members)
    return cfg, state0, state, metrics


def _assert_pid_matches_by_hand(cfg, state0, state, readings, eps):
    """Member 0's PID state after the run equals pid_update (Algorithm 4) applied to ``readings`` in turn."""
    from mipriv.lagrange import pid_update

    pid = jax.tree.map(lambda x: x[0], state0.lagrange)
    for m in readings:
        pid = pid_update(pid, m, eps, cfg.mi.kp, cfg.mi.ki, cfg.mi.kd)
    for got, want in zip(jax.tree.map(lambda x: x[0], state.lagrange), pid):
        np.testing.assert_allclose(float(got), float(want), rtol=1e-5, atol=1e-6)


@pytest.mark.slow  # out of the default suite for its time (session 44: two runs, 105 s there); mi.hold_pid and
# mi.every beyond one iteration stay in it via test_hold_pid_skips_a_dropped_unroll_...[8] (its by-hand PID check);
# the held run without mi.hold_pid (one PID step per unroll) and an eps = inf member's lambda = 0 are checked here only
@pytest.mark.parametrize("every", [4, 8])  # 4 gradient steps per iteration: one unroll per 1 / 2 iterations
def test_hold_pid_runs_algorithm_4_after_every_held_step_with_the_held_measurement(every):
    """mi.hold_pid: after an unroll's step the PID (Algorithm 4) also steps after each of the held
    steps up to the next unroll, with that unroll's measurement, so lambda's integral grows by
    mi.every x (I - eps) per unroll instead of (I - eps). Checked against pid_update applied by hand
    to the iterations' logged I; without mi.hold_pid the PID steps once per unroll."""
    eps = -0.5  # a budget below any reading: delta > 0, so the integral is never clipped at 0
    # and an unconstrained sweep member (eps = inf), which keeps lambda = lam0 = 0 on held steps too
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(eps=eps, dual_lr=1.0), toy_member(eps=float("inf"), dual_lr=1.0))
    integral = {}
    for hold_pid in (True, False):
        cfg, state0, state, metrics = _hold_pid_run(members, every, hold_pid, **{"train.epochs": 2, "train.log_every": 2})
        mi = np.asarray(metrics["mi_batch"])[0]  # every = 8: iteration 1 repeats iteration 0's unroll
        # 4 gradient steps per iteration; without hold_pid one PID step per unroll
        readings = [mi[i] for i in range(2) for _ in range(4 if hold_pid else int(every == 4 or i == 0))]
        _assert_pid_matches_by_hand(cfg, state0, state, readings, eps)
        integral[hold_pid] = float(state.lagrange.integral[0])
        assert float(state.lagrange.lam[1]) == 0.0 and float(state.lagrange.integral[1]) == 0.0
    assert integral[True] > 3 * integral[False] > 0, integral


@pytest.mark.parametrize("every", [pytest.param(4, marks=pytest.mark.slow), 8])  # 8 in the default suite: its check of mi.hold_pid and of mi.every beyond one iteration
def test_hold_pid_skips_a_dropped_unroll_and_holds_the_last_good_measurement(every):
    """mi.hold_pid with a non-finite unroll (debug.nan_mi_at_iteration): the dropped unroll's step
    feeds nothing to the PID. With one unroll per iteration (every = 4) its held steps do not step it
    either (their held gradient is the dropped one, zeroed); with one per two iterations (every = 8)
    the held steps keep the last good unroll's gradient (see
    test_a_dropped_unroll_keeps_the_last_good_held_gradient_across_iterations) and so its
    measurement. Checked against pid_update applied by hand to the iterations' logged I."""
    eps, nan_at = -0.5, 1 if every == 4 else 2  # every = 8: unrolls at iterations 0 and 2
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(eps=eps, dual_lr=1.0))
    cfg, state0, state, metrics = _hold_pid_run(members, every, True, **{
        "train.epochs": 4, "train.log_every": 4, "debug.nan_mi_at_iteration": nan_at})
    mi, dropped = np.asarray(metrics["mi_batch"])[0], np.asarray(metrics["mi_dropped"])[0]
    assert dropped.tolist() == [int(i == nan_at) for i in range(4)] and mi[nan_at] == 0, (dropped, mi)
    if every == 4:  # 4 PID steps in each iteration but the dropped one's
        readings = [m for i, m in enumerate(mi) for _ in range(4) if i != nan_at]
    else:  # iteration 0's reading on every step but the dropped unroll's
        readings = [mi[0]] * 15
    _assert_pid_matches_by_hand(cfg, state0, state, readings, eps)


def test_hold_pid_needs_a_held_gradient():
    from mipriv.config import validate
    from mipriv.errors import UserError

    with pytest.raises(UserError, match="mi.hold_pid=true needs mi.hold=true"):
        validate(toy_config(**{"mi.every": 4, "mi.hold": False, "mi.hold_pid": True}))


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_mi_max_grad_norm_clips_the_held_mi_gradient_alone():
    """mi.max_grad_norm = c: the unroll's d I / d phi (held in the state, mi.every = 2 iterations' steps)
    is scaled down to global norm c when longer, while ``mi_grad_norm`` still reports the raw norm;
    without it the held gradient has the raw norm. (Iteration 0's untrained predictor scores 0, so the
    check reads iteration 2's unroll; the clip changed the policy's steps before it, so its raw norm
    and MI differ a little from the unclipped run's.)"""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.algorithms.score_pg import global_norm

    runs = {}
    for clip in (None, 1e-4):
        cfg = toy_config(**{"train.epochs": 4, "train.log_every": 4, "mi.every": 8, "mi.hold": True,
                            "mi.max_grad_norm": clip})  # 4 gradient steps per iteration: unrolls at 0 and 2
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
        members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(lam0=1.0))
        state = jax.jit(jax.vmap(algo.init))(members)
        state, m, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
        held = float(jax.vmap(global_norm)(state.mi_held)[0])
        runs[clip] = held, float(np.asarray(m["mi_grad_norm"])[0, 2]), float(np.asarray(m["mi_batch"])[0, 2])
    (held, raw, mi), (held_c, raw_c, mi_c) = runs[None], runs[1e-4]
    assert raw > 1e-2 and held == pytest.approx(raw, rel=1e-4), runs  # no clip: the held gradient is raw
    assert raw_c > 1e-2 and mi_c != 0, runs
    assert held_c == pytest.approx(1e-4, rel=1e-3), runs  # clipped to the bound


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_mi_predictor_lr_scales_the_predictors_step_alone():
    """mi.predictor_lr: one gradient step per iteration moves the predictor by predictor_lr / train.lr
    times the default step (AdamW's first update, scaled), leaves the policy's step unchanged, and
    predictor_lr = train.lr trains exactly as null (the paper's one rate). A value <= 0 is refused."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    member = toy_member(lam0=1.0)
    deltas = {}
    for lr in (None, 3e-3, 1.2e-2):  # toy_config's train.lr is 3e-3
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.num_minibatches": 1, "ppo.update_epochs": 1,
                                                                "mi.predictor_lr": lr}))
        state = jax.jit(algo.init)(member)
        new, _ = jax.jit(algo.update)(state, member)
        deltas[lr] = [jax.tree.leaves(jax.tree.map(lambda a, b: np.asarray(a) - np.asarray(b), getattr(new, f),
                                                   getattr(state, f))) for f in ("predictor_params", "policy_params")]
    (psi0, pi0), (psi1, pi1), (psi4, pi4) = deltas[None], deltas[3e-3], deltas[1.2e-2]
    assert max(float(np.abs(d).max()) for d in psi0) > 1e-4  # the predictor does move
    for a, b, c in zip(psi0, psi1, psi4):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(c, 4 * a, rtol=1e-4, atol=1e-9)
    for a, b, c in zip(pi0, pi1, pi4):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    with pytest.raises(UserError, match="mi.predictor_lr must be > 0"):
        validate_robotics(toy_config(**{"mi.predictor_lr": 0.0}))


def test_mi_context_episode_trains_its_predictor_on_each_episodes_whole_prefix():
    """mi.context=episode in MI-PPO: the env states record the episode's actions; the predictor's batch
    (prefix_batch) is each env's episode at the batch start, recorded actions then the batch's (which,
    where the episode runs on past the batch, is what the env itself recorded by its end), masked to
    its whole prefix up to the batch's last step in it and not at all where it began part-way; then
    the episode an env began in the batch, as the env recorded it by the batch's end. A few iterations train (finite, the
    predictor has data, the MI term moves the policy). Refused: another
    context, or one with predictor_every / grad_norm_ks."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    cfg = toy_config(**{"mi.context": "episode", "train.epochs": 4, "train.log_every": 4, "ppo.num_envs": 16})
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)  # horizon 8, 4 steps per batch
    member = toy_member(lam0=1.0)
    collect = jax.jit(lambda s: algo.collect(s.policy_params, s.critic_params, s.env_state, s.key))
    batch = jax.jit(algo.prefix_batch)

    def check(starts, end, tr):
        seq, mask, u = (np.asarray(x) for x in batch(tr, starts, end))
        t0, done, t_end = np.asarray(starts.t), np.asarray(tr.done), np.asarray(end.t)
        full = np.asarray(starts.history_from) == 0
        for n in range(16):
            steps = int(np.argmax(done[:, n])) + 1 if done[:, n].any() else 4  # the batch's steps in that episode
            np.testing.assert_array_equal(np.nonzero(mask[n])[0], np.arange(t0[n] + steps) if full[n] else [])
            np.testing.assert_array_equal(seq[n, :t0[n]], np.asarray(starts.history[n, :t0[n]]))
            np.testing.assert_array_equal(seq[n, t0[n]:t0[n] + steps], np.asarray(tr.action[:steps, n]))
            assert not seq[n, t0[n] + steps:].any() and u[n] == int(starts.env.info["u"][n])
            if not done[:, n].any():  # still running: the env's own record agrees; no second episode
                np.testing.assert_array_equal(seq[n], np.asarray(end.history[n]))
                assert not mask[16 + n].any()
            else:  # the episode begun in the batch: all its rows so far
                np.testing.assert_array_equal(np.nonzero(mask[16 + n])[0], np.arange(t_end[n]))
                np.testing.assert_array_equal(seq[16 + n], np.asarray(end.history[n]))
                assert u[16 + n] == int(end.env.info["u"][n])
        return full, done

    state = jax.jit(algo.init)(member)
    assert state.env_state.history.shape == (16, 8, 2)
    end, tr = collect(state)
    full, _ = check(state.env_state, end, tr)
    assert not full.all()  # the first batch: episodes begun part-way (desynchronised clocks) are left out
    state, metrics, _ = jax.jit(algo.run_chunk)(state, member)
    m = jax.device_get(metrics)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in m.values())
    # the predictor's batch is not empty (its NLL near log 2 this early) and the MI term moves the policy
    assert np.all(np.asarray(m["loss_predictor"])[1:] > 0.3) and np.all(np.asarray(m["mi_grad_norm"])[1:] > 0), m
    end, tr = collect(state)
    full, done = check(state.env_state, end, tr)
    assert full.all() and done.any(0).any() and (~done.any(0)).any()  # both cases seen
    for bad, message in [({"mi.context": "full"}, "mi.context must be 'window'"),
                         ({"mi.context": "episode", "mi.grad_norm_ks": [1]}, "does not yet combine"),
                         ({"mi.context": "episode", "mi.predictor_every": 2, "mi.every": 2}, "does not yet combine")]:
        with pytest.raises(UserError, match=message):
            validate_robotics(toy_config(**bad))


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_mi_sequences_trains_on_episode_prefixes_drawn_among_those_with_steps():
    """mi.context=episode with mi.sequences = S: the predictor's loss is the per-step NLL over S of
    prefix_batch's 2n prefixes, drawn without replacement among those with a step to train on (the
    first batch leaves many empty); null, or S = how many have one, gives the whole batch's loss."""
    from itertools import combinations

    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError
    from mipriv.estimators.predictor import predictor_log_prob

    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"mi.context": "episode", "mi.sequences": None,
                                                            "mi.dropout": 0.0, "ppo.num_envs": 16}))
    state = jax.jit(algo.init)(toy_member())
    end, tr = jax.jit(lambda s: algo.collect(s.policy_params, s.critic_params, s.env_state, s.key))(state)
    leaves, tree = jax.tree_util.tree_flatten(state.predictor_params)  # a predictor that tells the prefixes apart
    psi = tree.unflatten([x + 0.5 * jax.random.normal(jax.random.PRNGKey(i), x.shape) for i, x in enumerate(leaves)])
    starts = state.env_state
    seq, mask, u = algo.prefix_batch(tr, starts, end)
    pos = jnp.broadcast_to(jnp.arange(8), mask.shape)
    logp = predictor_log_prob(lambda p, a, t: algo.predictor.apply(p, a, t, deterministic=True), psi, seq, pos, u)
    nll, count = np.asarray(-jnp.sum(logp * mask, 1)), np.asarray(jnp.sum(mask, 1))
    valid = np.nonzero(count > 0)[0]
    assert 3 < len(valid) < 30, len(valid)

    def loss(S, seed):
        algo.S = S  # read at trace time
        return float(jax.jit(lambda k: algo.prefix_predictor_loss(psi, tr, starts, end, k))(jax.random.PRNGKey(seed)))

    whole = nll.sum() / count.sum()
    assert MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"mi.context": "episode", "mi.sequences": 3})).S == 3
    for S in (None, len(valid), len(valid) + 2, 32, 40):  # all with steps (then empty ones, which add nothing)
        np.testing.assert_allclose([loss(S, 0), loss(S, 1)], whole, rtol=1e-5)
    assert np.ptp(nll[valid] / count[valid]) > 0.05  # the prefixes' losses differ, so the draw shows
    subsets = np.array([nll[list(c)].sum() / count[list(c)].sum() for c in combinations(valid, 3)])
    drawn = [loss(3, seed) for seed in range(6)]
    for v in drawn:  # each is the loss of 3 prefixes with steps (an empty one drawn would leave 2 or fewer)
        assert np.min(np.abs(subsets - v) / abs(v)) < 1e-5, v
    assert len({round(v, 6) for v in drawn}) > 1  # drawn afresh per key
    with pytest.raises(UserError, match="mi.sequences must be >= 1"):
        validate_robotics(toy_config(**{"mi.context": "episode", "mi.sequences": 0}))


def test_batch_kl_estimates_the_closed_form_gaussian_kl():
    """MIPPO.batch_kl (the approx_kl metric and ppo.target_kl's measure): the k3 estimate over actions
    drawn from the behaviour policy matches KL(behaviour || new) of the pre-tanh Gaussians in closed form."""
    from types import SimpleNamespace

    from mipriv.algorithms.mi_ppo import MIPPO, init_norm

    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config())
    k_net, k_shift, k_obs, k_raw = jax.random.split(jax.random.PRNGKey(0), 4)
    old = algo.policy_net.init(k_net, jnp.zeros((algo.O,)))
    leaves, tree = jax.tree_util.tree_flatten(old)
    shifts = jax.random.split(k_shift, len(leaves))
    new = tree.unflatten([x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, shifts)])
    norm = init_norm(algo.O)
    obs = jax.random.normal(k_obs, (40000, algo.O))
    (m0, s0), (m1, s1) = algo.dist(old, norm, obs), algo.dist(new, norm, obs)
    raw = m0 + s0 * jax.random.normal(k_raw, m0.shape)
    tr = SimpleNamespace(obs=obs, raw=raw, logp=algo.log_prob(m0, s0, raw))
    exact = jnp.mean(jnp.sum(jnp.log(s1 / s0) + (s0 ** 2 + (m0 - m1) ** 2) / (2 * s1 ** 2) - 0.5, -1))
    assert float(exact) > 1e-3  # a real change of the policy
    np.testing.assert_allclose(float(algo.batch_kl(new, norm, tr)), float(exact), rtol=0.05)
    assert abs(float(algo.batch_kl(old, norm, tr))) < 1e-6


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_target_kl_stops_the_iterations_gradient_steps_once_the_policy_moved_too_far():
    """ppo.target_kl: with a tiny target the first step (the behaviour policy itself, KL 0) is taken and
    the iteration's 3 later ones are left out (kl_stopped_steps), so the policy moves less (approx_kl);
    a target never reached trains exactly as none (the default)."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    member = toy_member(lam0=1.0, eps=0.01, dual_lr=0.1)
    out = {}
    for name, target in (("none", None), ("tiny", 1e-9), ("huge", 1e9)):
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.target_kl": target}))
        state = jax.jit(algo.init)(member)
        out[name] = jax.jit(algo.update)(state, member)
    steps = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config()).steps_per_iteration
    assert steps == 4
    (none, m_none), (tiny, m_tiny), (huge, m_huge) = out["none"], out["tiny"], out["huge"]
    assert int(m_none["kl_stopped_steps"]) == 0 and int(m_huge["kl_stopped_steps"]) == 0
    assert int(m_tiny["kl_stopped_steps"]) == steps - 1
    assert 0 < float(m_tiny["approx_kl"]) < float(m_none["approx_kl"])
    for a, b in zip(jax.tree.leaves((huge.policy_params, huge.critic_params, huge.predictor_params, huge.lagrange)),
                    jax.tree.leaves((none.policy_params, none.critic_params, none.predictor_params, none.lagrange))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(UserError, match="ppo.target_kl must be > 0"):
        validate_robotics(toy_config(**{"ppo.target_kl": 0.0}))


def test_final_update_block_warns_only_of_a_members_large_last_approx_kl(tmp_path):
    """results.json "final_update" (mipriv.runner.final_update_block, ppo.final_kl_warn): from a
    metrics.csv, per member, the last iteration's approx_kl beside its median and the mean training
    return of the last iterations; a warning (in the run's table too) only for a member whose LAST
    approx_kl exceeds the threshold, quoting its evaluated reward; a mid-run spike, a null threshold
    and an algorithm without approx_kl (no block) do not warn."""
    from mipriv.loggers import MetricsCSV
    from mipriv.runner import attach_final_update, final_update_block, results_table

    csv_path = tmp_path / "metrics.csv"
    log = MetricsCSV(csv_path, horizon=2)
    kls = {"collapsed": [0.02, 0.04, 0.03, 24.8], "spiked": [0.02, 3.0, 0.04, 0.03], "at_threshold": [0.02, 1.0],
           "nan": [0.02, float("nan")], "no_arm": [0.01, 5.0]}
    for label, kl in kls.items():
        rows = [{"arm": label, "seed": 1, "iteration": i, "approx_kl": k, "return": -20.0 - i} for i, k in enumerate(kl)]
        log.write(rows[::-1])  # out of order
    # a resumed run's repeat of iteration 3: the row written last counts, once
    log.write([{"arm": "spiked", "seed": 1, "iteration": 3, "approx_kl": 0.03, "return": -23.0}])
    log.close()
    arms = {label: {"per_seed": [{"seed": 1, "reward_sampled": r}]}
            for label, r in (("collapsed", -39.6), ("spiked", -21.0), ("at_threshold", -20.0), ("nan", -20.0))}
    block = final_update_block(csv_path, arms, kl_warn=1.0, last=2)
    got = {m["arm"]: m for m in block["members"]}
    assert got["collapsed"]["approx_kl"] == pytest.approx(24.8) and got["collapsed"]["iteration"] == 3
    assert got["collapsed"]["approx_kl_median"] == pytest.approx(0.035)
    assert got["collapsed"]["return_last"] == pytest.approx(-22.5) and got["collapsed"]["last"] == 2
    assert got["spiked"]["approx_kl"] == pytest.approx(0.03)
    assert got["spiked"]["approx_kl_median"] == pytest.approx(0.035)  # 4 iterations, not 5 rows
    assert got["nan"]["approx_kl"] is None and got["nan"]["approx_kl_median"] == pytest.approx(0.02)
    warned = {t.split(" seed ")[0]: t for t in block["warnings"]}
    assert set(warned) == {"collapsed", "nan", "no_arm"}  # not at the threshold itself, nor a mid-run spike
    text = warned["collapsed"]
    assert text.startswith("collapsed seed 1:") and "approx_kl 24.8" in text and "evaluated reward -39.60" in text
    assert "-22.50 over its last 2 iterations" in text
    assert "evaluated reward" not in warned["no_arm"] and "approx_kl 5 at" in warned["no_arm"]
    assert final_update_block(csv_path, arms, kl_warn=None)["warnings"] == []
    assert set(t.split(" seed ")[0] for t in final_update_block(csv_path, arms, kl_warn=30.0)["warnings"]) == {"nan"}
    json.dumps(block, allow_nan=False)  # JSON-safe: no NaN written
    results = {"arms": {"collapsed": {"reward_mean": -39.6, "reward_std": 0.0, "mi_mean": 0.6, "mi_std": 0.0,
                                      "source": "sampled", "seeds": [1],
                                      "sampled": {"reward_mean": -39.6, "mi_mean": 0.6, "estimator": "e"}}},
               "final_update": block}
    assert f"WARNING: {text}" in results_table(results).splitlines()
    tabular = MetricsCSV(tmp_path / "tabular.csv", horizon=2)
    tabular.write([{"arm": "a", "seed": 0, "iteration": 0, "return": 1.0}])
    tabular.close()
    assert final_update_block(tmp_path / "tabular.csv", arms, kl_warn=1.0) is None
    # attach_final_update (run, sweep, evaluate): sets the block and returns its warnings; where none can
    # be made, drops a stale one (mipriv evaluate on a run whose metrics.csv lost its approx_kl)
    fresh, expected = {"arms": arms}, final_update_block(csv_path, arms, kl_warn=1.0)
    assert attach_final_update(fresh, csv_path, 1.0) == expected["warnings"] and fresh["final_update"] == expected
    assert attach_final_update(fresh, tmp_path / "tabular.csv", 1.0) == [] and "final_update" not in fresh


def test_constraint_tail_warns_where_the_pid_had_not_reached_the_budget_when_training_stopped(tmp_path):
    """final_update's "constraint_tail" (mipriv.runner.constraint_tail): over the last quarter of a constrained
    member's iterations, the mean of the MI term's reading (mi_batch), its standard error from 5 batch means,
    and lambda at the tail's ends; a warning only where the reading is over 2 x eps, over it by more than two
    standard errors, and lambda still rose (the PID had not converged; the ant at eps 0.001, session 54).
    Iterations before the tail, unconstrained arms and rows without mi_batch do not count."""
    from mipriv.loggers import MetricsCSV
    from mipriv.runner import constraint_tail, final_update_block

    tail = [0.01, 0.01, 0.02, 0.02, 0.01, 0.01, 0.02, 0.02, 0.01, 0.01]  # each logged twice: 5 blocks of 4, means
    # 0.01, 0.02, 0.01, 0.02, 0.01
    series = {"unmet": (tail, 2.0, 3.0), "lam_flat": (tail, 3.0, 3.0), "near_budget": ([0.0015] * 10, 2.0, 3.0),
              "noisy": ([0.2, 0.2, -0.2, -0.2, 0.2, 0.2, -0.2, -0.2, 0.05, 0.05], 2.0, 3.0),
              "unconstrained": (tail, 2.0, 3.0)}
    csv_path = tmp_path / "metrics.csv"
    log = MetricsCSV(csv_path, horizon=2)
    for label, (mi, lam_start, lam_end) in series.items():
        # 60 rows before the tail of 20 (a quarter of 80): a large reading that must not count, and 10 rows
        # without the reading, which are not iterations that logged one
        rows = [{"arm": label, "seed": 0, "iteration": i, "approx_kl": 0.01, "return": 1.0, "mi_batch": 0.5,
                 "lam": 0.0} for i in range(60)]
        rows += [{"arm": label, "seed": 0, "iteration": 60 + i, "approx_kl": 0.01, "return": 1.0} for i in range(10)]
        rows += [{"arm": label, "seed": 0, "iteration": 70 + j, "approx_kl": 0.01, "return": 1.0, "mi_batch": x,
                  "lam": lam_start + (lam_end - lam_start) * j / 19} for j, x in enumerate(np.repeat(mi, 2))]
        log.write(rows)
    log.close()
    arms = {label: {"eps": [0.001, 0.001]} for label in series}
    arms["unconstrained"] = {"eps": None}
    block = final_update_block(csv_path, arms, kl_warn=1.0)
    got = {m["arm"]: m.get("constraint_tail") for m in block["members"]}
    t = got["unmet"]
    assert t["iterations"] == 20 and t["mi_mean"] == pytest.approx(0.014) and t["eps"] == pytest.approx(0.001)
    assert t["mi_se"] == pytest.approx(np.sqrt(3e-5 / 5)) and (t["lam_start"], t["lam_end"]) == (2.0, 3.0)
    assert t["unmet"] and not got["lam_flat"]["unmet"] and not got["near_budget"]["unmet"] and not got["noisy"]["unmet"]
    assert got["unconstrained"] is None
    warned = [w for w in block["warnings"] if "budget" in w]
    assert len(warned) == 1 and warned[0].startswith("unmet seed 0: the MI term's own reading averaged 0.0140")
    assert "14.0x the budget eps=0.001" in warned[0] and "(2 -> 3)" in warned[0]
    json.dumps(block, allow_nan=False)
    # too short a run, or rows without the reading: no tail
    assert constraint_tail([{"mi_batch": 0.1, "lam": 1.0}] * 9, 0.001) is None
    assert constraint_tail([{"lam": 1.0}] * 40, 0.001) is None


def test_final_update_warns_where_a_constrained_policy_grew_noisier_over_training(tmp_path):
    """final_update's "entropy" (mipriv.runner.entropy_rise): the policy entropy's means over the first and last
    tenth of a constrained member's logged iterations (at least 5 each), and a warning where it rose by more
    than ENTROPY_RISE_NATS (the ant meeting its budget with noisier actions, session 56). Not for an
    unconstrained arm, a steady or falling entropy, or too short a run."""
    from mipriv.loggers import MetricsCSV
    from mipriv.runner import ENTROPY_RISE_NATS, entropy_rise, final_update_block

    series = {"noisier": np.linspace(-6.0, -3.0, 100), "steady": np.full(100, -6.0), "cold": np.linspace(7.0, -4.0, 100),
              "unconstrained": np.linspace(-6.0, -3.0, 100), "short": np.linspace(-6.0, -3.0, 9)}
    log = MetricsCSV(tmp_path / "metrics.csv", horizon=2)
    for label, ent in series.items():
        log.write([{"arm": label, "seed": 0, "iteration": i, "approx_kl": 0.01, "return": 1.0, "entropy": float(e)}
                   for i, e in enumerate(ent)])
    log.close()
    arms = {label: {"eps": [0.001, 0.001]} for label in series}
    arms["unconstrained"] = {"eps": None}
    block = final_update_block(tmp_path / "metrics.csv", arms, kl_warn=1.0)
    got = {m["arm"]: m.get("entropy") for m in block["members"]}
    assert got["noisier"]["iterations"] == 10 and got["noisier"]["first"] == pytest.approx(np.mean(series["noisier"][:10]))
    rise = got["noisier"]["last"] - got["noisier"]["first"]
    assert rise == pytest.approx(2.7273, abs=1e-3) and rise > ENTROPY_RISE_NATS
    assert got["steady"] == {"first": -6.0, "last": -6.0, "iterations": 10} and got["cold"]["last"] < got["cold"]["first"]
    assert got["unconstrained"] is None and got["short"] is None
    warned = [w for w in block["warnings"] if "entropy" in w]
    assert len(warned) == 1 and warned[0].startswith("noisier seed 0: the policy's entropy rose from -5.86 to -3.14 nats")
    assert "first and last 10 iterations" in warned[0] and "noisier actions" in warned[0]
    assert entropy_rise([{"entropy": 1.0}] * 9) is None and entropy_rise([{"return": 1.0}] * 40) is None


def test_final_update_averages_the_mi_gradients_half_batch_cosine_over_the_last_tenth(tmp_path):
    """final_update's "mi_grad_cos" (mipriv.runner.grad_cos_tail, mi.grad_halves): the mean of the logged
    cosines over the last tenth of a member's iterations (at least 5); absent where none was logged."""
    from mipriv.loggers import MetricsCSV
    from mipriv.runner import final_update_block, grad_cos_tail

    cos = np.linspace(0.9, 0.0, 100)
    log = MetricsCSV(tmp_path / "metrics.csv", horizon=2)
    log.write([{"arm": "a", "seed": 0, "iteration": i, "approx_kl": 0.01, "return": 1.0, "mi_grad_cos": float(c)}
               for i, c in enumerate(cos)])
    log.close()
    block = final_update_block(tmp_path / "metrics.csv", {"a": {"eps": None}}, kl_warn=1.0)
    got = block["members"][0]["mi_grad_cos"]
    assert got["iterations"] == 10 and got["mean"] == pytest.approx(float(np.mean(cos[-10:])))
    assert grad_cos_tail([{"mi_grad_cos": 0.5}] * 7) == {"mean": 0.5, "iterations": 5}
    assert grad_cos_tail([{"mi_grad_cos": 0.5}] * 4) is None and grad_cos_tail([{"return": 1.0}] * 40) is None
    dropped = [{"mi_grad_cos": 0.5, "mi_dropped": 0.0}] * 6 + [{"mi_grad_cos": 0.0, "mi_dropped": 1.0}] * 3
    assert grad_cos_tail(dropped) == {"mean": 0.5, "iterations": 5}  # a dropped unroll's 0 is not a reading
    from mipriv.runner import grad_cos_line  # the results table's line

    line = grad_cos_line({"final_update": block})
    assert line.startswith("MI-GRADIENT COSINE (mi.grad_halves") and "last 10 iterations" in line
    assert line.endswith(f"a seed 0 {np.mean(cos[-10:]):.3f}")
    assert grad_cos_line({"final_update": {"members": [{"arm": "a", "seed": 0}]}}) is None and grad_cos_line({}) is None


def test_mi_caveats_flag_an_unmeasured_zero_and_too_few_evaluation_episodes_in_results_and_table():
    """runner.mi_caveats (results.json "mi_caveats", the table's WARNING lines): a seed whose fresh
    predictor kept its initial parameters (best step 0) reads MI exactly 0 because nothing was
    measured, and says so by arm and seed; fewer evaluation episodes than mi.eval_min_episodes warn
    once; a measured arm on enough episodes, mi.eval_min_episodes=0 or a u-blind arm does not; a stale
    block goes."""
    from mipriv.runner import MemberSpec, attach_mi_caveats, results_table, summarize_arm

    def spec(label, seed, best_step, episodes):
        s = MemberSpec(label=label, seed=seed, lam=0.0, eps=None, out=None)
        s.result = {"lam_final": 0.0, "evaluation": {
            "return_mean": np.float32(-24.0), "return_std": np.float32(3.0), "eval_episodes": np.int32(episodes),
            "mi_per_t": np.zeros(4, np.float32) if best_step == 0 else np.full(4, 0.4, np.float32),
            "predictor_best_step": np.int32(best_step)}}
        return s

    arms = {"eps=0.001": summarize_arm([spec("eps=0.001", 0, 0, 512), spec("eps=0.001", 1, 37, 512)]),
            "unconstrained": summarize_arm([spec("unconstrained", 0, 512, 512)])}
    assert arms["eps=0.001"]["mi_unmeasured_seeds"] == [0] and arms["unconstrained"]["mi_unmeasured_seeds"] == []
    assert arms["eps=0.001"]["per_seed"][1]["mi_predictor_best_step"] == 37 and arms["eps=0.001"]["eval_episodes"] == 512
    results = {"arms": arms}
    caveats = attach_mi_caveats(results, 2048)
    assert results["mi_caveats"] == caveats and len(caveats) == 2
    assert caveats[0].startswith("eps=0.001 seed 0: MI NOT MEASURED")
    assert "512 evaluation episodes" in caveats[1] and "mi.eval_min_episodes=2048" in caveats[1]
    table = results_table(results).splitlines()
    assert all(f"WARNING: {c}" in table for c in caveats)
    assert attach_mi_caveats(results, 0) == caveats[:1]  # 0: no episode-count warning
    # a sweep's summary.md marks the budget whose MI was not measured
    from mipriv.sweep import _member_row, summary_table
    rows = [_member_row(arms[label], eps, 0, label) for label, eps in (("eps=0.001", 0.001), ("unconstrained", float("inf")))]
    marked = [line for line in summary_table(rows, "pusher", {"compile_s": 0, "train_s": 0, "eval_s": 0}).splitlines()
              if "not measured" in line]
    assert len(marked) == 1 and marked[0].startswith("| 0.001 |") and "(not measured: 1 seed(s))" in marked[0]
    older = {k: v for k, v in arms["eps=0.001"].items() if k != "mi_unmeasured_seeds"}  # a member before the flag
    assert _member_row(older, 0.001, 0, "old")["mi_measured"] is None
    assert "not measured" not in summary_table([_member_row(older, 0.001, 0, "old")], "pusher",
                                               {"compile_s": 0, "train_s": 0, "eval_s": 0})
    for arm in arms.values():  # u-blind policies (env.observe_u=false): MI 0 by construction
        arm["observes_u"] = False
    assert attach_mi_caveats(results, 2048) == [] and "mi_caveats" not in results
    measured = {"arms": {"unconstrained": summarize_arm([spec("unconstrained", 0, 512, 2048)]),
                         "tabular": {"reward_mean": 1.0}}, "mi_caveats": ["stale"]}
    assert attach_mi_caveats(measured, 2048) == [] and "mi_caveats" not in measured
    json.dumps(results, allow_nan=False)


@pytest.mark.slow  # out of the default suite for its time (session 44): ppo.lr_final (opt-in) is checked in -m slow only
def test_lr_final_anneals_adamws_step_linearly_over_the_runs_gradient_steps():
    """ppo.lr_final: AdamW's step on a constant gradient (Adam's normalised update = the step size)
    falls linearly from train.lr at the first of epochs x steps-per-iteration gradient steps to lr_final
    at the last and stays there; null keeps train.lr; the count lives in the optimizer state that
    training carries (and checkpoints), so an iteration advances it by its gradient steps."""
    import optax

    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    lr, lr_final = 3e-3, 3e-4
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.lr_final": lr_final}))
    total = algo.epochs * algo.steps_per_iteration
    assert total == 12
    x = {"w": jnp.zeros(())}
    opt = algo.tx.init(x)
    sizes = []
    for _ in range(total + 3):
        upd, opt = algo.tx.update({"w": jnp.ones(())}, opt, x)
        sizes.append(-float(upd["w"]))
    np.testing.assert_allclose(sizes, list(np.linspace(lr, lr_final, total)) + [lr_final] * 3, rtol=1e-4)
    const = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config())
    upd, _ = const.tx.update({"w": jnp.ones(())}, const.tx.init(x), x)
    np.testing.assert_allclose(-float(upd["w"]), lr, rtol=1e-4)

    member = toy_member(lam0=1.0, eps=0.01, dual_lr=0.1)
    state = jax.jit(algo.update)(jax.jit(algo.init)(member), member)[0]
    counts = [s.count for s in jax.tree.leaves(state.opt_state, is_leaf=lambda s: isinstance(s, optax.ScaleByScheduleState))
              if isinstance(s, optax.ScaleByScheduleState)]
    assert [int(c) for c in counts] == [algo.steps_per_iteration]
    with pytest.raises(UserError, match="ppo.lr_final must be >= 0"):
        validate_robotics(toy_config(**{"ppo.lr_final": -1e-4}))


def test_restore_members_gives_back_the_checkpointed_training_state_without_an_env_reset(tmp_path):
    """mipriv.runner.restore_members (the offline tools' restore): the state the runner checkpointed,
    leaf for leaf, onto a template traced from algo.init; with keep_env=false the env states are not
    read (zeros), and a checkpoint written without them refuses keep_env=true in one line."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.checkpoint import save_checkpoint
    from mipriv.errors import UserError
    from mipriv.runner import checkpointed_part, restore_members

    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config())
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(lam0=1.0, eps=0.01, dual_lr=0.1))
    state = jax.jit(jax.vmap(algo.update))(jax.jit(jax.vmap(algo.init))(members), members)[0]
    for d in ("full", "no_env"):
        (tmp_path / d).mkdir()
    save_checkpoint(tmp_path / "full", state, 1)
    got, iteration = restore_members(tmp_path / "full", algo, members, True)
    assert iteration == 1
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    save_checkpoint(tmp_path / "no_env", checkpointed_part(state, ("env_state",)), 1)
    got, _ = restore_members(tmp_path / "no_env", algo, members, False)
    for a, b in zip(jax.tree.leaves(got.policy_params), jax.tree.leaves(state.policy_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert all(not np.any(np.asarray(x)) for x in jax.tree.leaves(got.env_state))
    with pytest.raises(UserError, match="checkpoint_env=false"):
        restore_members(tmp_path / "no_env", algo, members, True)


def test_with_the_mi_term_off_the_predictor_is_left_out_of_the_optimizer():
    """mi.enabled=false: AdamW holds moments for the policy and value only (the predictor took a
    weight-decay-only step on every gradient step before), the predictor stays at its init, and the
    policy and value train as they do with the predictor's zero gradient in the optimizer."""
    from mipriv.algorithms.mi_ppo import MIPPO

    class AllThreeOptimized(MIPPO):  # the previous behaviour: the untrained predictor in the optimizer
        def optimized(self, tree):
            return tree

    cfg = toy_config(**{"mi.enabled": False, "train.epochs": 2, "train.log_every": 2})
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member())
    runs = {}
    for name, cls in (("ours", MIPPO), ("all_three", AllThreeOptimized)):
        algo = cls(EpisodeEnv(ToyTurning(), 8), cfg)
        init = jax.jit(jax.vmap(algo.init))(members)
        runs[name] = (init, jax.jit(jax.vmap(algo.run_chunk))(init, members)[0])
    init, state = runs["ours"]
    n_opt = lambda s: sum(x.size for x in jax.tree.leaves(s.opt_state))
    n_params = lambda tree: sum(x.size for x in jax.tree.leaves(tree))
    assert n_opt(state) == n_opt(runs["all_three"][1]) - 2 * n_params(state.predictor_params)  # no mu, nu
    for a, b in zip(jax.tree.leaves(state.predictor_params), jax.tree.leaves(init.predictor_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    ref = runs["all_three"][1]
    assert not np.array_equal(*(np.asarray(jax.tree.leaves(s.policy_params["net"])[0]) for s in (init, state)))
    for a, b in zip(jax.tree.leaves((state.policy_params, state.critic_params)),
                    jax.tree.leaves((ref.policy_params, ref.critic_params))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_ant_heading_by_u_separates_axis_walkers_from_diagonal_walkers():
    """experiments.ant.arm_extras: median heading of the torso's displacement per u, and the gap."""
    from types import SimpleNamespace

    import numpy as np

    from mipriv.experiments import ant

    T = 5
    u = np.repeat([[0], [1]], 4, axis=0).repeat(T, axis=1)  # 4 episodes of each u
    line = np.linspace(0.0, 1.0, T)[:, None]

    def spec(label, direction):
        x = np.stack([line * np.asarray(direction(ui)) for ui in u[:, 0]])  # [8, T, 2]
        return SimpleNamespace(label=label, result={"evaluation": {"trajectories": {"x": x, "u": u}}})

    axis = spec("free", lambda ui: (0.0, 1.0) if ui == 0 else (1.0, 0.0))
    diagonal = spec("tight", lambda ui: (1.0, 1.0))
    extras, _ = ant.arm_extras(None, None, None, [axis, diagonal])
    assert extras["free"]["torso_by_u"]["u=0"]["heading_deg"] == pytest.approx(90.0)
    assert extras["free"]["torso_by_u"]["u=1"]["displacement_xy"] == pytest.approx([1.0, 0.0])
    assert extras["free"]["heading_gap_deg"] == pytest.approx(90.0)
    assert extras["tight"]["heading_gap_deg"] == pytest.approx(0.0)


def test_pusher_ball_motion_separates_one_ball_pushers_from_both_ball_pushers():
    """experiments.pusher.arm_extras: each ball's path, moved share and goal distance, by the active u."""
    from types import SimpleNamespace

    import numpy as np

    from mipriv.envs.robotics import MultiPusher
    from mipriv.experiments import pusher

    T, goal = 5, np.asarray(MultiPusher.GOAL_XY)
    u = np.repeat([[0], [1]], 3, axis=0).repeat(T, axis=1)  # 3 episodes of each u
    start = np.array([[0.2, -0.2], [0.5, -0.3]])  # ball 0, ball 1
    walk = np.linspace(0.0, 1.0, T)[:, None, None]  # [T, 1, 1]: fraction of the way to the goal

    def spec(label, both):
        x = []
        for ui in u[:, 0]:
            pushed = np.array([both or ui == 0, both or ui == 1], float)[:, None]  # [ball, 1]
            balls = start + walk * pushed * (goal - start)  # [T, ball, 2]
            tip = balls[:, ui] + 0.02
            x.append(np.concatenate([balls.reshape(T, 4), tip], axis=1))
        return SimpleNamespace(label=label, result={"evaluation": {"trajectories": {"x": np.stack(x), "u": u}}})

    extras, _ = pusher.arm_extras(None, None, None, [spec("free", False), spec("tight", True)])
    free, tight = extras["free"]["ball_motion"], extras["tight"]["ball_motion"]
    d0, d1 = np.linalg.norm(goal - start, axis=1)
    assert free["episodes"] == 6 and free["active_path_m"] == pytest.approx((d0 + d1) / 2)
    assert free["inactive_path_m"] == 0.0 and free["inactive_moved_1cm"] == 0.0 and free["inactive_to_active_path"] == 0.0
    assert free["active_goal_dist_end_m"] == pytest.approx(0.0, abs=1e-12)
    assert free["inactive_goal_dist_end_m"] == pytest.approx((d0 + d1) / 2)
    assert free["tip_closest_active_m"] == pytest.approx(0.02 * np.sqrt(2))
    assert tight["inactive_to_active_path"] == pytest.approx(1.0) and tight["inactive_moved_1cm"] == 1.0
    assert pusher.ball_motion(np.zeros((0, T, 6)), np.zeros((0,))) == {"episodes": 0}  # none logged


def test_pusher_goal_constant_is_the_models_goal():
    """MultiPusher.GOAL_XY (ball_motion, the qualitative figure) is where the MJCF model puts the goal."""
    import mujoco

    from mipriv.envs.robotics import ASSETS, MultiPusher

    model = mujoco.MjModel.from_xml_path(str(ASSETS / "multi_pusher.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    goal = data.xipos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "goal")]
    np.testing.assert_allclose(goal[:2], MultiPusher.GOAL_XY, atol=1e-6)


class ToyDegenerate(ToyTurning):
    """ToyTurning whose step has a NaN reverse pass (0 * d sqrt(z) at z = 0) but a finite forward one,
    as the MJX pusher's contacts produced at GPU batch sizes."""

    def step(self, s, a):
        z = jnp.abs(a[0]) - jnp.abs(a[0])  # == 0, so d sqrt(z) / dz = inf and 0 * inf = NaN
        return super().step(s, a + 0.0 * jnp.sqrt(z))


@pytest.fixture(scope="module")
def degenerate_run():
    """4 iterations of MI-PPO on ToyDegenerate, one per chunk, with the MI term NaN at iteration 2:
    (algo, cfg, members, initial state, final state, PID state after each iteration, metrics [M, 4]).
    Shared by the two tests below (one compile)."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**{"train.epochs": 4, "train.log_every": 1, "debug.nan_mi_at_iteration": 2})
    algo = MIPPO(EpisodeEnv(ToyDegenerate(), 8), cfg)
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(lam0=1.0), toy_member(eps=0.01, dual_lr=1.0))
    fresh = state = jax.jit(jax.vmap(algo.init))(members)
    chunk = jax.jit(jax.vmap(algo.run_chunk))
    pid, rows = [], []
    for _ in range(4):  # one iteration per chunk
        state, m, _ = chunk(state, members)
        pid.append(jax.device_get(state.lagrange))
        rows.append(jax.device_get(m))
    metrics = {k: np.concatenate([r[k] for r in rows], axis=1) for k in rows[0]}
    return algo, cfg, members, fresh, state, pid, metrics


def test_non_finite_simulator_gradients_are_confined_and_non_finite_unrolls_dropped(degenerate_run):
    """finite_cotangent zeroes the NaN cotangents a degenerate step returns (the unroll's d I / d phi stays
    finite, and non-zero through the actions); an unroll whose I is NaN (debug.nan_mi_at_iteration) is
    dropped: counted in mi_dropped, not applied, not fed to the PID, and training goes on finite."""
    from mipriv.estimators.reparameterized import finite_cotangent

    x = jnp.array([0.0, 4.0])
    assert not np.isfinite(np.asarray(jax.grad(lambda v: jnp.sum(jnp.sqrt(v)))(x))).all()
    np.testing.assert_allclose(np.asarray(jax.grad(lambda v: jnp.sum(jnp.sqrt(finite_cotangent(v))))(x)), [0.0, 0.25])

    _, cfg, _, _, state, pid, metrics = degenerate_run
    assert all(np.isfinite(np.asarray(v)).all() for v in jax.tree.leaves(state.policy_params))
    assert np.isfinite(np.asarray(state.lagrange.lam)).all()
    for a, b in zip(pid[1], pid[2]):  # iteration 2's unrolls were all dropped: the PID did not move
        np.testing.assert_array_equal(a, b)
    assert any((a != b).any() for a, b in zip(pid[2], pid[3]))  # (and it does move on a normal iteration)
    gn, dropped = np.asarray(metrics["mi_grad_norm"]), np.asarray(metrics["mi_dropped"])
    steps = cfg.ppo.update_epochs * cfg.ppo.num_minibatches
    assert (dropped[:, 2] == steps).all() and (dropped[:, [0, 1, 3]] == 0).all()
    assert (gn[:, [0, 1, 3]] > 0).all() and (gn[:, 2] == 0).all()
    assert (np.asarray(metrics["steps_skipped"]) == 0).all()


def test_progress_line_reports_the_non_finite_guards(capsys):
    """Dropped MI unrolls / skipped steps (active iterations only) are summed over the run and shown."""
    from mipriv.runner import MemberSpec, Progress

    specs = [MemberSpec("a", 0, [0.0], None, None), MemberSpec("b", 0, [0.0], None, None)]
    prog = Progress("ant", specs, epochs=4, enabled=True, every_s=0.0)
    z = np.zeros((2, 2))
    base = {"return": z, "mi_batch": z, "lam": z}
    prog(2, dict(base, active=np.ones((2, 2)), mi_dropped=z, steps_skipped=z))
    assert "non-finite" not in capsys.readouterr().err and prog.nonfinite_note() == ""
    prog(4, dict(base, active=np.array([[1, 0], [1, 1]]), mi_dropped=np.array([[1, 5], [0, 2]]),
                 steps_skipped=np.array([[0, 0], [3, 0]])))
    assert "non-finite: 3 MI unrolls dropped, 3 gradient steps skipped" in capsys.readouterr().err


def test_checkpoint_without_environment_states_restores_the_learned_state(tmp_path, degenerate_run):
    """checkpoint_env=false: the checkpoint leaves out MI-PPO's env_state (hundreds of MB of MJX
    states on a GPU sweep); resuming restores parameters, optimiser, predictor, PID, key and
    iteration exactly and restarts the environments from the run's initial states."""
    from mipriv.checkpoint import load_checkpoint, save_checkpoint
    from mipriv.errors import UserError
    from mipriv.runner import check_checkpoint_env, checkpointed_part, env_fields, restored_state

    algo, _, _, fresh, trained, _, _ = degenerate_run
    assert env_fields(algo, True) == () and env_fields(algo, False) == ("env_state",)
    skip = env_fields(algo, False)
    save_checkpoint(tmp_path, checkpointed_part(trained, skip), 4)
    with np.load(next((tmp_path / "checkpoint").glob("state-*.npz"))) as data:
        stored = len(data.files)
    assert stored == len(jax.tree.leaves(trained)) - len(jax.tree.leaves(trained.env_state))
    check_checkpoint_env(tmp_path, algo, skip)  # the same setting: fine
    with pytest.raises(UserError, match="written with checkpoint_env=false; resume with checkpoint_env=false"):
        check_checkpoint_env(tmp_path, algo, env_fields(algo, True))
    part, it, _ = load_checkpoint(tmp_path, checkpointed_part(fresh, skip))
    resumed = restored_state(fresh, part, skip)
    assert it == 4 and np.asarray(resumed.iteration).tolist() == [4, 4]
    for a, b in zip(jax.tree.leaves(resumed.replace(env_state=None)), jax.tree.leaves(trained.replace(env_state=None))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for a, b in zip(jax.tree.leaves(resumed.env_state), jax.tree.leaves(fresh.env_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_checkpoint_from_before_the_held_mi_fields_still_resumes(tmp_path, degenerate_run):
    """A checkpoint written before MI-PPO's state gained mi_held / mi_last / action_norm (its late_fields) resumes:
    those start from the fresh state, the rest is the checkpoint's; a checkpoint with them keeps them."""
    from mipriv.checkpoint import save_checkpoint
    from mipriv.runner import checkpointed_part, missing_late_fields, restore_checkpoint

    algo, _, _, fresh, trained, _, _ = degenerate_run
    trained = trained.replace(mi_last={"mi": trained.mi_last["mi"] + 1.0, "grad_norm": trained.mi_last["grad_norm"]})
    save_checkpoint(tmp_path, checkpointed_part(trained, ("env_state", "mi_held", "mi_last", "action_norm")), 4)
    assert missing_late_fields(tmp_path, algo) == ("mi_held", "mi_last", "action_norm")
    resumed, it = restore_checkpoint(tmp_path, fresh, algo, keep_env=False)
    assert it == 4
    np.testing.assert_array_equal(np.asarray(resumed.mi_last["mi"]), np.asarray(fresh.mi_last["mi"]))
    for a, b in zip(jax.tree.leaves(resumed.policy_params), jax.tree.leaves(trained.policy_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    save_checkpoint(tmp_path, checkpointed_part(trained, ("env_state",)), 5)
    assert missing_late_fields(tmp_path, algo) == ()
    resumed, _ = restore_checkpoint(tmp_path, fresh, algo, keep_env=False)
    np.testing.assert_array_equal(np.asarray(resumed.mi_last["mi"]), np.asarray(trained.mi_last["mi"]))


def test_evaluation_episodes_in_slices_match_one_program():
    """eval.chunk (the CPU work-around for the MJX pusher stall): episodes in slices of `chunk` envs under
    lax.map are the slices' own episodes, trimmed to n; chunk >= n is one program; evaluating members
    one after another (runner.evaluate_members) gives what vmapping them gives."""
    from mipriv.algorithms.mi_ppo import MIPPO, eval_chunk
    from mipriv.runner import evaluate_members

    from mipriv.envs import mjx_compat

    lapack = OmegaConf.create({"backend": "mjx", "inline_cholesky": False})
    assert eval_chunk(None) == 0 and eval_chunk(0) == 0 and eval_chunk(7, lapack) == 7
    assert eval_chunk(None, lapack) == 0  # the sliced LAPACK lowering is installed: one program
    if mjx_compat.lapack_can_deadlock():  # jaxlib 0.10 on CPU without the slicing: slices of 256
        mjx_compat._SLICING["installed"] = False
        try:
            assert eval_chunk(None, lapack) == 256
            assert eval_chunk(None, OmegaConf.create({"backend": "mjx", "inline_cholesky": None})) == 0
        finally:
            mjx_compat._SLICING["installed"] = True
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"eval.chunk": 4, "mi.eval_steps": 5}))
    assert algo.eval_chunk == 4
    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(), toy_member())
    members = members._replace(key=jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(2)]))
    params = jax.jit(jax.vmap(algo.init))(members).policy_params
    one = jax.tree.map(lambda x: x[0], params)
    key = jax.random.PRNGKey(3)
    episodes = jax.jit(algo.episodes, static_argnums=(2, 3))
    sliced = episodes(one, key, 10, None)  # 3 slices of 4, trimmed to 10
    whole = episodes(one, key, 10, 0)
    assert all(x.shape[0] == 10 for x in sliced) and [x.shape for x in sliced] == [x.shape for x in whole]
    parts = [episodes(one, k, 4, 0) for k in jax.random.split(key, 3)]
    for got, *want in zip(sliced, *parts):
        np.testing.assert_allclose(np.asarray(got), np.concatenate([np.asarray(w) for w in want])[:10], atol=1e-6)
    for a, b in zip(episodes(one, key, 10, 16), whole):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    # reset_kwargs reach each episode's reset, in slices too (the last slice wraps round to the first starts)
    starts = jnp.stack([jnp.arange(10.0), -jnp.arange(10.0)], 1)
    given = jax.jit(lambda p, k, s, c: algo.episodes(p, k, 10, c, {"start": s}), static_argnums=3)
    for chunk in (4, 0):
        a, _, _, _, pos, _ = given(one, key, starts, chunk)
        np.testing.assert_allclose(np.asarray(pos[:, 0]), np.asarray(starts + ToyTurning.dt * a[:, 0]), atol=1e-5)

    ev = lambda p, k: algo.episodes(p, k, 6)  # the members' sliced episodes (the predictor fit adds only compile time)
    keys = jnp.stack([jax.random.PRNGKey(4), jax.random.PRNGKey(5)])
    seq = jax.jit(evaluate_members(ev, True))(params, keys)
    vec = jax.jit(evaluate_members(ev, False))(params, keys)
    assert not np.allclose(np.asarray(seq[0][0]), np.asarray(seq[0][1]))  # two members, two policies
    for a, b in zip(jax.tree.leaves(seq), jax.tree.leaves(vec)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)


def test_init_from_a_u_blind_run_starts_acting_exactly_as_it_did_then_learns_to_use_u(tmp_path):
    """train.init_from (mipriv.runner.warm_start, MIPPO.warm_start): a sighted run started from a u-blind
    run's checkpoint has the blind policy's and value's outputs on every observation, whatever its u
    entry (the first layers' u weights zeroed, the normaliser's u statistics Bernoulli(1/2)'s: the blind
    run's variance there is ~0, which would otherwise turn u = 1 into an input of 10); the predictor,
    optimiser, PID and iteration are the fresh run's; training then moves the u weights off zero.
    Sources it cannot use are refused in one line."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.checkpoint import save_checkpoint
    from mipriv.errors import UserError
    from mipriv.runner import checkpointed_part, training_block, warm_start

    members = jax.tree.map(lambda *m: jnp.stack(m), toy_member(), toy_member(eps=0.01, dual_lr=0.1))
    cfg = toy_config(**{"mi.enabled": False})
    blind = MIPPO(EpisodeEnv(ToyTurning(observe_u=False), 8), cfg)
    trained = jax.jit(jax.vmap(blind.run_chunk))(jax.jit(jax.vmap(blind.init))(members), members)[0]
    assert float(trained.policy_params["norm"]["var"][0, -1]) < 1e-6  # the u entry was always 0
    src = tmp_path / "blind"
    src.mkdir()
    save_checkpoint(src, checkpointed_part(trained, ("env_state",)), 3, {"members": [
        {"label": "unconstrained", "seed": 0}, {"label": "other", "seed": 1}]})
    OmegaConf.save(OmegaConf.merge(cfg, {"env": {"observe_u": False}}), src / "config.yaml")

    sighted = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"train.init_from": str(src)}))
    fresh = jax.jit(jax.vmap(sighted.init))(members)
    state, info = warm_start(fresh, sighted.cfg, sighted)
    assert info == {"run": str(src), "member": "unconstrained seed 0", "iteration": 3, "observes_u": False,
                    "trained_iterations": 3}
    (src / "init_from.json").write_text(json.dumps({"iteration": 5, "trained_iterations": 9}))  # src's own start
    assert warm_start(fresh, sighted.cfg, sighted)[1]["trained_iterations"] == 12
    (src / "init_from.json").write_text(json.dumps({"iteration": 5}))  # (recorded before session 56)
    assert warm_start(fresh, sighted.cfg, sighted)[1]["trained_iterations"] == 8
    (src / "init_from.json").unlink()
    assert training_block({"iterations": 2, "epochs": 2, "time_limited": False, "init_from": info})["init_from"] == info
    assert "init_from" not in training_block({"iterations": 2, "epochs": 2, "time_limited": False, "init_from": None})
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 5))
    with_u = lambda u: obs.at[:, -1].set(u)
    take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    ref_p, ref_v = take(trained.policy_params, 0), take(trained.critic_params, 0)
    expect = blind.dist(ref_p["net"], ref_p["norm"], with_u(0.0))
    for i in range(2):  # every member starts from the source's first
        p, v = take(state.policy_params, i), take(state.critic_params, i)
        for u in (0.0, 1.0):
            for got, want in zip(sighted.dist(p["net"], p["norm"], with_u(u)), expect):
                np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(np.asarray(sighted.value(v, p["norm"], with_u(u))),
                                       np.asarray(blind.value(ref_v, ref_p["norm"], with_u(0.0))), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(p["norm"]["mean"][-1]), 0.5)
        np.testing.assert_allclose(np.asarray(p["norm"]["var"][-1]), 0.25)
        np.testing.assert_array_equal(np.asarray(p["norm"]["mean"][:-1]), np.asarray(ref_p["norm"]["mean"][:-1]))
    for a, b in zip(jax.tree.leaves(state.replace(policy_params=None, critic_params=None)),
                    jax.tree.leaves(fresh.replace(policy_params=None, critic_params=None)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # without the zeroing, u = 1 would reach the blind net as a clipped input of 10
    assert np.asarray(trained.policy_params["net"]["params"]["Dense_0"]["kernel"][0, -1]).any()
    after = jax.jit(jax.vmap(sighted.run_chunk))(state, members)[0]
    assert np.abs(np.asarray(after.policy_params["net"]["params"]["Dense_0"]["kernel"][:, -1])).min() > 0

    # a sighted source into a sighted run: copied unchanged
    OmegaConf.save(cfg, src / "config.yaml")
    same, info = warm_start(fresh, sighted.cfg, sighted)
    assert info["observes_u"] is True
    np.testing.assert_array_equal(np.asarray(same.policy_params["norm"]["var"][1]),
                                  np.asarray(trained.policy_params["norm"]["var"][0]))
    with pytest.raises(UserError, match="source run saw u and this one is u-blind"):
        warm_start(fresh, sighted.cfg, MIPPO(EpisodeEnv(ToyTurning(observe_u=False), 8), sighted.cfg))
    bigger = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"train.init_from": str(src), "ppo.hidden": [32]}))
    with pytest.raises(UserError, match=r"does not match this run's configuration at \.policy_params.*shape"):
        warm_start(jax.jit(jax.vmap(bigger.init))(members), bigger.cfg, bigger)
    for where, message in ((tmp_path / "nowhere", "not a run directory"), (tmp_path, "not a run directory")):
        with pytest.raises(UserError, match=message):
            warm_start(fresh, toy_config(**{"train.init_from": str(where)}), sighted)
    OmegaConf.save(OmegaConf.merge(cfg, {"name": "pusher"}), src / "config.yaml")
    with pytest.raises(UserError, match="is a 'pusher' run, not 'ant'"):
        warm_start(fresh, sighted.cfg, sighted)


def _summarized_run(label, seed, eps, fresh, training, reward, reward_std, lam_final, best_step) -> dict:
    """results.json's {"arms": ...} of one MI-PPO member evaluated on 4,096 episodes with these per-t
    readings (fresh predictor, training predictor), summarized as a run writes it (runner.summarize_arm)."""
    from mipriv.runner import MemberSpec, summarize_arm

    spec = MemberSpec(label=label, seed=seed, lam=0.0, eps=np.full(4, eps, np.float32), out=None)
    spec.result = {"lam_final": lam_final, "evaluation": {
        "return_mean": np.float32(reward), "return_std": np.float32(reward_std), "eval_episodes": np.int32(4096),
        "mi_per_t": np.asarray(fresh, np.float32), "predictor_best_step": np.int32(best_step),
        "mi_per_t_training_predictor": np.asarray(training, np.float32)}}
    return {"arms": {label: summarize_arm([spec])}}


def test_mi_caveats_say_when_the_full_trajectory_mi_is_over_budget_and_whether_the_training_reading_held_it():
    """A constrained MI-PPO arm whose full-trajectory MI exceeds its budget by more than
    MI_OVER_BUDGET_NATS gets a caveat, which tells the truncation gap (the training predictor reads
    the same episodes at budget: session 51's ant, 0.158 at eps 0.001) from a constraint not held
    (it reads above budget too); within the margin, unconstrained, without the training reading
    (other algorithms) or u-blind: none."""
    from mipriv.runner import MI_OVER_BUDGET_NATS, attach_mi_caveats, mi_caveats, results_table

    def arm(eps, mi, training, observes_u=True):
        out = {"eps": [eps] * 4, "mi_mean": mi, "observes_u": observes_u, "reward_mean": 1.0}
        return out if training is None else {**out, "mi_per_t_training_predictor": [training] * 4}

    gap = mi_caveats({"eps=0.001": arm(0.001, 0.158, 0.0)}, 0)
    assert len(gap) == 1 and gap[0].startswith("eps=0.001: full-trajectory MI 0.158 nats is above the budget eps=0.001")
    assert "reads these episodes at 0.000" in gap[0] and "not for the whole trajectory" in gap[0]
    leaked = mi_caveats({"eps=0.001": arm(0.001, 0.417, 0.097)}, 0)
    assert len(leaked) == 1 and "at 0.097, above it too: the constraint was not held" in leaked[0]
    quiet = {"within": arm(0.01, 0.01 + MI_OVER_BUDGET_NATS, 0.0), "unconstrained": arm(float("inf"), 0.69, 0.6),
             "no reading": arm(0.001, 0.3, None), "blind": arm(0.001, 0.3, 0.2, observes_u=False),
             "unreadable eps": {**arm(0.001, 0.3, 0.0), "eps": [None, "x"]}, "empty reading": arm(0.001, 0.3, 0.0) | {
                 "mi_per_t_training_predictor": []}}
    assert mi_caveats(quiet, 0) == []
    assert mi_caveats({"eps=0.001": arm(0.001, 0.158, 0.0)}, 0, budget_enforced=False) == []  # lagrange.dual_lr=0: no PID
    two = {**arm(0.001, 0.09, 0.0), "per_seed": [{"seed": 3, "mi_sampled_mean": 0.17, "mi_per_t_training_predictor": [0.0] * 4},
                                                  {"seed": 4, "mi_sampled_mean": 0.01, "mi_per_t_training_predictor": [0.0] * 4}]}
    named = mi_caveats({"eps=0.001": two}, 0)  # seed by seed: the mean over seeds does not hide one
    assert len(named) == 1 and named[0].startswith("eps=0.001 seed 3: full-trajectory MI 0.170 nats")
    # through a summarized arm, as a run writes it
    results = _summarized_run("eps=0.001", 0, 0.001, [0.158] * 4, [0.0] * 4, 146.6, 59.0, 1.9, 85)
    caveats = attach_mi_caveats(results, 0)
    assert caveats == [gap[0].replace("eps=0.001:", "eps=0.001 seed 0:", 1)]
    assert f"WARNING: {caveats[0]}" in results_table(results).splitlines() and results["mi_caveats"] == caveats


def test_mi_caveats_say_when_the_fresh_predictor_reads_less_than_the_training_one():
    """runner.under_read: with mi.term=likelihood both readings of the held-out episodes estimate lower
    bounds on the MI, so a training reading above the fresh one by more than MI_OVER_BUDGET_NATS gets a
    caveat, and the over-budget check uses the larger (the tighter bound, runner.tighter_mi_bound: the
    larger of the two means over t); seed by seed, only with training_bounds (mi_caveat_options: not for
    mi.term=posterior_kl, whose score is no bound), never for u-blind arms."""
    from mipriv.cli import compose_config
    from mipriv.runner import (MI_OVER_BUDGET_NATS, attach_mi_caveats, mi_caveat_options, mi_caveats, results_table,
                               tighter_mi_bound, under_read)

    fresh, training = [0.02, 0.04, 0.03, 0.03], [0.0, 0.10, 0.12, 0.14]  # means 0.03 / 0.09
    arm = {"eps": [0.1] * 4, "mi_mean": 0.03, "mi_per_t": fresh, "mi_per_t_training_predictor": training,
           "reward_mean": 1.0}
    assert under_read(arm) == [{"seed": None, "fresh": pytest.approx(0.03), "training": pytest.approx(0.09)}]
    assert tighter_mi_bound(arm) == pytest.approx(0.09)  # not the mean of the per-t larger (0.095)
    (text,) = mi_caveats({"eps=0.1": arm}, 0, training_bounds=True)
    assert text == ("eps=0.1: the fresh predictor under-reads the MI: the training predictor reads the same held-out "
                    "episodes at 0.090 nats against its 0.030; both estimate lower bounds on I(a_1:t;u_t), so take "
                    "the MI as about 0.090 or more")
    assert mi_caveats({"eps=0.1": arm}, 0) == []  # training_bounds off (mi.term=posterior_kl): no bound to compare
    assert mi_caveats({"eps=0.1": {**arm, "observes_u": False}}, 0, training_bounds=True) == []
    near = {**arm, "mi_per_t_training_predictor": [x + MI_OVER_BUDGET_NATS - 1e-3 for x in fresh]}
    assert under_read(near) == [] and under_read({**arm, "mi_per_t_training_predictor": [0.1]}) == []  # margin; t mismatch
    # over budget on the tighter bound only: eps 0.05 + margin 0.02 < 0.09, but > the fresh 0.03
    tight = {**arm, "eps": [0.05] * 4}
    over = [c for c in mi_caveats({"eps=0.05": tight}, 0, training_bounds=True) if "above the budget" in c]
    assert len(over) == 1 and over[0].startswith("eps=0.05: full-trajectory MI 0.090 nats is above the budget eps=0.05")
    assert "above it too: the constraint was not held" in over[0]
    assert not [c for c in mi_caveats({"eps=0.05": tight}, 0) if "above the budget" in c]
    two = {**arm, "per_seed": [{"seed": 1, "mi_sampled_per_t": fresh, "mi_per_t_training_predictor": fresh},
                               {"seed": 4, "mi_sampled_per_t": fresh, "mi_per_t_training_predictor": training}]}
    assert [r["seed"] for r in under_read(two)] == [4]  # the arm's mean would not name the seed
    assert tighter_mi_bound(two) == pytest.approx((0.03 + 0.09) / 2)
    results = _summarized_run("eps=0.1", 4, 0.1, fresh, training, 200.2, 50.0, 1.6, 60)  # as a run writes it
    (caveat,) = attach_mi_caveats(results, 0, True, True)
    assert caveat.startswith("eps=0.1 seed 4: the fresh predictor under-reads the MI") and "about 0.090 or more" in caveat
    assert f"WARNING: {caveat}" in results_table(results).splitlines()
    # the run's config decides: mi.term=likelihood (the default) reads a bound, posterior_kl does not
    assert mi_caveat_options(compose_config("ant", [])[0])[2] is True
    assert mi_caveat_options(compose_config("ant", ["mi.term=posterior_kl"])[0])[2] is False


def test_mi_standardize_has_the_training_predictor_read_actions_standardised_by_running_batch_statistics():
    """mi.standardize: each iteration first moves the running per-timestep action statistics by its batch
    (update_position_stats of the very transitions it collects); the predictor's likelihood reads the
    actions standardised by them (its loss equals the raw loss on standardised actions); eval_params saves
    the statistics with the predictor and the training reading applies them. Off (the default, Algorithm 3):
    the statistics stay at the identity and are not saved. A momentum outside [0, 1) is refused."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError
    from mipriv.estimators.predictor import init_position_stats, standardized_at, stats_standardizer, update_position_stats

    member = toy_member(lam0=1.0)
    sizes = {"ppo.num_minibatches": 1, "ppo.update_epochs": 1}
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**sizes, **{"mi.standardize": True}))
    state = jax.jit(algo.init)(member)
    new, _ = jax.jit(algo.update)(state, member)
    k_roll = jax.random.split(state.key, 5)[1]  # update's collection key
    _, tr = jax.jit(algo.collect)(state.policy_params, state.critic_params, state.env_state, k_roll)
    want = update_position_stats(init_position_stats(8, 2), tr.action, tr.t, 0.9)
    for f in ("mean", "var", "count"):
        np.testing.assert_allclose(np.asarray(new.action_norm[f]), np.asarray(want[f]), rtol=1e-5, atol=1e-7)
    assert float(np.abs(np.asarray(new.action_norm["var"]) - 1.0).max()) > 1e-3  # moved off the identity

    stdz = stats_standardizer(new.action_norm)
    key = jax.random.PRNGKey(3)
    loss = lambda psi, mb, s: float(jax.jit(lambda p, b, kk: algo.predictor_loss(p, b, kk, standardizer=s))(psi, mb, key))
    psi = with_random_predictor_head(new.predictor_params, jax.random.PRNGKey(4))
    pre = tr._replace(action=standardized_at(stdz, tr.action, tr.t))
    assert abs(loss(psi, tr, stdz) - loss(psi, tr, None)) > 1e-4  # standardising changes what it reads
    np.testing.assert_allclose(loss(psi, tr, stdz), loss(psi, pre, None), rtol=1e-5)

    saved = algo.eval_params(new.replace(predictor_params=psi))["predictor"]
    assert set(saved) == {"params", "action_norm"}
    a = jax.random.uniform(jax.random.PRNGKey(5), (16, 8, 2), minval=-1.0, maxval=1.0)
    u, alive = jnp.arange(16) % 2, jnp.ones((16, 8))
    read = np.asarray(algo.training_predictor_mi(saved, a, u, alive))
    off = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**sizes))
    pre_read = np.asarray(off.training_predictor_mi({"params": psi["params"]}, standardized_at(stdz, a, jnp.arange(8)), u, alive))
    np.testing.assert_allclose(read, pre_read, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="carry no 'action_norm'"):  # the statistics are not optional
        algo.training_predictor_mi({"params": psi["params"]}, a, u, alive)

    s_off = jax.jit(off.update)(jax.jit(off.init)(member), member)[0]
    np.testing.assert_array_equal(np.asarray(s_off.action_norm["var"]), 1.0)
    assert "action_norm" not in off.eval_params(s_off)["predictor"]
    with pytest.raises(UserError, match="mi.standardize_momentum must be in"):
        validate_robotics(toy_config(**{"mi.standardize_momentum": 1.0}))


def test_a_standardised_training_predictor_learns_u_from_tanh_saturated_actions():
    """The session 52 failure, on the training predictor: u shifts saturated tanh actions by 0.003 with
    noise 0.001 (I(a; u) near log 2). The same likelihood steps (Adam, 200 of 256 windows) teach the
    predictor reading raw actions little of it; reading them standardised per timestep by the batch's
    running statistics (mi.standardize), most of it, on fresh windows."""
    import optax

    from mipriv.algorithms.mi_ppo import MIPPO, Transition
    from mipriv.estimators.predictor import init_position_stats, stats_standardizer, update_position_stats

    L, N = 8, 512
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.unroll_length": L, "ppo.num_envs": N, "mi.k": 4,
                                                              "mi.windows": 256, "mi.d_model": 16, "mi.dropout": 0.0}))

    def batch(key):
        u = jax.random.bernoulli(key, 0.5, (N,)).astype(jnp.int32)
        a = 0.99 + 0.003 * u[None, :, None] + 0.001 * jax.random.normal(jax.random.fold_in(key, 1), (L, N, 2))
        z = jnp.zeros((L, N))
        return Transition(obs=jnp.zeros((L, N, 1)), raw=a, action=a, logp=z, value=z, reward=z, value_final=z,
                          terminal=z, truncated=z, done=z, u=jnp.broadcast_to(u, (L, N)),
                          t=jnp.broadcast_to(jnp.arange(L)[:, None], (L, N)))

    train, fresh = batch(jax.random.PRNGKey(0)), batch(jax.random.PRNGKey(1))
    stats = update_position_stats(init_position_stats(8, 2), train.action, train.t, 0.9)

    def reading(standardizer):
        psi0 = jax.jit(algo.init)(toy_member()).predictor_params
        tx = optax.adam(1e-3)

        def step(c, k):
            p, o = c
            g = jax.grad(lambda q: algo.predictor_loss(q, train, k, standardizer=standardizer))(p)
            up, o = tx.update(g, o, p)
            return (optax.apply_updates(p, up), o), None

        (psi, _), _ = jax.lax.scan(step, (psi0, tx.init(psi0)), jax.random.split(jax.random.PRNGKey(2), 200))
        nll = algo.predictor_loss(psi, fresh, jax.random.PRNGKey(3), windows=2048, standardizer=standardizer)
        return jnp.log(2.0) - nll

    raw, std = float(jax.jit(lambda: reading(None))()), float(jax.jit(lambda: reading(stats_standardizer(stats)))())
    assert std > 0.5 and std > raw + 0.2, (raw, std)


def test_mi_pre_tanh_reads_atanh_of_the_actions_so_the_mi_gradient_survives_tanh_saturation():
    """mi.pre_tanh: the training predictor reads atanh(a) (then standardised, mi.standardize, by statistics
    of atanh(a)). Through the policy's tanh that is the identity: the gradient of the predictor's output
    with respect to the pre-tanh action equals that of the predictor fed the pre-tanh action itself, at
    x = 4 where tanh's slope is 1.3e-3, and the raw reading's gradient there is under 1/100 of it. The training
    reading of evaluation episodes applies atanh too."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.estimators.predictor import standardized_at, stats_standardizer

    member = toy_member(lam0=1.0)
    sizes = {"ppo.num_minibatches": 1, "ppo.update_epochs": 1, "mi.standardize": True}
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**sizes, **{"mi.pre_tanh": True}))
    raw_algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.num_minibatches": 1, "ppo.update_epochs": 1}))
    state = jax.jit(algo.init)(member)
    new, _ = jax.jit(algo.update)(state, member)
    k_roll = jax.random.split(state.key, 5)[1]
    _, tr = jax.jit(algo.collect)(state.policy_params, state.critic_params, state.env_state, k_roll)
    np.testing.assert_allclose(np.asarray(new.action_norm["mean"][tr.t[0, 0]]),  # statistics of atanh(a) = pre-tanh
                               np.asarray(tr.raw[tr.t == tr.t[0, 0]].mean(0)), rtol=1e-3, atol=1e-4)
    stdz = stats_standardizer(new.action_norm)
    psi = with_random_predictor_head(new.predictor_params, jax.random.PRNGKey(4))
    t = jnp.arange(3)[None]
    x = jnp.full((1, 3, 2), 4.0)
    score = lambda apply_fn, inp: jnp.sum(apply_fn(psi, inp, t)[..., 0])
    g_pt = jax.grad(lambda z: score(algo.predictor_apply(stdz), jnp.tanh(z)))(x)
    g_id = jax.grad(lambda z: score(lambda p, a, tt: algo.predictor.apply(p, standardized_at(stdz, a, tt), tt), z))(x)
    g_raw = jax.grad(lambda z: score(raw_algo.predictor_apply(stdz), jnp.tanh(z)))(x)
    assert float(jnp.abs(g_id).max()) > 1e-3
    np.testing.assert_allclose(np.asarray(g_pt), np.asarray(g_id), rtol=2e-3, atol=1e-6)
    assert float(jnp.abs(g_raw).max()) < 1e-2 * float(jnp.abs(g_id).max())  # 1/190 here

    saved = algo.eval_params(new.replace(predictor_params=psi))["predictor"]
    a = jnp.tanh(jax.random.normal(jax.random.PRNGKey(5), (16, 8, 2)) * 2.0)
    u, alive = jnp.arange(16) % 2, jnp.ones((16, 8))
    read = np.asarray(algo.training_predictor_mi(saved, a, u, alive))
    pre = standardized_at(stdz, jnp.arctanh(a), jnp.arange(8))
    np.testing.assert_allclose(read, np.asarray(raw_algo.training_predictor_mi({"params": psi["params"]}, pre, u, alive)),
                               rtol=1e-4, atol=1e-5)


def test_mi_standardize_reaches_the_mi_terms_unrolls_and_the_prefix_predictors_likelihood():
    """+preset=robotics_prefix's path on the toy (mi.context=episode, mi.standardize, mi.pre_tanh): every MI
    unroll and every likelihood step of an iteration is given the running statistics' standardizer (not
    None), and two iterations train finitely with a predictor that has data."""
    from mipriv.algorithms.mi_ppo import MIPPO

    cfg = toy_config(**{"mi.context": "episode", "mi.standardize": True, "mi.pre_tanh": True, "ppo.num_envs": 16,
                        "train.epochs": 2, "train.log_every": 2})
    algo = MIPPO(EpisodeEnv(ToyTurning(), 8), cfg)
    given = {"mi": [], "psi": []}
    mi_loss, prefix_loss = algo.mi_loss, algo.prefix_predictor_loss

    def mi_spy(*args):
        given["mi"].append(args[5])
        return mi_loss(*args)

    def psi_spy(*args):
        given["psi"].append(args[5])
        return prefix_loss(*args)

    algo.mi_loss, algo.prefix_predictor_loss = mi_spy, psi_spy  # read at trace time
    member = toy_member(lam0=1.0)
    state, metrics, _ = jax.jit(algo.run_chunk)(jax.jit(algo.init)(member), member)
    assert given["mi"] and given["psi"]
    assert all(isinstance(s, tuple) and s[0].shape == (8, 2) for s in given["mi"] + given["psi"])
    m = jax.device_get(metrics)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in m.values())
    assert np.all(np.asarray(m["loss_predictor"])[1:] > 0.3) and float(state.action_norm["count"]) == 2.0


def test_mi_scale_grad_false_moves_the_policy_mean_alone():
    """mi.scale_grad=false: the MI term (mi_loss, k-step unrolls through the toy's dynamics) keeps its value,
    and its gradient is that of a policy whose scale comes from a frozen copy of the parameters: on every
    leaf the mean's share of Algorithm 3's gradient (true), which is the mean's share plus the scale's. The
    scale's output weights then get none, and the pathwise gradient through later states' scales is kept."""
    from mipriv.algorithms.mi_ppo import MIPPO

    algos = {flag: MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"mi.scale_grad": flag})) for flag in (True, False)}
    state = jax.jit(algos[True].init)(toy_member(lam0=1.0))
    net, norm = state.policy_params["net"], state.policy_params["norm"]
    psi = with_random_predictor_head(state.predictor_params, jax.random.PRNGKey(4))
    key = jax.random.PRNGKey(1)
    value_grad = {flag: jax.jit(jax.value_and_grad(lambda n, a=a: a.mi_loss(n, norm, psi, state.env_state, key)))(net)
                  for flag, a in algos.items()}

    split = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config())  # the reference: mean and scale from separate copies

    def split_loss(net_loc, net_scale):
        split.policy_action = lambda n, nm: lambda obs, zeta: jnp.tanh(
            split.dist(n, nm, obs)[0] + split.dist(net_scale, nm, obs)[1] * zeta)
        return split.mi_loss(net_loc, norm, psi, state.env_state, key)

    g_loc, g_scale = jax.jit(jax.grad(split_loss, argnums=(0, 1)))(net, net)
    (v_t, g_t), (v_f, g_f) = value_grad[True], value_grad[False]
    np.testing.assert_allclose(float(v_f), float(v_t), rtol=1e-6)
    close = functools.partial(np.testing.assert_allclose, rtol=1e-4, atol=1e-7)
    jax.tree.map(lambda f, loc: close(np.asarray(f), np.asarray(loc)), g_f, g_loc)
    jax.tree.map(lambda t, loc, sc: close(np.asarray(t), np.asarray(loc + sc)), g_t, g_loc, g_scale)
    last = max(g_t["params"], key=lambda name: int(name.split("_")[1]))  # the Dense of [loc, raw scale]
    kt, kf = (np.asarray(g["params"][last]["kernel"]) for g in (g_t, g_f))
    a = kt.shape[-1] // 2
    assert np.abs(kt[:, a:]).max() > 1e-3 * np.abs(kt[:, :a]).max() > 0 and np.all(kf[:, a:] == 0)
    assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g_scale)) > 1e-4  # the scale's share is not nothing


def test_mi_grad_halves_are_two_half_unrolls_and_their_cosine_tracks_the_gradients_noise():
    """mi.grad_halves: one unroll's I and d I / d phi are the means over two independent half-batch
    unrolls (r / 2 rollouts each, the key split in two), and the cosine between the halves' gradients is
    their signal against their sampling noise: on the toy, with a predictor that reads the actions, it
    rises from ~0.2 at r = 4 to ~0.75 at r = 64 (64 keys each; halves drawn with one key would read 1
    at every r). Off, the cosine is 0 and I and its gradient are mi_loss's."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.algorithms.score_pg import global_norm

    def setup(**over):
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"ppo.num_envs": 64, **over}))
        state = jax.jit(algo.init)(toy_member(lam0=1.0))
        psi = with_random_predictor_head(state.predictor_params, jax.random.PRNGKey(4))
        return algo, state.policy_params["net"], state.policy_params["norm"], psi, state.env_state

    algo, net, norm, psi, starts = setup(**{"mi.grad_halves": True, "mi.rollouts": 8})
    key = jax.random.PRNGKey(1)
    mi, g, cos = jax.jit(lambda k: algo.mi_value_and_grad(net, norm, psi, starts, k))(key)
    halves = [jax.jit(jax.value_and_grad(lambda n, kk=kk: algo.mi_loss(n, norm, psi, starts, kk, None, 4)))(net)
              for kk in jax.random.split(key)]
    (m1, g1), (m2, g2) = halves
    np.testing.assert_allclose(float(mi), 0.5 * (float(m1) + float(m2)), rtol=1e-5)
    jax.tree.map(lambda x, a, b: np.testing.assert_allclose(np.asarray(x), 0.5 * np.asarray(a + b), rtol=1e-4, atol=1e-8),
                 g, g1, g2)
    dot = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)))
    assert float(cos) == pytest.approx(dot / float(global_norm(g1) * global_norm(g2)), rel=1e-4)
    assert abs(float(m1) - float(m2)) > 0  # two draws, not one

    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    mean_cos = {}
    for r in (4, 64):
        algo, net, norm, psi, starts = setup(**{"mi.grad_halves": True, "mi.rollouts": r})
        cosines = jax.jit(jax.vmap(lambda k, a=algo, n=net, nm=norm, p=psi, st=starts: a.mi_value_and_grad(n, nm, p, st, k)[2]))(keys)
        assert np.all(np.abs(np.asarray(cosines)) <= 1 + 1e-5)
        mean_cos[r] = float(np.mean(np.asarray(cosines)))
    assert mean_cos[64] > mean_cos[4] + 0.3 and mean_cos[64] > 0.5, mean_cos

    plain, net, norm, psi, starts = setup()
    mi0, g0, cos0 = plain.mi_value_and_grad(net, norm, psi, starts, key)
    ref_mi, ref_g = jax.value_and_grad(lambda n: plain.mi_loss(n, norm, psi, starts, key))(net)
    assert float(cos0) == 0.0 and float(mi0) == pytest.approx(float(ref_mi), rel=1e-6)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6), g0, ref_g)


def test_mi_grad_halves_logs_mi_grad_cos_on_held_iterations_and_refuses_odd_rollouts():
    """A training chunk with mi.grad_halves (an unroll every 2nd iteration, held between: mi.every = 2 x the
    steps per iteration) logs mi_grad_cos, finite and in [-1, 1], repeated on the iterations between
    unrolls as mi_grad_norm is; without it the metric is absent; an odd mi.rollouts is refused in one line."""
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.config import validate_robotics
    from mipriv.errors import UserError

    over = {"mi.every": 8, "mi.hold": True, "train.epochs": 4, "train.log_every": 4}  # 4 gradient steps per iteration
    for halves in (True, False):
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**over, **{"mi.grad_halves": halves}))
        member = toy_member(lam0=1.0)
        state = jax.jit(algo.init)(member)
        if not halves:  # traced, not compiled: the metrics' names
            assert "mi_grad_cos" not in jax.eval_shape(algo.run_chunk, state, member)[1]
            continue
        _, metrics, _ = jax.jit(algo.run_chunk)(state, member)
        cos, gn = np.asarray(metrics["mi_grad_cos"]), np.asarray(metrics["mi_grad_norm"])
        assert cos.shape == (4,) and np.all(np.isfinite(cos)) and np.all(np.abs(cos) <= 1 + 1e-5)
        assert np.any(cos != 0)
        np.testing.assert_array_equal(cos[1::2], cos[0::2])  # held: the unroll's reading repeated
        np.testing.assert_array_equal(gn[1::2], gn[0::2])
    validate_robotics(toy_config(**{"mi.grad_halves": True}))
    with pytest.raises(UserError, match="mi.rollouts must be even, got 5"):
        validate_robotics(toy_config(**{"mi.grad_halves": True, "mi.rollouts": 5}))
    with pytest.raises(UserError, match="mi.rollouts must be even, got 5"):  # built directly, without the validation
        MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**{"mi.grad_halves": True, "mi.rollouts": 5}))
