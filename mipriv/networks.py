"""Policy and baseline networks (flax.linen MLPs)."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp


class MLP(nn.Module):
    """tanh MLP; the last layer is initialised small so a fresh policy is near uniform."""

    hidden: Sequence[int]
    out: int
    out_scale: float = 0.01

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.tanh(nn.Dense(width)(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.variance_scaling(self.out_scale, "fan_in", "uniform"))(x)


class Critic(nn.Module):
    """Learned baseline theta(x_t, u_t, t) (Algorithm 1); returns float [...]."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        return MLP(self.hidden, 1, out_scale=1.0)(x)[..., 0]


def time_features(t, horizon: int):
    """One-hot of the timestep t in 0..T-1."""
    return jnp.eye(horizon)[t]
