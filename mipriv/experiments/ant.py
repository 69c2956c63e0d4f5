"""Wiring of ``ant`` (turning-ant, paper section 5.5, Figures 3-4): forward reward along x if u = 1,
along y if u = 0; u in the observation; episode length 100. See mipriv.experiments.robotics."""

from __future__ import annotations

from mipriv.experiments import robotics

NAME = "ant"

CLAIMS = {
    "unconstrained": "moves along the active axis, revealing u",
    "constrained": "moves diagonally; full-trajectory MI near 0; reward near the optimal private reward",
}

build = robotics.build


def paper_block(cfg, arm_labels) -> dict:
    return robotics.paper_block(CLAIMS, arm_labels)


def reference(cfg) -> dict:
    return {"optimal_private_reward": "reward of the unconstrained policy with its forward progress scaled by "
                                      "1/sqrt(2) (moving diagonally at the same speed); computed by `mipriv plot ant` "
                                      "from the unconstrained arm's evaluation episodes"}


def figures(run_dir, out_dir):
    from mipriv.plots.robotics import plot_robotics

    return plot_robotics(run_dir, out_dir, NAME)
