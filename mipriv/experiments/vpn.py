"""Wiring of the ``vpn`` experiment (paper section 5.1, appendix figure "tabular-result").

Environment: :mod:`mipriv.envs.vpn`; algorithm: :class:`mipriv.algorithms.score_pg.ScorePG`
with the model-based estimator and the tabular frequency discriminator; evaluation: exact
(forward recursion) and Monte-Carlo; figure: :func:`mipriv.plots.vpn.plot_vpn`.
"""

from __future__ import annotations

from mipriv.algorithms.score_pg import ScorePG
from mipriv.envs import make_env
from mipriv.envs.vpn import vpn_reference

NAME = "vpn"

# Paper section 5.1 (mean I(a_t;u_t) over the episode; rewards from the text: T r* = 10 and
# (T-1) r_VPN = 8.1, which section 5.2 reports as 8.10 +- 0.01 for the constrained policy).
PAPER = {
    "lambda=0": {"reward_mean": 10.0, "mi_mean": 1.38},
    "lambda=1": {"reward_mean": 8.10, "reward_std": 0.01, "mi_mean": 0.0047},
}


def build(cfg):
    env = make_env(cfg.env)
    return env, ScorePG(env, cfg)


def paper_block(cfg, arm_labels) -> dict:
    block = {label: PAPER[label] for label in arm_labels if label in PAPER}
    e = cfg.env
    if (e.n_mirrors, e.horizon, e.r_star, e.r_minus, e.r_vpn) != (4, 10, 1.0, 0.5, 0.9):
        block["note"] = "paper numbers are for n=4, T=10, r*=1, r-=0.5, r_VPN=0.9; this run differs"
    return block


def reference(cfg) -> dict:
    e = cfg.env
    return vpn_reference(e.n_mirrors, e.horizon, e.r_star, e.r_minus, e.r_vpn)


def figures(run_dir, out_dir):
    from mipriv.plots.vpn import plot_vpn

    return plot_vpn(run_dir, out_dir)
