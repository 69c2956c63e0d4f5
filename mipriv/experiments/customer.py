"""Wiring of ``customer`` (paper appendix "Controlling Individual Timesteps' Mutual Information",
three-panel figure): the model-based estimator with per-timestep multiplier vectors
(0,...,0), (10,0,...,0), (0,10,...,10); budgets eps_t through ``mipriv sweep customer``.
The dynamics density is the env's exact Gaussian; MI figures are sampled (plug-in on the
evaluation episodes: a_t and u are discrete).

Model-free arms (``model_free.enabled``, on by default): Algorithm 2 with a learned predictor
p_psi(u | tau_a, tau_x) on the paper's variant where u also drives the dynamics
(``model_free.alpha`` = 0.3), trained after the model-based arms into RUN/model_free/ (its own
config, metrics, logs and checkpoints; resumed with the run). Each is evaluated by
I(u; tau_a, tau_x) and I(u; tau_a) from a predictor trained AFRESH on half of the evaluation
episodes and scored on the other half (a held-out cross-entropy lower bound), beside the
training predictor's own estimate and the policy-independent floor I(u; x_1).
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


MODEL_FREE_DIR = "model_free"
MODEL_FREE_CLAIM = ("model-free (Algorithm 2), alpha=0.3: I(u; tau_a, tau_x) about 0.35 constrained vs 0.45 "
                    "unconstrained")


def build(cfg):
    env = make_env(cfg.env)
    return env, ScorePG(env, cfg)


def paper_block(cfg, arm_labels) -> dict:
    block = {label: {"claim": CLAIMS[label]} for label in arm_labels if label in CLAIMS}
    block["note"] = "the paper reports the model-based part as a figure only (no numbers)"
    if cfg.model_free.enabled:
        from mipriv.config import model_free_arms

        for label, arm in model_free_arms(cfg).items():
            free = arm["eps"] is None and arm["lam"][0] == 0.0
            block[label] = {"mi_traj": 0.45 if free else 0.35, "claim": MODEL_FREE_CLAIM}
    return block


def reference(cfg) -> dict:
    from mipriv.envs.customer import initial_state_mi, u_blind_trajectory_mi

    e = cfg.env
    ref = {"mi_x1_u": initial_state_mi(e.separation, e.init_std),
           "note": "I(x_1; u) (quadrature): a floor of I(u; tau_a, tau_x) for every policy (u-shielded appendix)"}
    if cfg.model_free.enabled:
        ref["mi_traj_u_blind"] = u_blind_trajectory_mi(e.separation, e.init_std, cfg.model_free.alpha, e.noise_std, e.horizon)
        ref["mi_traj_u_blind_note"] = ("I(u; tau_a, tau_x) of any policy blind to u at alpha=model_free.alpha: "
                                       "x_1 and each increment are Gaussian looks at u whatever the actions")
    return ref


def extra_arms(cfg, env, out):
    """The model-free arms (Algorithm 2), trained as a sub-run in RUN/model_free/."""
    if not cfg.model_free.enabled:
        return {}, {}
    from mipriv.experiments.model_free import model_free_arms

    return model_free_arms(cfg, out, MODEL_FREE_DIR)


def figures(run_dir, out_dir):
    from mipriv.plots.customer import plot_customer, plot_customer_model_free

    paths = plot_customer(run_dir, out_dir)
    if (run_dir / MODEL_FREE_DIR).is_dir():
        paths += plot_customer_model_free(run_dir, out_dir)
    return paths
