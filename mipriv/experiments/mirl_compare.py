"""Wiring of ``mirl-compare`` (paper section 5.3): our constrained policy against MIRL
(soft Q-learning regularising I(s;a) over the WHOLE state) at each beta in ``mirl.betas``."""

from __future__ import annotations

from mipriv.experiments import vpn
from mipriv.experiments.compare import mirl_arms

NAME = "mirl-compare"
PAPER = {
    # MI here is I(a_t; s_t), the quantity MIRL regularises; our arm's figure is I(a_t; u_t)
    "mirl_beta=0.1": {"reward_mean": 6.3, "reward_std": 0.2, "mi_state_mean": 0.00049},
    "ours_lambda=1": {"reward_mean": 8.10, "reward_std": 0.01, "mi_mean": 0.004},
}
build = vpn.build
reference = vpn.reference


def paper_block(cfg, arm_labels) -> dict:
    block = {label: PAPER[label] for label in PAPER}
    block["note"] = ("section 5.3; MIRL's MI is I(a_t;s_t) (mi_state_mean; paper 0.00049 +- 0.0001); its converged "
                     "policy ignores the state: analytic reward 6.25, MI 0")
    return block


def extra_arms(cfg, env, out):
    return mirl_arms(cfg, env, out)


def figures(run_dir, out_dir):
    from mipriv.plots.compare import plot_action_distributions

    return plot_action_distributions(run_dir, out_dir, "mirl_actions")
