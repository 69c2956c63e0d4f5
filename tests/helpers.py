"""Shared test fixtures: small configs, random tabular MDPs, and the toy turning task's MI-PPO member."""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp
from omegaconf import OmegaConf

from mipriv.config import Config, VPNEnvConfig
from mipriv.envs.base import TabularMDP
from mipriv.envs.tabular import TabularEnv


def with_random_predictor_head(params, key):
    """Predictor variables with a random output head in place of the zero-initialised one: an
    untrained predictor is the uniform prior, so this stands in for a trained one where a test needs
    logits (and MI gradients) that depend on the actions."""
    head = params["params"]["head"]
    return {**params, "params": {**params["params"], "head": {**head, "kernel": jax.random.normal(key, head["kernel"].shape)}}}


def vpn_cfg(**overrides):
    cfg = OmegaConf.structured(Config(name="vpn", env=VPNEnvConfig()))
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value)
    return cfg


def random_tabular_env(seed: int = 0, num_x: int = 3, num_u: int = 2, num_a: int = 3, horizon: int = 4) -> TabularEnv:
    """A random finite MDP with stochastic, many-to-one transitions in which u changes over time."""
    rng = np.random.default_rng(seed)
    S = num_x * num_u
    P = rng.dirichlet(np.ones(S) * 0.7, size=(S, num_a))
    R = rng.normal(size=(S, num_a))
    init = rng.dirichlet(np.ones(S))
    states = np.arange(S)
    mdp = TabularMDP(
        initial=jnp.asarray(init, jnp.float32),
        transition=jnp.asarray(P, jnp.float32),
        reward=jnp.asarray(R, jnp.float32),
        u=jnp.asarray(states % num_u, jnp.int32),
        x=jnp.asarray(states // num_u, jnp.int32),
    )
    return TabularEnv(mdp=mdp, horizon=horizon, num_x=num_x, num_u=num_u)


def toy_member(lam0=0.0, eps=0.0, dual_lr=0.0):
    """One MI-PPO member for the toy turning task's 8 steps (``mipriv.envs.toy_turning``): PRNG key 0,
    lambda_0 and eps the same at every t; ``dual_lr`` > 0 turns the PID on (MI-PPO), 0 keeps lambda = lam0."""
    from mipriv.algorithms.score_pg import Member

    return Member(key=jax.random.PRNGKey(0), lam0=jnp.full((8,), lam0), eps=jnp.full((8,), eps),
                  dual_lr=jnp.asarray(dual_lr))
