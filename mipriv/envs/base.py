"""The environment protocol every mipriv environment implements.

An environment is an episodic MDP of fixed horizon T whose state splits into a public
part x and a sensitive part u (paper section 2). All methods are pure JAX functions of
explicit arguments, so that rollouts can be jitted, scanned and vmapped.

Minimal interface (used by every estimator and training loop):

- ``horizon``: T; ``num_actions``: size of the discrete action set.
- ``obs_size``: length of the policy's input vector.
- ``reset(key) -> state``: draw (x_1, u_1) from p(x_1, u_1).
- ``step(key, state, action) -> (next_state, reward)``: reward r(x_t, u_t, a_t) and a draw
  of (x_{t+1}, u_{t+1}) ~ p(. | x_t, u_t, a_t).
- ``observe(state) -> obs``: the policy's input (a float vector of length ``obs_size``).
- ``sensitive(state) -> u`` and ``public(state) -> x``: the two parts of the state.
- ``num_u``: the number of values of u when it is discrete, else ``None``.

Optional, needed by the model-based estimator (paper eq. 4):

- ``transition_log_prob(state, action, next_state) -> log p(s' | s, a)``: the dynamics
  density (a log-probability for discrete states, a log-density for continuous ones).

Optional, for exact evaluation (:mod:`mipriv.exact`): a :class:`TabularMDP` gives the
whole model as arrays; ``mipriv.envs.tabular.TabularEnv`` implements everything above
from those arrays, so a finite MDP only has to build them.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Optional, Protocol, runtime_checkable

import jax

State = Any  # a pytree of arrays


@runtime_checkable
class Env(Protocol):
    horizon: int
    num_actions: int
    obs_size: int
    num_u: Optional[int]

    def reset(self, key: jax.Array) -> State: ...

    def step(self, key: jax.Array, state: State, action: jax.Array) -> tuple[State, jax.Array]: ...

    def observe(self, state: State) -> jax.Array: ...

    def sensitive(self, state: State) -> jax.Array: ...

    def public(self, state: State) -> jax.Array: ...


class TabularMDP(NamedTuple):
    """A finite MDP as arrays; states are indices 0..S-1.

    initial: float [S] p(s_1); transition: float [S, A, S] p(s'|s, a);
    reward: float [S, A] r(s, a); u: int [S] sensitive value of each state;
    x: int [S] public value of each state.
    """

    initial: jax.Array
    transition: jax.Array
    reward: jax.Array
    u: jax.Array
    x: jax.Array


def has_dynamics_model(env) -> bool:
    return callable(getattr(env, "transition_log_prob", None))


def is_tabular(env) -> bool:
    return callable(getattr(env, "tabular", None))
