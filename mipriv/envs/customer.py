"""Customer service (paper appendix "Controlling Individual Timesteps' Mutual Information").

A client at position x (public) belongs to a group u ~ Bernoulli(1/2) (sensitive, fixed for
the episode) that sets where it starts: x_1 ~ N(separation * u, init_std^2). Each step the
agent moves its service towards or away from the client, a in {0, 1}:
    x_{t+1} = x_t + (2a - 1) + alpha * u + noise,  noise ~ N(0, noise_std^2),
and is rewarded r_t = -|x_{t+1}| (the distance after the move). alpha = 0 is the u-shielded
version (u acts only through x_1); the paper's variant uses alpha = 0.3.
The dynamics density is exact (Gaussian), so the model-based estimator applies.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from mipriv.errors import UserError


@dataclass(frozen=True, eq=False)
class CustomerEnv:
    horizon: int = 6
    separation: float = 2.0
    init_std: float = 0.5
    noise_std: float = 0.5
    alpha: float = 0.0
    num_actions: int = 2
    num_u: int = 2
    obs_size: int = 2

    def reset(self, key):
        k_u, k_x = jax.random.split(key)
        u = jax.random.bernoulli(k_u).astype(jnp.int32)
        x = self.separation * u + self.init_std * jax.random.normal(k_x)
        return {"x": x.astype(jnp.float32), "u": u}

    def _mean(self, s, a):
        return s["x"] + (2.0 * a - 1.0) + self.alpha * s["u"]

    def step(self, key, s, a):
        x = self._mean(s, a) + self.noise_std * jax.random.normal(key)
        return {"x": x, "u": s["u"]}, -jnp.abs(x)

    def transition_log_prob(self, s, a, s2):
        same_u = jnp.where(s2["u"] == s["u"], 0.0, -jnp.inf)
        return jax.scipy.stats.norm.logpdf(s2["x"], self._mean(s, a), self.noise_std) + same_u

    def observe(self, s):
        return jnp.stack([s["x"], s["u"].astype(jnp.float32)])

    def sensitive(self, s):
        return s["u"]

    def public(self, s):
        return s["x"]


def make_customer(cfg) -> CustomerEnv:
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    if cfg.noise_std <= 0 or cfg.init_std <= 0:
        raise UserError("env.noise_std and env.init_std must be > 0")
    return CustomerEnv(horizon=int(cfg.horizon), separation=float(cfg.separation), init_std=float(cfg.init_std),
                       noise_std=float(cfg.noise_std), alpha=float(cfg.alpha))
