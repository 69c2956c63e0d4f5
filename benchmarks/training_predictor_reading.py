"""How much of the MI a robotics run's TRAINING predictor sees, beside the fresh predictor's bound.

Runs since session 35 report this at the end of training (results.json's
``mi_per_t_training_predictor``, the run table's "mean I, training"). For an earlier run this
script restores the training predictor from the run's last checkpoint (the final one, for a run
that finished) and evaluates that checkpoint's policy as the run's own evaluation did (its
evaluation key, ``eval.episodes``): the fresh predictor's full-trajectory MI per t (the reported
``mi_per_t``) and the training predictor's reading of the same held-out episodes
(``MIPPO.training_predictor_mi``: the prefix a_1:t for mi.context=episode, the k-action windows
otherwise). A training reading far below the fresh one means the constraint was blind to what the
policy revealed: the predictor lagged the policy.

    python benchmarks/training_predictor_reading.py RUN_DIR [--episodes N] [--training-layouts] [--term T] [--out reading.json]

``--term likelihood`` scores a posterior_kl run's training predictor with Algorithm 3's likelihood
score, E[log p_psi(u | a) - log p(u)]: a lower bound on I for any predictor (Barber-Agakov), where the
KL score reads the predictor's confidence, which a wrong predictor can have too.

``--training-layouts`` (pusher): the same from the ball layouts training ran from (its auto-reset
restores each env's first physics state and redraws u only; benchmarks/pusher_start_states.py),
to tell a predictor that lags the policy from one that never saw the evaluation's layouts. For an
mi.context=episode run with checkpoint_env=true it also reads the training envs' own recorded
episode prefixes at the checkpoint (acted by the policies of the last ~T / ppo.unroll_length
iterations, not the final one).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def blocks(per_t, size: int = 10) -> list[float]:
    """Means of per_t over consecutive blocks of ``size`` steps."""
    per_t = np.asarray(per_t, float)
    return [float(per_t[i:i + size].mean()) for i in range(0, per_t.size, size)]


def reading(run_dir: Path, episodes: int | None, training_layouts: bool = False, term: str | None = None) -> dict:
    import jax
    from omegaconf import OmegaConf

    from mipriv.config import typed_config, validate
    from mipriv.experiments import load_experiment
    from mipriv.runner import restore_first_member

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    run_term = cfg.mi.term
    if term is not None:  # read with another score than the run trained with (the predictor is the same)
        OmegaConf.update(cfg, "mi.term", term)
    validate(cfg)
    _, algo = load_experiment(cfg.name).build(cfg)
    if not hasattr(algo, "training_predictor_mi") or not algo.mi_on:
        sys.exit(f"training_predictor_reading: {run_dir} is not a robotics run with the MI term on")
    state, _, label, iteration = restore_first_member(run_dir, cfg, algo, keep_env=bool(cfg.checkpoint_env))
    n = int(episodes or cfg.eval.episodes)
    key = jax.random.fold_in(jax.random.PRNGKey(int(cfg.seed)), 2**31 - 1)  # the run's evaluation key
    out = {"run": str(run_dir), "arm": label, "seed": int(cfg.seed), "checkpoint_iteration": iteration,
           "context": algo.context, "episodes": n, "run_term": run_term, "term": cfg.mi.term, "starts": {}}
    starts = {"fresh": None}  # the evaluation's start states; then the pusher's training ball layouts
    if training_layouts and (cfg.name != "pusher" or not cfg.checkpoint_env):
        sys.exit(f"training_predictor_reading: --training-layouts needs a pusher run with checkpoint_env=true "
                 f"({run_dir} is {cfg.name!r}, checkpoint_env={cfg.checkpoint_env})")
    if training_layouts:
        es = state.env_state if hasattr(state.env_state, "first") else state.env_state.env  # (mi.context=episode's)
        layouts = np.asarray(es.first.qpos)[:, 7:11]  # [num_envs, 4] slide offsets (pusher_start_states.py)
        pick = np.random.default_rng(7).choice(layouts.shape[0], n, replace=n > layouts.shape[0])
        starts["training_layouts"] = {"balls": jax.numpy.asarray(layouts[pick])}
    for name, kwargs in starts.items():
        t0 = time.time()
        ev = jax.device_get(jax.jit(lambda p, k, kw: algo.evaluate(p, k, n, 2, reset_kwargs=kw))(
            algo.eval_params(state), key, kwargs))
        fresh, seen = np.asarray(ev["mi_per_t"]), np.asarray(ev["mi_per_t_training_predictor"])
        out["starts"][name] = {"seconds": time.time() - t0, "reward_mean": float(ev["return_mean"]),
                               "mi_fresh_mean": float(fresh.mean()), "mi_training_mean": float(seen.mean()),
                               "mi_fresh_per_t": fresh.tolist(), "mi_training_per_t": seen.tolist()}
    if algo.context == "episode" and cfg.checkpoint_env:  # the training envs' own recorded prefixes
        es = state.env_state
        t = np.asarray(es.t)
        recorded = (np.arange(algo.T)[None] < t[:, None]) & (np.asarray(es.history_from) == 0)[:, None]
        psi = algo.eval_params(state)["predictor"]  # with mi.standardize, the statistics it reads by
        seen = np.asarray(jax.jit(algo.training_predictor_mi)(psi, es.history, es.env.info["u"],
                                                               jax.numpy.asarray(recorded, jax.numpy.float32)))
        out["recorded_prefixes"] = {"envs": int(t.size), "steps": int(recorded.sum()),
                                    "mi_training_mean": float((seen * recorded.sum(0)).sum() / max(recorded.sum(), 1)),
                                    "mi_training_per_t": seen.tolist()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--episodes", type=int, default=None, help="default: the run's eval.episodes")
    ap.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    ap.add_argument("--training-layouts", action="store_true",
                    help="pusher: also from the ball layouts training ran from (the checkpoint's env states; "
                         "training's auto-reset restores them), beside the evaluation's fresh ones")
    ap.add_argument("--term", choices=["likelihood", "posterior_kl"], default=None,
                    help="score the training predictor with this mi.term instead of the run's: 'likelihood' "
                         "is a lower bound on I for any predictor; 'posterior_kl' reads its confidence")
    args = ap.parse_args(argv)
    if not (args.run_dir / "checkpoint").is_dir():
        sys.exit(f"training_predictor_reading: {args.run_dir} has no checkpoint/")
    r = reading(args.run_dir, args.episodes, args.training_layouts, args.term)
    print(f"{r['run']} ({r['arm']}, seed {r['seed']}), checkpoint of iteration {r['checkpoint_iteration']}, "
          f"mi.context={r['context']}, {r['episodes']} episodes per start-state set; training predictor scored with "
          f"mi.term={r['term']} (the run trained with {r['run_term']})")
    for name, e in r["starts"].items():
        print(f"\nstarts: {name}, reward {e['reward_mean']:.2f}")
        print(f"{'t':>9} {'fresh predictor':>16} {'training predictor':>19}")
        for i, (f, s) in enumerate(zip(blocks(e["mi_fresh_per_t"]), blocks(e["mi_training_per_t"]))):
            print(f"{f'{10 * i}-{10 * i + 9}':>9} {f:>16.4f} {s:>19.4f}")
        print(f"{'mean':>9} {e['mi_fresh_mean']:>16.4f} {e['mi_training_mean']:>19.4f}")
    if "recorded_prefixes" in r:
        e = r["recorded_prefixes"]
        print(f"\nthe training envs' recorded prefixes at the checkpoint ({e['envs']} envs, {e['steps']} steps, acted by "
              f"the last ~T / ppo.unroll_length iterations' policies): training predictor {e['mi_training_mean']:.4f} "
              f"(per 10 steps: {', '.join(f'{x:.3f}' for x in blocks(e['mi_training_per_t']))})")
    if args.out:
        args.out.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
