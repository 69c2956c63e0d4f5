"""Is the training predictor a weak adversary? The truncated MI of a pusher / ant run's checkpointed
policy, measured by its own training predictor and by a fresh one. Uses the run's first member
(its first arm's first seed, ``mipriv.runner.restore_first_member``), as ``robotics_train_on.py`` does.

The PID of Algorithm 4 holds the training predictor's estimate of the truncated MI
I(a_{t-k:t}; u_t) (``mi_batch``) under eps. That estimate is a Barber-Agakov lower bound, and the
policy is trained against that one predictor, so the bound can be loose for it: the policy may
fool the predictor it trains against without hiding u. This script draws fresh episodes of the
policy, cuts ``--per-episode`` length-k windows (a_{t0..t0+k-1}) from each at random starts t0
(``mipriv.estimators.predictor.episode_windows``), and scores u on them

- with the checkpoint's training predictor, as it is (no dropout),
- with a fresh predictor (``fit_predictor``, the evaluation's sizes and steps, early-stopped) fit on
  the windows of one half of the episodes and scored on the other half's, and
- with the training predictor fine-tuned the same way (``init_params``): if it then reads much more,
  the training predictor lags the policy, which may be fooling it.

Each number is the Algorithm-3 quantity: the mean over window positions j of
log p(u | a_{t0..t0+j}) - log p(u), by window start t0. If the fresh or the fine-tuned predictor
reads much more than the training one, the constraint is held against a weak adversary, and a
longer horizon k alone cannot close the gap between the truncated term and the full-trajectory MI.

    python benchmarks/window_mi.py RUN_DIR [--episodes 1024] [--per-episode 16] [--k K] [--steps N] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

BUCKETS = ((0, 20), (20, 40), (40, None))


def restore(run_dir: Path):
    """(cfg, algo, policy params, training state, iteration) of the run's first member."""
    from omegaconf import OmegaConf

    from mipriv.config import typed_config
    from mipriv.experiments import load_experiment
    from mipriv.runner import restore_first_member

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    if cfg.name not in ("pusher", "ant"):
        sys.exit(f"window_mi: {run_dir} is a {cfg.name!r} run, not pusher or ant")
    if not cfg.mi.enabled:
        sys.exit(f"window_mi: {run_dir} was run with mi.enabled=false: it has no training predictor")
    _, algo = load_experiment(cfg.name).build(cfg)
    state, _, _, iteration = restore_first_member(run_dir, cfg, algo, bool(cfg.checkpoint_env))
    return cfg, algo, state.policy_params, state, iteration


def by_start(terms: np.ndarray, mask: np.ndarray, t0: np.ndarray) -> dict:
    """Masked mean of per-position terms [W, k] over all windows, at the windows' last position, and
    per bucket of window start."""
    mean = lambda x, m: float((x * m).sum() / max(m.sum(), 1.0))
    out = {"all": mean(terms, mask), "last_position": mean(terms[:, -1], mask[:, -1])}
    for lo, hi in BUCKETS:
        sel = (t0 >= lo) & (hi is None or t0 < hi)
        out[f"t0 {lo}-{hi - 1}" if hi else f"t0 >= {lo}"] = mean(terms[sel], mask[sel]) if sel.any() else None
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--per-episode", type=int, default=16, help="windows cut from each episode")
    p.add_argument("--k", type=int, default=None, help="window length (default: the run's mi.k)")
    p.add_argument("--steps", type=int, default=None, help="the fresh predictor's steps (default: the run's mi.eval_steps)")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not (args.run / "checkpoint" / "LATEST.json").is_file():
        sys.exit(f"window_mi: {args.run} has no checkpoint")
    if args.episodes < 4 or args.per_episode < 1 or (args.steps is not None and args.steps < 1):
        sys.exit("window_mi: --episodes >= 4, --per-episode >= 1 and --steps >= 1")
    import jax

    from mipriv.estimators.predictor import episode_windows, fit_predictor, predictor_log_prob, standardized_at

    cfg, algo, policy, state, iteration = restore(args.run)
    psi = state.predictor_params
    stdz = algo.action_standardizer(state.action_norm)  # mi.standardize: what the training predictor reads
    k = int(args.k or cfg.mi.k)
    if not 1 <= k <= algo.T:
        sys.exit(f"window_mi: --k {k} must lie in [1, T = {algo.T}]")
    t_start = time.time()
    k_ep, k_t0, k_fit = jax.random.split(jax.random.PRNGKey(args.seed), 3)
    a, u, r, alive, _, _ = jax.jit(lambda prm, kk: algo.episodes(prm, kk, args.episodes))(policy, k_ep)
    starts = jax.random.randint(k_t0, (args.episodes, args.per_episode), 0, algo.T - k + 1)
    acts, ts, us, mask = episode_windows(a, alive, u, k, starts)
    log_prior = -np.log(float(algo.num_u))
    h = (args.episodes // 2) * args.per_episode  # windows of the first half of the episodes
    t0 = np.asarray(ts[h:, 0])
    # what the training predictor reads of the windows (mi.pre_tanh / mi.standardize; the actions as they are without)
    read = standardized_at(stdz, algo.predictor_input(acts), ts)
    held = lambda apply_fn, params, x=acts: np.asarray(predictor_log_prob(apply_fn, params, x[h:], ts[h:], us[h:])) - log_prior
    m_held = np.asarray(mask[h:])

    rows = {"training predictor (checkpoint)": by_start(held(algo.predictor_apply(stdz), psi), m_held, t0)}
    m = cfg.mi
    steps = int(args.steps or m.eval_steps)
    fit = lambda x=acts, **sizes: fit_predictor(k_fit, x[:h], ts[:h], us[:h], num_u=algo.num_u, horizon=algo.T, steps=steps,
                                        lr=float(m.eval_lr), num_heads=int(m.num_heads), mask=mask[:h],
                                        validation=float(m.eval_validation), **sizes)
    fitted = fit(d_model=int(m.eval_d_model), num_layers=int(m.eval_layers))
    rows["fresh predictor (evaluation's sizes)"] = by_start(held(fitted.model.apply, fitted.params), m_held, t0)
    tuned = fit(read, d_model=int(m.d_model), num_layers=int(m.num_layers), init_params=psi)  # on what it was trained to read
    rows["training predictor fine-tuned on these windows"] = by_start(held(tuned.model.apply, tuned.params, read), m_held, t0)
    out = {"run": str(args.run), "iteration": iteration, "k": k, "episodes": args.episodes,
           "windows_scored": int(len(t0)), "reward_mean": float(np.asarray(r).sum(1).mean()),
           "training_predictor": {"d_model": int(m.d_model), "num_layers": int(m.num_layers)},
           "fresh_predictor": {"d_model": int(m.eval_d_model), "num_layers": int(m.eval_layers), "steps": steps},
           "window_mi_nats": rows, "seconds": round(time.time() - t_start, 1)}
    cols = list(next(iter(rows.values())))
    print(f"{args.run} at iteration {iteration}: truncated MI (nats) on {len(t0)} held-out k = {k} windows "
          f"of {args.episodes - args.episodes // 2} episodes (reward {out['reward_mean']:.2f})")
    print("| predictor | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for name, row in rows.items():
        print(f"| {name} | " + " | ".join("-" if row[c] is None else f"{row[c]:.3f}" for c in cols) + " |")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
