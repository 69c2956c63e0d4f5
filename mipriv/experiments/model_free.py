"""Model-free arms of an experiment (Algorithm 2), trained as a sub-run of the main run.

The sub-run lives in RUN/<subdir>/ with its own config.yaml (the env with ``alpha`` replaced,
the arms of ``model_free.arms``), metrics.csv, logs and checkpoints, so ``mipriv run
--resume RUN`` resumes it too. Each arm is evaluated on ``eval.episodes`` fresh episodes by:

  mi_traj_exact  I(u; tau_a, tau_x), Monte-Carlo over the episodes with the env's exact
                 likelihoods p(tau | u') (no learned predictor; the reference value)
  mi_traj        I(u; tau_a, tau_x), held-out bound of a predictor trained afresh
                 (H(u) - cross-entropy on the held-out half; a lower bound on the true MI)
  mi_actions     I(u; tau_a), the same from the actions alone
  mi_traj_train  the training predictor's estimate (mean R_psi over the last 10% of iterations)
  mi_per_t       plug-in I(a_t; u) per t (for the figure)
"""

from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

import numpy as np

from mipriv.algorithms.model_free_pg import ModelFreePG
from mipriv.checkpoint import checkpoint_iteration
from mipriv.config import model_free_arms as configured_arms
from mipriv.envs import make_env
from mipriv.loggers import read_metric_rows
from mipriv.mi_estimators import bound_ci, classifier_mi_bound
from mipriv.runner import (MemberSpec, RunOutput, _flat_key, arm_from_seeds, member_seed_row, save_member_arrays,
                           finish_status, train_members)


def sub_config(cfg):
    """The sub-run's config: env.alpha <- model_free.alpha; arms <- model_free.arms."""
    sub = copy.deepcopy(cfg)
    sub.env.alpha = float(cfg.model_free.alpha)
    sub.arms = copy.deepcopy(cfg.model_free.arms)  # assignment replaces the node (a merge would add keys)
    sub.only = []
    return sub


def heldout_mi(x: np.ndarray, a: np.ndarray, u: np.ndarray, seed: int, steps: int) -> dict:
    """Held-out predictor bounds on I(u; tau_a, tau_x) and I(u; tau_a), with bootstrap intervals."""
    out = {}
    for name, feats in (("mi_traj", np.concatenate([x, a.astype(float)], 1)), ("mi_actions", a)):
        clf = classifier_mi_bound(feats, u, seed=seed, steps=steps)
        out[name] = clf["mi"]
        out[name + "_ci"] = bound_ci(clf["h_u"], clf["test_losses"], seed=seed)
        out[name + "_accuracy"] = clf["accuracy"]
    return out


def model_free_arms(cfg, out, subdir: str) -> tuple[dict, dict]:
    """Train, evaluate and summarise the model-free arms; (arms for results.json, arrays for figures)."""
    sub_dir = Path(out.dir) / subdir
    resume = checkpoint_iteration(sub_dir) if sub_dir.is_dir() else None
    sub_dir.mkdir(exist_ok=True)
    scfg = sub_config(cfg)
    env = make_env(scfg.env)
    algo = ModelFreePG(env, scfg, cfg.model_free)
    arms = configured_arms(cfg)
    sub = RunOutput(sub_dir, scfg, [f"(model-free arms of {out.dir.name})"], 1, f"{cfg.name}/{subdir}",
                    resume_iteration=resume)
    specs = [MemberSpec(label=label, seed=cfg.seed + k, lam=arm["lam"], eps=arm["eps"], out=sub)
             for label, arm in arms.items() for k in range(cfg.seeds)]
    print(f"[{cfg.name}] model-free arms (Algorithm 2, alpha={scfg.env.alpha:g}) in {sub_dir}", file=sys.stderr)
    try:
        timing = train_members(algo, scfg, specs, f"{cfg.name}/{subdir}")
        save_member_arrays(sub_dir, specs)  # params.npz: `mipriv audit RUN` audits these arms too
        finish_status(sub, timing)
    finally:
        sub.close()
    t0 = time.time()
    rows = read_metric_rows(sub_dir / "metrics.csv")
    results, arrays = {}, {}
    for label in arms:
        per_seed = []
        for spec in (s for s in specs if s.label == label):
            pub = spec.result["evaluation"]["public"]
            row = member_seed_row(spec)
            if "mi_traj_exact" in spec.result["evaluation"]:
                row["mi_traj_exact"] = float(spec.result["evaluation"]["mi_traj_exact"])
            row.update(heldout_mi(np.asarray(pub["x"]), np.asarray(pub["a"]), np.asarray(pub["u"]), spec.seed,
                                  int(cfg.model_free.audit_steps)))
            mine = [r["mi_batch"] for r in rows if r["arm"] == label and r["seed"] == spec.seed]
            row["mi_traj_train"] = float(np.mean(mine[-max(1, len(mine) // 10):])) if mine else None
            per_seed.append(row)
            for k, v in spec.result["evaluation"]["trajectories"].items():
                arrays[_flat_key(label, spec.seed, "traj", k)] = np.asarray(v)
            arrays[_flat_key(label, spec.seed, "sampled_mi_per_t")] = np.asarray(spec.result["evaluation"]["mi_per_t"])
        arm = arm_from_seeds(
            per_seed, method="ours, model-free (Algorithm 2, learned predictor)", estimator="model_free",
            alpha=float(scfg.env.alpha), lam=arms[label]["lam"] if arms[label]["eps"] is None else None, eps=arms[label]["eps"],
            lam_final=float(np.mean([r["lam_final"][0] for r in per_seed])),
        )
        for key in ("mi_traj_exact", "mi_traj", "mi_actions", "mi_traj_train"):
            vals = [r[key] for r in per_seed if r.get(key) is not None]
            arm[key] = float(np.mean(vals)) if vals else None
            arm[key + "_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        arm["mi_traj_ci_seed0"] = per_seed[0]["mi_traj_ci"]
        arm["mi_traj_estimator"] = "held-out cross-entropy bound of a fresh MLP predictor (lower bound)"
        results[label] = arm
    print(f"[{cfg.name}] model-free: {timing['train_s']:.1f}s training, {time.time() - t0:.1f}s held-out MI", file=sys.stderr)
    return results, arrays
