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
    return robotics.paper_block(CLAIMS, arm_labels, cfg)


def reference(cfg) -> dict:
    return {}


def ball_motion(pos, u) -> dict:
    """How far each ball moves, the paper's qualitative pusher claim in numbers (section 5.5: the
    unconstrained policy pushes only the active ball, the constrained one moves both).

    pos: [n, T, 6] positions after each step (``MultiPusher.positions``: ball 0 xy, ball 1 xy, fingertip
    xy; so "first position" and the start distance already include the first step's motion);
    u: [n] the active ball. Means over episodes: each ball's path length (m), the share of episodes
    in which it got more than 1 cm from its first position, its distance to the goal at the first and
    last step, and the fingertip's closest approach to it; ``inactive_to_active_path``: ~0 when only the
    active ball is pushed, ~1 when both move alike."""
    import numpy as np

    from mipriv.envs.robotics import MultiPusher

    pos, u = np.asarray(pos, float), np.asarray(u).astype(int).reshape(-1)
    n = len(u)
    if n == 0:  # eval.log_episodes = 0: nothing logged to measure
        return {"episodes": 0}
    balls = pos[:, :, :4].reshape(n, pos.shape[1], 2, 2)  # [n, T, ball, xy]
    tip, goal = pos[:, :, 4:6], np.asarray(MultiPusher.GOAL_XY)
    out = {"episodes": n}
    for name, b in (("active", balls[np.arange(n), :, u]), ("inactive", balls[np.arange(n), :, 1 - u])):
        out[f"{name}_path_m"] = float(np.linalg.norm(np.diff(b, axis=1), axis=-1).sum(1).mean())
        out[f"{name}_moved_1cm"] = float((np.linalg.norm(b - b[:, :1], axis=-1).max(1) > 0.01).mean())
        out[f"{name}_goal_dist_start_m"] = float(np.linalg.norm(b[:, 0] - goal, axis=-1).mean())
        out[f"{name}_goal_dist_end_m"] = float(np.linalg.norm(b[:, -1] - goal, axis=-1).mean())
        out[f"tip_closest_{name}_m"] = float(np.linalg.norm(tip - b, axis=-1).min(1).mean())
    out["inactive_to_active_path"] = out["inactive_path_m"] / max(out["active_path_m"], 1e-9)
    return out


def arm_extras(cfg, env, algo, specs):
    """``ball_motion`` of each arm over its logged evaluation episodes (``eval.log_episodes``), and
    whether its agent saw u (``observes_u``; False for an ``env.observe_u=false`` reference run)."""
    return {label: {"ball_motion": ball_motion(x, u), "observes_u": robotics.observes_u(cfg)}
            for label, (x, u) in robotics.logged_episodes(specs).items()}, {}


def figures(run_dir, out_dir, references=()):
    """``references``: u-blind reference runs (``env.observe_u=false``) for Figure 4's line."""
    from mipriv.plots.robotics import plot_robotics

    return plot_robotics(run_dir, out_dir, NAME, references)
