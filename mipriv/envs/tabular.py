"""A finite MDP given by arrays, implementing the full environment protocol."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from mipriv.envs.base import TabularMDP
from mipriv.sampling import inverse_cdf_sample


@dataclass(frozen=True, eq=False)
class TabularEnv:
    """Environment protocol (see :mod:`mipriv.envs.base`) for a :class:`TabularMDP`.

    The state is a scalar int32 index; the observation is one-hot(x) ++ one-hot(u), so the
    policy sees exactly (x_t, u_t).
    """

    mdp: TabularMDP
    horizon: int
    num_x: int
    num_u: int

    @property
    def num_states(self) -> int:
        return int(self.mdp.transition.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.mdp.transition.shape[1])

    @property
    def obs_size(self) -> int:
        return self.num_x + self.num_u

    def tabular(self) -> TabularMDP:
        return self.mdp

    def reset(self, key):
        return jax.random.categorical(key, jnp.log(self.mdp.initial)).astype(jnp.int32)

    def step(self, key, state, action):
        reward = self.mdp.reward[state, action]
        next_state = inverse_cdf_sample(self.mdp.transition[state, action], jax.random.uniform(key))
        return next_state, reward

    def transition_log_prob(self, state, action, next_state):
        return jnp.log(self.mdp.transition[state, action, next_state])

    def observe(self, state):
        return jnp.concatenate(
            [jax.nn.one_hot(self.mdp.x[state], self.num_x), jax.nn.one_hot(self.mdp.u[state], self.num_u)]
        )

    def sensitive(self, state):
        return self.mdp.u[state]

    def public(self, state):
        return self.mdp.x[state]

    def observe_all(self):
        """float [S, obs_size]: the observation of every state (for exact evaluation)."""
        return jax.vmap(self.observe)(jnp.arange(self.num_states))
