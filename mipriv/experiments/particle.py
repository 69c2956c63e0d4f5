"""Wiring of ``particle`` (paper section 5.4, Figure 2): a 2-D point mass hides its u coordinate.

Environment: :mod:`mipriv.envs.particle` (exact Gaussian dynamics density); algorithm:
:class:`mipriv.algorithms.score_pg.ScorePG` with the model-based estimator and the learned
Gaussian-MLP discriminator p_psi(u_t|a_t, t) (``estimator.discriminator=gaussian_mlp``), trained
by maximum likelihood each iteration; p(u_t) is the batch's Gaussian per t.
Evaluation, per arm: ``mi_per_t`` is I(a_t;u_t) under a Gaussian discriminator fitted afresh on
the evaluation episodes (closed form, :func:`mipriv.estimators.discriminators.gaussian_mi`),
``mi_per_t_knn`` the Ross kNN estimate (no Gaussian assumption), and ``u_var_per_t`` /
``x_var_per_t`` the spread of the two coordinates. Figure: :func:`mipriv.plots.particle.plot_particle`.
"""

from __future__ import annotations

from mipriv.algorithms.score_pg import ScorePG
from mipriv.envs import make_env

NAME = "particle"

CLAIMS = {
    "unconstrained": "approximately equal variance in x and u",
    "constrained": "I(a_t;u_t) ~ 0 under the Gaussian discriminator at every t; much higher u-variance; "
                   "lower reward; the KDE (here kNN) estimate grows at later t as u becomes less Gaussian",
}


def build(cfg):
    env = make_env(cfg.env)
    return env, ScorePG(env, cfg)


def paper_block(cfg, arm_labels) -> dict:
    block = {}
    for key, arm in cfg.arms.items():
        label = arm.label or key
        if label in arm_labels:
            lam = max(float(v) for v in arm.lam)
            block[label] = {"claim": CLAIMS["constrained" if lam > 0 or arm.eps is not None else "unconstrained"]}
    block["note"] = "the paper reports this experiment as a figure only (Figure 2, no numbers)"
    return block


def reference(cfg) -> dict:
    return {}


def figures(run_dir, out_dir):
    from mipriv.plots.particle import plot_particle

    return plot_particle(run_dir, out_dir)
