"""Wiring of ``dpql-compare`` (paper section 5.2, Figure 1 and its appendix twin).

Our constrained (lambda=1) and unconstrained policies (:mod:`mipriv.experiments.vpn`'s
algorithm) against DPQL at each sigma in ``dpql.sigmas``, all on the VPN with n=4, over
``seeds`` seeds; exact I(a_t;u_t) of every learned policy from the tabular evaluator.
"""

from __future__ import annotations

from mipriv.experiments import vpn
from mipriv.experiments.compare import dpql_arms

NAME = "dpql-compare"
PAPER = {
    "dpql_sigma=5.0": {"reward_mean": 7.5, "reward_std": 0.3, "mi_mean": 0.11},
    "ours_lambda=1": {"reward_mean": 8.10, "reward_std": 0.01, "mi_mean": 0.004},
}
build = vpn.build
reference = vpn.reference


def paper_block(cfg, arm_labels) -> dict:
    block = {label: PAPER[label] for label in PAPER}
    block["note"] = "section 5.2: DPQL with sigma=5 against ours (lambda=1); the paper gives no figure for sigma=0.1"
    return block


def extra_arms(cfg, env, out):
    return dpql_arms(cfg, env, out)


def figures(run_dir, out_dir):
    from mipriv.plots.compare import plot_action_distributions

    return plot_action_distributions(run_dir, out_dir, "dpql_actions")
