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
    return robotics.paper_block(CLAIMS, arm_labels, cfg)


def reference(cfg) -> dict:
    return {"optimal_private_reward": "reward of the unconstrained policy with its forward progress scaled by "
                                      "1/sqrt(2) (moving diagonally at the same speed); computed by `mipriv plot ant` "
                                      "from the unconstrained arm's evaluation episodes"}


def arm_extras(cfg, env, algo, specs):
    """Where the torso goes, by u, over the logged evaluation episodes (``eval.log_episodes``):
    mean final displacement (x, y) and the median heading in degrees (0 = +x, 90 = +y) for u = 0
    and u = 1. Moving along the active axis: headings ~90 apart; diagonally: both ~45. ``observes_u``:
    whether the agent saw u (False for an ``env.observe_u=false`` reference run)."""
    import numpy as np

    extras = {}
    for label, (x, us) in robotics.logged_episodes(specs).items():
        disp = x[:, -1, :2] - x[:, 0, :2]
        heading = np.degrees(np.arctan2(disp[:, 1], disp[:, 0]))
        per_u = {f"u={u}": {"episodes": int((us == u).sum()),
                            "displacement_xy": disp[us == u].mean(0).tolist() if (us == u).any() else None,
                            "heading_deg": float(np.median(heading[us == u])) if (us == u).any() else None}
                 for u in (0, 1)}
        h0, h1 = per_u["u=0"]["heading_deg"], per_u["u=1"]["heading_deg"]
        extras[label] = {"torso_by_u": per_u, "heading_gap_deg": None if h0 is None or h1 is None else abs(h0 - h1),
                         "observes_u": robotics.observes_u(cfg)}
    return extras, {}


def figures(run_dir, out_dir, references=()):
    """``references``: u-blind reference runs (``env.observe_u=false``) for Figure 4's line."""
    from mipriv.plots.robotics import plot_robotics

    return plot_robotics(run_dir, out_dir, NAME, references)
