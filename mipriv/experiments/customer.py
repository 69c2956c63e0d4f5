"""Wiring of ``customer`` (paper appendix "Controlling Individual Timesteps' Mutual Information",
three-panel figure): the model-based estimator with per-timestep multiplier vectors
(0,...,0), (10,0,...,0), (0,10,...,10); budgets eps_t through ``mipriv sweep customer``.
The dynamics density is the env's exact Gaussian; MI figures are sampled (plug-in on the
evaluation episodes: a_t and u are discrete).

Not here yet (issue 4): the model-free estimator (Algorithm 2) and its figure.
"""

from __future__ import annotations

from mipriv.algorithms.score_pg import ScorePG
from mipriv.envs import make_env

NAME = "customer"

CLAIMS = {
    "lambda=(0,...,0)": "moves both groups to 0 as fast as it can, revealing u in the first actions",
    "lambda=(10,0,...,0)": "I(a_1;u) ~ 0 (both groups treated alike at t=1), then a large I(a_2;u)",
    "lambda=(0,10,...,10)": "reveals u at t=1 only; I(a_t;u) ~ 0 for t >= 2",
}


def build(cfg):
    env = make_env(cfg.env)
    return env, ScorePG(env, cfg)


def paper_block(cfg, arm_labels) -> dict:
    block = {label: {"claim": CLAIMS[label]} for label in arm_labels if label in CLAIMS}
    block["note"] = "the paper reports this experiment as a figure only (no numbers)"
    return block


def reference(cfg) -> dict:
    return {}


def figures(run_dir, out_dir):
    from mipriv.plots.customer import plot_customer

    return plot_customer(run_dir, out_dir)
