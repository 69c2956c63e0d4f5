"""MIRL: soft Q-learning with a learned action prior (Grau-Moya, Leibfried & Vrancx, ICLR 2019).

Tabular, on the full state s = (x, u):
  policy      pi(a|s) = rho(a) exp(beta Q(s,a)) / Z(s)
  target      r + gamma / beta * log sum_a' rho(a') exp(beta Q(s', a'))   (0 after the last step)
  Q update    Q(s,a) += alpha_n (target - Q(s,a)),  alpha_n = lr / n(s,a)^omega  (visit counts)
  prior       rho <- (1 - rho_lr) rho + rho_lr pi(.|s) at every visited s (a slow moving
              average of the policy's marginal, which makes sum_t E[KL(pi||rho)] -> I(s;a))
so the policy maximises E[r] - I(s;a)/beta. The paper (section 5.3) fixes beta = 0.1; the
original work increases beta linearly during training (``beta_schedule=linear`` from ``beta``
to ``beta_final``), which recovers the unregularised optimum. Because it penalises the MI
with the WHOLE state, it cannot use the VPN (whose purchase reveals x): it settles on one
mirror for every state (analytic reward 6.25, MI 0).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class MIRLState(NamedTuple):
    q: jax.Array  # float [S, A]
    counts: jax.Array  # float [S, A] visits
    log_rho: jax.Array  # float [A]
    episode: jax.Array  # int32
    key: jax.Array


class MIRL:
    """Tabular MIRL on a :class:`mipriv.envs.tabular.TabularEnv`. Config: ``cfg.mirl``."""

    def __init__(self, env, mcfg):
        self.env = env
        self.cfg = mcfg
        self.S, self.A, self.T = env.num_states, env.num_actions, env.horizon

    def beta(self, episode, beta0):
        c = self.cfg
        if c.beta_schedule == "constant":
            return jnp.asarray(beta0, jnp.float32)
        frac = jnp.clip(episode / max(c.episodes - 1, 1), 0.0, 1.0)
        return beta0 + frac * (c.beta_final - beta0)

    def policy(self, q, log_rho, beta):
        """log pi(.|s) float [..., A]."""
        return jax.nn.log_softmax(log_rho + beta * q, axis=-1)

    def init(self, key) -> MIRLState:
        return MIRLState(
            q=jnp.zeros((self.S, self.A)),
            counts=jnp.zeros((self.S, self.A)),
            log_rho=jnp.full((self.A,), -jnp.log(self.A)),
            episode=jnp.asarray(0, jnp.int32),
            key=key,
        )

    def episode(self, st: MIRLState, beta0):
        env, c = self.env, self.cfg
        key, k_reset, k_ep = jax.random.split(st.key, 3)
        beta = self.beta(st.episode, beta0)

        def step(carry, inp):
            q, counts, log_rho, s = carry
            t, k = inp
            k_a, k_env = jax.random.split(k)
            log_pi = self.policy(q[s], log_rho, beta)
            a = jax.random.categorical(k_a, log_pi).astype(jnp.int32)
            s2, r = env.step(k_env, s, a)
            last = t == self.T - 1
            soft_v = jax.nn.logsumexp(log_rho + beta * q[s2]) / beta
            target = r + jnp.where(last, 0.0, c.gamma * soft_v)
            counts = counts.at[s, a].add(1.0)
            alpha = c.lr / counts[s, a] ** c.lr_exponent
            q = q.at[s, a].add(alpha * (target - q[s, a]))
            rho = (1 - c.prior_lr) * jnp.exp(log_rho) + c.prior_lr * jnp.exp(log_pi)
            return (q, counts, jnp.log(rho), s2), r

        (q, counts, log_rho, _), rewards = jax.lax.scan(
            step, (st.q, st.counts, st.log_rho, env.reset(k_reset)), (jnp.arange(self.T), jax.random.split(k_ep, self.T))
        )
        new = MIRLState(q=q, counts=counts, log_rho=log_rho, episode=st.episode + 1, key=key)
        return new, {"return": jnp.sum(rewards), "beta": beta}

    def train(self, key, beta0):
        """cfg.episodes episodes as one lax.scan; (final state, per-episode metrics)."""
        return jax.lax.scan(lambda s, _: self.episode(s, beta0), self.init(key), None, length=self.cfg.episodes)

    def policy_table(self, st: MIRLState, beta0) -> jax.Array:
        """float [T, S, A]: the final (time-independent) policy at every timestep."""
        pi = jnp.exp(self.policy(st.q, st.log_rho, self.beta(self.cfg.episodes - 1, beta0)))
        return jnp.broadcast_to(pi, (self.T, self.S, self.A))
