"""Shared wiring of the robotics experiments ``ant`` (turning-ant) and ``pusher`` (multi-pusher),
paper section 5.5: :class:`mipriv.algorithms.mi_ppo.MIPPO` (reparameterised truncated MI term,
PID Lagrangian) on :mod:`mipriv.envs.robotics`.

Arms of ``mipriv run EXP``: ``unconstrained`` (lambda = 0; the MI term is still measured and
the predictor trained, but it does not enter the policy loss) and ``constrained`` (budget
eps, PID-controlled lambda). Budgets for Figure 4 come from ``mipriv sweep EXP --eps
0.001,0.01,0.1,0.3,inf`` (eps = inf is the unconstrained member: lambda stays 0).
Reported MI: the full-trajectory I(a_{1:t}; u_t) averaged over t, from a FRESH predictor
trained on held-out evaluation episodes of the final policy (not the training predictor).
"""

from __future__ import annotations

import math

PAPER_NOTE = ("the paper reports these experiments as figures only (Figures 3-4, no numbers); "
              "its runs used 5e9 environment steps")


def build(cfg):
    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.envs import make_env

    env = make_env(cfg.env)
    return env, MIPPO(env, cfg)


def logged_episodes(specs) -> dict:
    """{arm label: (positions [E, T, P], u [E])} of the evaluation episodes each arm logged
    (``eval.log_episodes`` per seed, seeds concatenated): what ``arm_extras`` measures."""
    import numpy as np

    out = {}
    for label in dict.fromkeys(s.label for s in specs):
        trs = [s.result["evaluation"]["trajectories"] for s in specs if s.label == label]
        out[label] = (np.concatenate([np.asarray(t["x"]) for t in trs]),
                      np.concatenate([np.asarray(t["u"])[:, 0] for t in trs]))
    return out


BLIND_NOTE = ("this run's agent is blind to u (env.observe_u=false): its actions are independent of u, so its MI is 0 "
              "by construction; its reward is the reference a private policy can at best reach, not the paper's method")


CONTROL_NOTE = ("this run's agent is blind to u (env.observe_u=false) and trained with the MI term on a finite budget: "
                "the MI-noise control. Its MI is 0 by construction, so what it earns less than a u-blind run with the MI "
                "term off is the cost of the MI term's gradient apart from privacy (benchmarks/RESULTS.md, session 57); "
                "it is not the reference a private policy can reach")


def paper_block(claims: dict, arm_labels, cfg=None) -> dict:
    block = {label: {"claim": claims[label]} for label in arm_labels if label in claims}
    block["note"] = PAPER_NOTE
    if not observes_u(cfg):
        block["note"] = f"{PAPER_NOTE}; {CONTROL_NOTE if mi_noise_control(cfg) else BLIND_NOTE}"
    return block


def mi_noise_control(cfg) -> bool:
    """Whether a u-blind config trains with the MI term on a finite budget (``mi.enabled`` and an arm with
    a finite eps): the MI-noise control rather than the u-blind reference."""
    mi = getattr(cfg, "mi", None)
    arms = getattr(cfg, "arms", None) or {}
    finite = any(math.isfinite(float(e)) for arm in arms.values() for e in (getattr(arm, "eps", None) or []))
    return bool(getattr(mi, "enabled", False)) and finite


def observes_u(cfg) -> bool:
    """Whether the agent's observation holds u (``env.observe_u``; False: a u-blind reference run)."""
    return bool(getattr(getattr(cfg, "env", None), "observe_u", True))
