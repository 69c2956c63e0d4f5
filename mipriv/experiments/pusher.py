"""Wiring of ``pusher`` (multi-pusher, paper section 5.5, Figures 3-4): Brax's pusher with a second
ball; u says which ball is active (reward and distance terms use it only); u in the observation.
See mipriv.experiments.robotics."""

from __future__ import annotations

from mipriv.experiments import robotics

NAME = "pusher"

CLAIMS = {
    "unconstrained": "pushes only the active ball to the goal, revealing u",
    "constrained": "moves both balls to the goal; full-trajectory MI reduced at a small cost in reward",
}

build = robotics.build


def paper_block(cfg, arm_labels) -> dict:
    return robotics.paper_block(CLAIMS, arm_labels)


def reference(cfg) -> dict:
    return {}


def figures(run_dir, out_dir):
    from mipriv.plots.robotics import plot_robotics

    return plot_robotics(run_dir, out_dir, NAME)
