"""Environments (see :mod:`mipriv.envs.base` for the protocol)."""

from mipriv.envs.base import Env, TabularMDP, has_dynamics_model, is_tabular
from mipriv.envs.tabular import TabularEnv
from mipriv.envs.customer import make_customer
from mipriv.envs.particle import make_particle
from mipriv.envs.snap import make_snap
from mipriv.envs.vpn import make_vpn


def _robotics(cfg):  # imported lazily: brax/mujoco are only needed by the robotics experiments
    from mipriv.envs.robotics import make_robotics_env

    return make_robotics_env(cfg)


ENV_BUILDERS = {"vpn": make_vpn, "customer": make_customer, "particle": make_particle, "snap": make_snap,
                "ant": _robotics, "pusher": _robotics}


def make_env(cfg):
    """Build the environment named by ``cfg.kind``."""
    return ENV_BUILDERS[cfg.kind](cfg)


__all__ = ["Env", "TabularMDP", "TabularEnv", "make_env", "has_dynamics_model", "is_tabular"]
