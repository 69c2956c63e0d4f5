"""Does a rarer MI unroll still hold the constraint? The toy turning task (mipriv/envs/toy_turning.py:
the turning-ant in miniature), PID lambda at eps, several seeds, for MI schedules:

  unconstrained  plain PPO (the MI term off): what the constraint hides, and its reward
  every1       an unroll on every gradient step (Algorithm 3)
  every4_hold  one per 4 steps, held (as +preset=robotics_fast's 8 of 16 on the GPU sweeps)
  every16_pe8  one per 16 steps = every 2nd iteration (8 steps each), held, the predictor's likelihood
               step on every 8th (as the bench's every64_pe32 at 32 steps per iteration: 30% MI cost)
  every16_hold / every8_pe8  each half of it: the unroll every 2nd iteration alone / the predictor's
               step once per iteration alone (one unroll per iteration, held)
  every16_holdpid / every16_pe8_holdpid  the same with ``mi.hold_pid``: the PID steps on every
               gradient step on the held reading (Algorithm 4's per-step integral; GPU session 40)
  ..._T4 / ..._T16  the same schedules with ``mi.grad_temperature`` 4 / 16: the MI gradient through
               the tempered predictor, which does not saturate as it grows confident (session 40)

Each schedule is one compiled program over the seeds (vmapped members); after training, a FRESH
predictor on held-out episodes measures the full-trajectory MI (as `mipriv run` evaluates).
Prints a table; ``--out`` writes the numbers as JSON. CPU: about 1 min per schedule.

    python benchmarks/toy_mi_schedules.py --seeds 4 --iterations 120
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCHEDULES = {
    "unconstrained": {"mi.enabled": False},
    "every1": {"mi.every": 1},
    "every4_hold": {"mi.every": 4, "mi.hold": True},
    "every16_pe8": {"mi.every": 16, "mi.hold": True, "mi.predictor_every": 8},
    "every16_hold": {"mi.every": 16, "mi.hold": True},
    "every8_pe8": {"mi.every": 8, "mi.hold": True, "mi.predictor_every": 8},
    "every16_holdpid": {"mi.every": 16, "mi.hold": True, "mi.hold_pid": True},
    "every16_pe8_holdpid": {"mi.every": 16, "mi.hold": True, "mi.predictor_every": 8, "mi.hold_pid": True},
    "every16_pe8_T4": {"mi.every": 16, "mi.hold": True, "mi.predictor_every": 8, "mi.grad_temperature": 4.0},
    "every8_pe8_T4": {"mi.every": 8, "mi.hold": True, "mi.predictor_every": 8, "mi.grad_temperature": 4.0},
    "every1_T4": {"mi.every": 1, "mi.grad_temperature": 4.0},
    "every16_hold_T4": {"mi.every": 16, "mi.hold": True, "mi.grad_temperature": 4.0},
    "every16_pe8_T16": {"mi.every": 16, "mi.hold": True, "mi.predictor_every": 8, "mi.grad_temperature": 16.0},
    "every8_pe8_T16": {"mi.every": 8, "mi.hold": True, "mi.predictor_every": 8, "mi.grad_temperature": 16.0},
}


def last10(metrics, key, overrides):
    """Per seed, the mean of the last 10 iterations' ``metrics[key]``; None with the MI term off."""
    import numpy as np

    if overrides.get("mi.enabled", True) is False:
        return None
    return np.asarray(metrics[key])[:, -10:].mean(1).tolist()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--iterations", type=int, default=120, help="PPO iterations (8 gradient steps each); "
                   "a multiple of 2 (every16_pe8 unrolls every 2nd iteration)")
    p.add_argument("--eps", type=float, default=0.01)
    p.add_argument("--schedules", default=",".join(SCHEDULES))
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    if args.iterations % 2:
        raise SystemExit("--iterations must be even (every16_pe8 unrolls on every 2nd iteration)")
    unknown = [s for s in args.schedules.split(",") if s not in SCHEDULES]
    if unknown:
        raise SystemExit(f"--schedules: unknown {', '.join(unknown)} (use {', '.join(SCHEDULES)})")

    sys.path.insert(0, ROOT)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.algorithms.score_pg import Member
    from mipriv.envs.robotics import EpisodeEnv
    from mipriv.envs.toy_turning import ToyTurning, toy_config

    base = {"train.epochs": args.iterations, "train.log_every": args.iterations, "ppo.num_envs": 64,
            "ppo.unroll_length": 8, "ppo.num_minibatches": 4, "mi.k": 4, "mi.rollouts": 32, "mi.windows": 64,
            "mi.d_model": 16, "mi.eval_steps": 200, "mi.eval_d_model": 16, "eval.episodes": 512}
    members = jax.tree.map(lambda *x: jnp.stack(x), *[
        Member(key=jax.random.PRNGKey(100 + s), lam0=jnp.zeros((8,)), eps=jnp.full((8,), args.eps),
               dual_lr=jnp.asarray(1.0)) for s in range(args.seeds)])
    rows = []
    for name in args.schedules.split(","):
        algo = MIPPO(EpisodeEnv(ToyTurning(), 8), toy_config(**base, **SCHEDULES[name]))
        t0 = time.perf_counter()
        state = jax.jit(jax.vmap(algo.init))(members)
        state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
        jax.block_until_ready(state)
        train_s = time.perf_counter() - t0
        ev = jax.jit(jax.vmap(lambda prm, k: algo.evaluate(prm, k, 512, 64)))(state.policy_params, members.key)
        mi = np.asarray(ev["mi_per_t"]).mean(1)  # full-trajectory MI per seed, mean over t
        ret = np.asarray(ev["return_mean"])
        x = np.asarray(ev["trajectories"]["x"])[:, :, -1]
        u = np.asarray(ev["trajectories"]["u"])[:, :, 0]
        gap = [float(np.linalg.norm(x[m][u[m] == 0].mean(0) - x[m][u[m] == 1].mean(0))) for m in range(args.seeds)]
        a = np.asarray(ev["trajectories"]["a"])  # [seeds, episodes, T, A] tanh actions
        slope = (1.0 - a**2).reshape(args.seeds, -1).mean(1)  # the tanh squashing's mean slope d a / d pre-tanh
        row = {"schedule": name, "overrides": SCHEDULES[name], "seeds": args.seeds, "iterations": args.iterations,
               "eps": args.eps, "full_mi": mi.tolist(), "return": ret.tolist(), "end_gap_by_u": gap,
               "lam_final": np.asarray(state.lagrange.lam).tolist(),
               # mean 1 - a^2 of the evaluation actions: near 0, the policy sits where tanh is flat and the
               # pathwise MI gradient through its actions vanishes whatever the predictor says
               "tanh_slope": slope.tolist(),
               "mi_batch_last10": np.asarray(metrics["mi_batch"])[:, -10:].mean(1).tolist(),
               # |d I / d phi| of the unrolls (with an unroll every 2nd iteration, the held one's repeated
               # between) and the training predictor's NLL on its likelihood steps: a saturated, confident
               # predictor has an NLL near 0 and a small gradient (None with the MI term off)
               "mi_grad_norm_last10": last10(metrics, "mi_grad_norm", SCHEDULES[name]),
               "loss_predictor_last10": last10(metrics, "loss_predictor", SCHEDULES[name]),
               "compile_and_train_s": train_s}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"jax": jax.__version__, "rows": rows}, f, indent=1)

    f3 = lambda v: f"{np.mean(v):.3f} ± {np.std(v):.3f}"
    print(f"\ntoy turning task, eps = {args.eps}, PID lambda, {args.iterations} iterations x 8 gradient steps, "
          f"{args.seeds} seeds (mean ± std over seeds)\n")
    print("| schedule | full-trajectory MI (fresh predictor) | worst seed | return | path ends apart by u | final lambda "
          "| training reading, last 10 it. | \\|d I / d phi\\|, last 10 it. | predictor NLL, last 10 it. |\n"
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    opt = lambda v: "-" if v is None else f3(v)
    for r in rows:
        print(f"| {r['schedule']} | {f3(r['full_mi'])} | {max(r['full_mi']):.3f} | {f3(r['return'])} | "
              f"{f3(r['end_gap_by_u'])} | {f3(r['lam_final'])} | {f3(r['mi_batch_last10'])} | "
              f"{opt(r['mi_grad_norm_last10'])} | {opt(r['loss_predictor_last10'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
