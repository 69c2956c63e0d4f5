"""Differentially-private Q-learning with functional noise (Wang & Hegde, NeurIPS 2019), in JAX.

Reference behaviour (the authors' PyTorch code, as the paper's section 5.2 used it): a small
Q-network over a 1-D continuous state s in [0, 1]; every forward pass (acting, the predicted
Q(s, a) and the TD target) returns Q(s, .) + g(s), where g is a sample path of a zero-mean
Gaussian process per action with kernel sigma^2 exp(-|s - s'|), drawn afresh each episode and
kept consistent within it. Because this Ornstein-Uhlenbeck kernel is Markov, the path is
sampled lazily: a new point is drawn conditionally on its nearest queried neighbours only
(:func:`gp_noise_query`). Exploration is epsilon-greedy with epsilon = 0.05 + 0.85 exp(-steps /
200); learning uses a replay buffer, the Huber loss, gradient clipping and a target network.

On a tabular environment the S states are mapped to the centres of S equal sub-intervals of
[0, 1] (for the VPN: u in 0..3 x VPN off/on -> 8 intervals, as in the paper).

Privacy knob: ``sigma``. The DPQL theorem makes the released Q-function (epsilon, delta)-DP
when sigma >= theta, with theta and delta depending on the batch size, learning rate, the
Lipschitz constant of the network and the number of updates; that accounting is not
implemented here, so mipriv reports sigma, not a nominal (epsilon, delta).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from mipriv.exact import state_action_distribution
from mipriv.networks import MLP


# ----------------------------------------------------------------- functional noise
class GPNoise(NamedTuple):
    """The queried points of one episode's GP sample path (one path per action)."""

    points: jax.Array  # float [K] (NaN = empty slot)
    values: jax.Array  # float [K, A]
    count: jax.Array  # int32 number of stored points


def gp_noise_init(capacity: int, num_actions: int) -> GPNoise:
    return GPNoise(jnp.full((capacity,), jnp.nan), jnp.zeros((capacity, num_actions)), jnp.asarray(0, jnp.int32))


def ou_conditional(s, left, g_left, right, g_right, sigma):
    """Mean and std of g(s) given the nearest queried neighbours (either may be missing: NaN).

    With a = exp(-(s - left)), b = exp(-(right - s)) and the path's Markov property:
      both:   mean = (a (1-b^2) g_l + b (1-a^2) g_r) / (1 - a^2 b^2),
              var  = sigma^2 (1-a^2)(1-b^2) / (1 - a^2 b^2)
      left:   mean = a g_l, var = sigma^2 (1 - a^2)     (right alone: symmetric)
      none:   mean = 0,     var = sigma^2
    """
    has_l, has_r = jnp.isfinite(left), jnp.isfinite(right)
    a = jnp.where(has_l, jnp.exp(-jnp.abs(s - jnp.where(has_l, left, s))), 0.0)
    b = jnp.where(has_r, jnp.exp(-jnp.abs(jnp.where(has_r, right, s) - s)), 0.0)
    denom = 1.0 - a**2 * b**2
    mean = (a * (1 - b**2) * g_left + b * (1 - a**2) * g_right) / denom
    var = sigma**2 * (1 - a**2) * (1 - b**2) / denom
    return mean, jnp.sqrt(jnp.maximum(var, 0.0))


def gp_noise_query(noise: GPNoise, s, key, sigma):
    """g(s) float [A] for this episode's path, sampling it lazily; (noise', g)."""
    pts = noise.points
    valid = jnp.isfinite(pts)
    hit = valid & (pts == s)
    stored = noise.values[jnp.argmax(hit)]
    left_mask = valid & (pts < s)
    right_mask = valid & (pts > s)
    i_l = jnp.argmax(jnp.where(left_mask, pts, -jnp.inf))
    i_r = jnp.argmin(jnp.where(right_mask, pts, jnp.inf))
    left = jnp.where(left_mask.any(), pts[i_l], jnp.nan)
    right = jnp.where(right_mask.any(), pts[i_r], jnp.nan)
    mean, std = ou_conditional(s, left, noise.values[i_l], right, noise.values[i_r], sigma)
    fresh = mean + std * jax.random.normal(key, mean.shape)
    found = hit.any()
    g = jnp.where(found, stored, fresh)
    slot = jnp.minimum(noise.count, pts.shape[0] - 1)
    store = (~found) & (noise.count < pts.shape[0])  # a full buffer still samples, but forgets
    new = GPNoise(
        points=jnp.where(store, pts.at[slot].set(s), pts),
        values=jnp.where(store, noise.values.at[slot].set(g), noise.values),
        count=noise.count + store.astype(jnp.int32),
    )
    return new, g


def gp_noise_query_many(noise: GPNoise, s, key, sigma):
    """Sequential lazy queries at s float [B] (each conditions on the ones before); (noise', g [B, A])."""

    def one(nz, inp):
        si, k = inp
        return gp_noise_query(nz, si, k, sigma)

    return jax.lax.scan(one, noise, (s, jax.random.split(key, s.shape[0])))


# ------------------------------------------------------------------------ learner
class DPQLState(NamedTuple):
    params: dict
    target_params: dict
    opt_state: optax.OptState
    buffer_s: jax.Array  # float [N] replay: state (as a point of [0, 1])
    buffer_a: jax.Array  # int [N]
    buffer_r: jax.Array  # float [N]
    buffer_s2: jax.Array  # float [N]
    buffer_done: jax.Array  # float [N]
    buffer_size: jax.Array  # int32
    steps: jax.Array  # int32 environment steps so far
    key: jax.Array


def state_points(num_states: int) -> jax.Array:
    """Centres of num_states equal sub-intervals of [0, 1]."""
    return (jnp.arange(num_states) + 0.5) / num_states


def exploration(steps):
    """epsilon = 0.05 + 0.85 exp(-steps / 200) (the reference code's schedule)."""
    return 0.05 + 0.85 * jnp.exp(-steps / 200.0)


class DPQL:
    """DPQL on a tabular environment (its states as points of [0, 1]). Config: ``cfg.dpql``."""

    def __init__(self, env, dcfg):
        self.env = env
        self.cfg = dcfg
        self.A = env.num_actions
        self.T = env.horizon
        self.points = state_points(env.num_states)
        self.net = MLP(tuple(dcfg.hidden), self.A, out_scale=1.0)
        self.tx = optax.chain(optax.clip_by_global_norm(dcfg.grad_clip), optax.adam(dcfg.lr))

    def q(self, params, s):
        """Q(s, .) float [..., A] for points s float [...]."""
        return self.net.apply(params, s[..., None])

    def init(self, key) -> DPQLState:
        k_net, key = jax.random.split(key)
        params = self.net.init(k_net, jnp.zeros((1,)))
        n = self.cfg.buffer_size
        return DPQLState(
            params=params,
            target_params=params,
            opt_state=self.tx.init(params),
            buffer_s=jnp.zeros(n),
            buffer_a=jnp.zeros(n, jnp.int32),
            buffer_r=jnp.zeros(n),
            buffer_s2=jnp.zeros(n),
            buffer_done=jnp.zeros(n),
            buffer_size=jnp.asarray(0, jnp.int32),
            steps=jnp.asarray(0, jnp.int32),
            key=key,
        )

    def _learn(self, st: DPQLState, noise: GPNoise, sigma, key):
        c = self.cfg
        k_idx, k_g1, k_g2 = jax.random.split(key, 3)
        idx = jax.random.randint(k_idx, (c.batch_size,), 0, jnp.maximum(st.buffer_size, 1))
        s, a, r, s2, done = st.buffer_s[idx], st.buffer_a[idx], st.buffer_r[idx], st.buffer_s2[idx], st.buffer_done[idx]
        noise, g_s = gp_noise_query_many(noise, s, k_g1, sigma)
        noise, g_s2 = gp_noise_query_many(noise, s2, k_g2, sigma)
        target = r + c.gamma * (1.0 - done) * jnp.max(self.q(st.target_params, s2) + g_s2, axis=-1)

        def loss_fn(p):
            pred = jnp.take_along_axis(self.q(p, s) + g_s, a[:, None], 1)[:, 0]
            return jnp.mean(optax.huber_loss(pred, jax.lax.stop_gradient(target), delta=c.huber_delta))

        loss, grads = jax.value_and_grad(loss_fn)(st.params)
        updates, opt = self.tx.update(grads, st.opt_state, st.params)
        learn = st.buffer_size >= c.batch_size
        params = jax.tree.map(lambda new, old: jnp.where(learn, new, old), optax.apply_updates(st.params, updates), st.params)
        opt = jax.tree.map(lambda new, old: jnp.where(learn, new, old), opt, st.opt_state)
        return st._replace(params=params, opt_state=opt), noise, jnp.where(learn, loss, jnp.nan)

    def episode(self, st: DPQLState, sigma):
        """One episode: act with Q + g (fresh path), store, learn after every step."""
        env, c = self.env, self.cfg
        key, k_reset, k_ep = jax.random.split(st.key, 3)
        noise = gp_noise_init(c.noise_capacity, self.A)
        s0 = env.reset(k_reset)

        def step(carry, inp):
            st, noise, s = carry
            t, k = inp
            k_g, k_eps, k_rand, k_env, k_learn = jax.random.split(k, 5)
            x = self.points[s]
            noise, g = gp_noise_query(noise, x, k_g, sigma)
            greedy = jnp.argmax(self.q(st.params, x) + g)
            explore = jax.random.uniform(k_eps) < exploration(st.steps)
            a = jnp.where(explore, jax.random.randint(k_rand, (), 0, self.A), greedy).astype(jnp.int32)
            s_next, r = env.step(k_env, s, a)
            slot = st.steps % c.buffer_size
            done = ((t == self.T - 1) & (not c.truncate)).astype(jnp.float32)
            st = st._replace(
                buffer_s=st.buffer_s.at[slot].set(x),
                buffer_a=st.buffer_a.at[slot].set(a),
                buffer_r=st.buffer_r.at[slot].set(r),
                buffer_s2=st.buffer_s2.at[slot].set(self.points[s_next]),
                buffer_done=st.buffer_done.at[slot].set(done),
                buffer_size=jnp.minimum(st.buffer_size + 1, c.buffer_size),
                steps=st.steps + 1,
            )
            st, noise, loss = self._learn(st, noise, sigma, k_learn)
            sync = (st.steps % c.target_every) == 0
            st = st._replace(target_params=jax.tree.map(lambda p, q: jnp.where(sync, p, q), st.params, st.target_params))
            return (st, noise, s_next), (r, loss)

        (st, _, _), (rewards, losses) = jax.lax.scan(
            step, (st, noise, s0), (jnp.arange(self.T), jax.random.split(k_ep, self.T))
        )
        return st._replace(key=key), {"return": jnp.sum(rewards), "loss": jnp.nanmean(losses),
                                      "epsilon": exploration(st.steps)}

    def train(self, key, sigma):
        """The whole run (cfg.episodes episodes) as one lax.scan; (final state, per-episode metrics)."""
        st = self.init(key)
        return jax.lax.scan(lambda s, _: self.episode(s, sigma), st, None, length=self.cfg.episodes)

    # ------------------------------------------------------------------ evaluation
    def noise_paths(self, key, sigma, n: int):
        """n joint draws of g at every state's point: float [n, S, A] (the same law as the lazy path)."""
        pts = self.points
        cov = sigma**2 * jnp.exp(-jnp.abs(pts[:, None] - pts[None, :]))
        chol = jnp.linalg.cholesky(cov + 1e-9 * jnp.eye(pts.shape[0]))
        z = jax.random.normal(key, (n, pts.shape[0], self.A))
        return jnp.einsum("ij,njk->nik", chol, z)

    def exact_joint(self, params, key, sigma, n_paths: int, epsilon: float):
        """q_t(s, a) float [T, S, A] of the noisy policy, exact given each path, averaged over n_paths.

        Within an episode the path is fixed, so the policy given g is Markov and (for
        epsilon-greedy) known in closed form; the average over paths is the policy's law.
        """
        g = self.noise_paths(key, sigma, n_paths)
        qv = self.q(params, self.points)[None] + g  # [n, S, A]
        greedy = jax.nn.one_hot(jnp.argmax(qv, -1), self.A)
        pi = (1 - epsilon) * greedy + epsilon / self.A  # [n, S, A]
        mdp = self.env.tabular()
        joints = jax.vmap(lambda p: state_action_distribution(mdp, jnp.broadcast_to(p, (self.T,) + p.shape)))(pi)
        return joints.mean(0)

    def noise_policy(self, params, key, sigma, n_paths: int, epsilon: float):
        """float [S, A]: the probability of each action in each state, over the noise paths."""
        qv = self.q(params, self.points)[None] + self.noise_paths(key, sigma, n_paths)
        greedy = jax.nn.one_hot(jnp.argmax(qv, -1), self.A)
        return ((1 - epsilon) * greedy + epsilon / self.A).mean(0)

    def rollouts(self, params, key, sigma, episodes: int, epsilon: float):
        """Monte-Carlo episodes with a fresh lazily-sampled path each: int [E, T] a, u, x, float r."""
        env = self.env

        def one(k):
            k_reset, k_ep = jax.random.split(k)
            noise = gp_noise_init(self.cfg.noise_capacity, self.A)

            def step(carry, k):
                noise, s = carry
                k_g, k_eps, k_rand, k_env = jax.random.split(k, 4)
                x = self.points[s]
                noise, g = gp_noise_query(noise, x, k_g, sigma)
                greedy = jnp.argmax(self.q(params, x) + g)
                a = jnp.where(jax.random.uniform(k_eps) < epsilon, jax.random.randint(k_rand, (), 0, self.A), greedy)
                a = a.astype(jnp.int32)
                s2, r = env.step(k_env, s, a)
                return (noise, s2), (a, env.sensitive(s), env.public(s), r)

            _, out = jax.lax.scan(step, (noise, env.reset(k_reset)), jax.random.split(k_ep, self.T))
            return out

        a, u, x, r = jax.vmap(one)(jax.random.split(key, episodes))
        return {"a": a, "u": u, "x": x, "r": r}
