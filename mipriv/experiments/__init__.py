"""The named experiments of ``mipriv run EXP``: one small wiring module each."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Optional

from mipriv.errors import UserError


@dataclass(frozen=True)
class ExperimentInfo:
    name: str
    description: str
    module: Optional[str]  # None: not implemented yet
    planned_in: str = ""

    @property
    def implemented(self) -> bool:
        return self.module is not None


EXPERIMENTS = {
    e.name: e
    for e in [
        ExperimentInfo(
            "vpn",
            "Private internet connection: buy a VPN so the mirror choice hides the IP address (paper 5.1)",
            "mipriv.experiments.vpn",
        ),
        ExperimentInfo(
            "dpql-compare", "Ours vs differentially-private Q-learning on the VPN MDP (paper 5.2, Figure 1)",
            "mipriv.experiments.dpql_compare",
        ),
        ExperimentInfo("mirl-compare", "Ours vs MIRL soft Q-learning on the VPN MDP (paper 5.3)",
                       "mipriv.experiments.mirl_compare"),
        ExperimentInfo(
            "particle", "2-D point mass hiding one coordinate, learned Gaussian discriminator (paper 5.4)",
            "mipriv.experiments.particle",
        ),
        ExperimentInfo(
            "customer", "Customer service: per-timestep lambdas control I(a_t;u); model-free arms (Algorithm 2) (appendix)",
            "mipriv.experiments.customer",
        ),
        ExperimentInfo("snap", "SNAP benefit allocation on ACS income data, race protected (appendix)",
                       "mipriv.experiments.snap"),
        ExperimentInfo("pusher", "multi-pusher on MJX: reparameterised MI-constrained PPO (paper 5.5)",
                       "mipriv.experiments.pusher"),
        ExperimentInfo("ant", "turning-ant on MJX: reparameterised MI-constrained PPO (paper 5.5)", "mipriv.experiments.ant"),
    ]
}


def get_experiment(name: str) -> ExperimentInfo:
    if name not in EXPERIMENTS:
        raise UserError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)} (see `mipriv list`)")
    return EXPERIMENTS[name]


def load_experiment(name: str):
    """The wiring module of an implemented experiment."""
    info = get_experiment(name)
    if not info.implemented:
        raise UserError(f"experiment {name!r} is not implemented yet (planned in {info.planned_in})")
    return importlib.import_module(info.module)
