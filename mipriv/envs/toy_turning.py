"""The toy turning task: the turning-ant (paper section 5.5) in miniature, for fast checks of the
reparameterized MI term and MI-PPO (it compiles in seconds where an MJX env takes minutes).

A point mass in the plane, v' = 0.5 v + a, p' = p + dt v'; reward the velocity along x if u = 1,
along y if u = 0, minus 0.1 |a|^2. u is drawn at reset and is the last observation entry, as in
the Brax envs of ``mipriv.envs.robotics``; a policy that hides u moves diagonally. The dynamics are
smooth, so gradients through k steps are exact and cheap. ``toy_config`` gives the small MI-PPO
sizes the tests and ``benchmarks/toy_mi_schedules.py`` run it with. Needs brax (the ``robotics`` extra),
for its ``State``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State
from omegaconf import DictConfig, OmegaConf

from mipriv.config import Config, RoboticsEnvConfig


class ToyTurning:
    """Brax-like (State with pipeline_state, obs with u last, info["u"]); ``done`` once |pos| > fall."""

    num_u = 2
    action_size = 2
    observation_size = 5
    dt = 0.1

    def __init__(self, fall: float = 1e9, observe_u: bool = True):
        self.fall = fall
        self.observe_u = bool(observe_u)  # False: the last observation entry is 0 (env.observe_u)

    def reset(self, rng, start=None):
        k_u, k_p = jax.random.split(rng)
        u = jax.random.bernoulli(k_u).astype(jnp.int32)
        pos = 0.01 * jax.random.normal(k_p, (2,)) if start is None else start
        ps = {"pos": pos, "vel": jnp.zeros(2)}
        return State(ps, self._obs(ps, u), jnp.zeros(()), jnp.zeros(()), {"reward_forward": jnp.zeros(())}, {"u": u})

    def _obs(self, ps, u):
        return jnp.concatenate([ps["pos"], ps["vel"], (u if self.observe_u else 0 * u).astype(jnp.float32)[None]])

    def step(self, s, a):
        u = s.info["u"]
        vel = 0.5 * s.pipeline_state["vel"] + a
        pos = s.pipeline_state["pos"] + self.dt * vel
        ps = {"pos": pos, "vel": vel}
        fwd = jnp.where(u == 1, vel[0], vel[1])
        done = (jnp.linalg.norm(pos) > self.fall).astype(jnp.float32)
        return s.replace(pipeline_state=ps, obs=self._obs(ps, u), reward=fwd - 0.1 * jnp.sum(a**2), done=done,
                         metrics={"reward_forward": fwd})

    def positions(self, ps):
        return ps["pos"]


TOY_SIZES = {"train.epochs": 3, "train.log_every": 3, "train.lr": 3e-3, "ppo.num_envs": 8, "ppo.unroll_length": 4,
             "ppo.num_minibatches": 2, "ppo.update_epochs": 2, "ppo.hidden": [16], "ppo.critic_hidden": [16],
             "mi.k": 3, "mi.rollouts": 4, "mi.windows": 8, "mi.d_model": 8, "mi.num_heads": 2, "mi.num_layers": 1,
             "mi.eval_steps": 20, "mi.eval_d_model": 8, "mi.eval_layers": 1, "eval.episodes": 16}


def toy_config(**overrides) -> DictConfig:
    """The ant experiment's config (horizon 8) at ``TOY_SIZES``, with dotted-key ``overrides``."""
    cfg = OmegaConf.structured(Config(name="ant", env=RoboticsEnvConfig(horizon=8)))
    for key, value in {**TOY_SIZES, **overrides}.items():
        OmegaConf.update(cfg, key, value)
    return cfg
