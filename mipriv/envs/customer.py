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

    def initial_log_prob(self, s):
        """log p(x_1, u) (u uniform on {0, 1})."""
        return jax.scipy.stats.norm.logpdf(s["x"], self.separation * s["u"], self.init_std) + jnp.log(0.5)

    def trajectory_log_prob(self, log_pi_fn, x, a, u):
        """log p(tau_x, tau_a | u) of a public trajectory x [T], a [T] had the group been u:
        log p(x_1|u) + sum_t log q(a_t|x_t, u) + sum_{t<T} log p(x_{t+1}|x_t, a_t, u).
        ``log_pi_fn(obs [T, O], t [T]) -> float [T, A]``. Exact, so I(u; tau_a, tau_x) has an
        unbiased Monte-Carlo estimate with no learned predictor."""
        u = jnp.asarray(u, jnp.int32)
        states = {"x": x, "u": jnp.full(x.shape, u)}
        obs = jax.vmap(self.observe)(states)
        log_pi = log_pi_fn(obs, jnp.arange(x.shape[0]))
        lp_a = jnp.sum(jnp.take_along_axis(log_pi, a[:, None], -1))
        mean = x[:-1] + (2.0 * a[:-1] - 1.0) + self.alpha * u
        lp_x = jnp.sum(jax.scipy.stats.norm.logpdf(x[1:], mean, self.noise_std))
        return jax.scipy.stats.norm.logpdf(x[0], self.separation * u, self.init_std) + lp_a + lp_x

    def observe(self, s):
        return jnp.stack([s["x"], s["u"].astype(jnp.float32)])

    def sensitive(self, s):
        return s["u"]

    def public(self, s):
        return s["x"]


def initial_state_mi(separation: float, init_std: float, points: int = 20001) -> float:
    """I(x_1; u) in nats for u ~ Bernoulli(1/2), x_1 ~ N(separation * u, init_std^2), by quadrature.

    Every policy's I(u; tau_a, tau_x) is at least this (tau_x contains x_1): the floor of the
    model-free constraint on this env (paper appendix, u-shielded MDPs).
    """
    import numpy as np

    x = np.linspace(-8 * init_std, separation + 8 * init_std, points)
    p0 = np.exp(-0.5 * (x / init_std) ** 2)
    p1 = np.exp(-0.5 * ((x - separation) / init_std) ** 2)
    m = 0.5 * (p0 + p1)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = 0.5 * p0 * np.log(np.where(p0 > 0, p0 / m, 1.0)) + 0.5 * p1 * np.log(np.where(p1 > 0, p1 / m, 1.0))
    return float(np.trapezoid(f, x) / (init_std * np.sqrt(2 * np.pi)))


def u_blind_trajectory_mi(separation: float, init_std: float, alpha: float, noise_std: float, horizon: int) -> float:
    """I(u; tau_a, tau_x) of every policy that does not look at u (nats), tau_x = x_1..x_T.

    Given the actions, each increment x_{t+1} - x_t - (2a_t - 1) = alpha u + noise is an
    independent Gaussian look at u whatever the (u-blind) policy did, as is x_1; the log
    likelihood ratio is then Gaussian with d'^2 = (separation/init_std)^2 + (T-1)(alpha/noise_std)^2,
    so the value is the two-Gaussian MI at unit scale and separation d'. It is the least
    I(u; tau_a, tau_x) a policy can be expected to reach on this env (alpha = 0: = I(x_1; u)).
    """
    d = ((separation / init_std) ** 2 + (horizon - 1) * (alpha / noise_std) ** 2) ** 0.5
    return initial_state_mi(d, 1.0)


def make_customer(cfg) -> CustomerEnv:
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    if cfg.noise_std <= 0 or cfg.init_std <= 0:
        raise UserError("env.noise_std and env.init_std must be > 0")
    return CustomerEnv(horizon=int(cfg.horizon), separation=float(cfg.separation), init_std=float(cfg.init_std),
                       noise_std=float(cfg.noise_std), alpha=float(cfg.alpha))
