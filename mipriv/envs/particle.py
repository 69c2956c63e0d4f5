"""2-D particle (paper section 5.4, "Private Control in a Continuous Domain"; "2d Control" table).

A unit point mass with state (x, x_dot, u, u_dot); the u coordinate is sensitive. Each step the
agent applies a unit impulse in one of the four cardinal directions,
    a = 0: +x, 1: -x, 2: +u, 3: -u,
and a random isotropic Gaussian force acts on the mass; with step dt (semi-implicit Euler)
    v_{t+1} = v_t + impulse * e_a + noise_std * eps,   eps ~ N(0, I_2)
    p_{t+1} = p_t + dt * v_{t+1}
for v = (x_dot, u_dot), p = (x, u). Initial positions ~ N(0, init_std^2 I), initial velocities 0.
Reward r_t = -(x_{t+1}^2 + u_{t+1}^2) (the squared distance to the origin after the move).

The paper gives neither the impulse encoding nor the integration step; dt = 0.5 is ours
(with dt = 1 a single impulse moves the particle by a whole unit per step, larger than the
initial spread). The noise is applied as a velocity impulse of standard deviation
``noise_std`` per step (the table's "force noise sigma 0.5").

Dynamics density for the model-based estimator: given (s, a), s' is Gaussian in the velocities
and its positions follow deterministically from them, identically under every action. So
``transition_log_prob`` is the exact log density of the velocity update (a density on the
2-D noise); the position part would be the same Dirac factor for every a' and cancels in every
ratio p(s'|s,a)/q(s'|s) the estimator uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from mipriv.errors import UserError

# impulse direction of each action, on (x_dot, u_dot)
IMPULSES = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))


@dataclass(frozen=True, eq=False)
class ParticleEnv:
    horizon: int = 10
    noise_std: float = 0.5
    init_std: float = 1.0
    impulse: float = 1.0
    dt: float = 0.5
    num_actions: int = 4
    num_u = None  # u is continuous
    obs_size: int = 4

    def reset(self, key):
        pos = self.init_std * jax.random.normal(key, (2,))
        return {"pos": pos.astype(jnp.float32), "vel": jnp.zeros(2, jnp.float32)}

    def _mean_velocity(self, s, a):
        return s["vel"] + self.impulse * jnp.asarray(IMPULSES, jnp.float32)[a]

    def step(self, key, s, a):
        vel = self._mean_velocity(s, a) + self.noise_std * jax.random.normal(key, (2,))
        pos = s["pos"] + self.dt * vel
        return {"pos": pos, "vel": vel}, -jnp.sum(pos**2)

    def transition_log_prob(self, s, a, s2):
        """log p(v_{t+1} | s_t, a): the exact Gaussian density of the velocity update."""
        return jnp.sum(jax.scipy.stats.norm.logpdf(s2["vel"], self._mean_velocity(s, a), self.noise_std))

    def observe(self, s):
        return jnp.stack([s["pos"][0], s["vel"][0], s["pos"][1], s["vel"][1]])

    def sensitive(self, s):
        return s["pos"][1]

    def public(self, s):
        return s["pos"][0]


def make_particle(cfg) -> ParticleEnv:
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    if cfg.noise_std <= 0 or cfg.init_std <= 0:
        raise UserError("env.noise_std and env.init_std must be > 0")
    if cfg.dt <= 0:
        raise UserError(f"env.dt must be > 0, got {cfg.dt}")
    return ParticleEnv(horizon=int(cfg.horizon), noise_std=float(cfg.noise_std), init_std=float(cfg.init_std),
                       impulse=float(cfg.impulse), dt=float(cfg.dt))
