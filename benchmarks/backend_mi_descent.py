"""Which physics backend trains the MI term better (issue 5): from one trained policy that reveals u,
continue MI-PPO on each backend with a fixed multiplier lambda, beside lambda = 0 as the control
(same seed, same random numbers), and measure how fast the full-trajectory MI I(a_1:t; u_t) falls
(a fresh predictor on held-out episodes, ``MIPPO.evaluate``, as a run's results.json reports it),
what it costs in reward, the MI gradient's norm, and the time per iteration.

    python benchmarks/backend_mi_descent.py RUN_DIR [--backends mjx,generalized,positional]
        [--lams 0,0.5] [--iterations 40] [--eval-every 10] [--envs 128] [--warmup 5] [--episodes 512]
        [--overrides "mi.rollouts=256;..."] [--member 0] [--out descent.json]

RUN_DIR: an ant or pusher run, or one sweep member, with a checkpoint (e.g. the unconstrained member
of a budget sweep stopped by its time limit; of a run, ``--member`` picks the arm). Its policy, critic, predictor and optimiser state start
every backend's run (the environments restart, ``checkpoint_env=false`` checkpoints hold none); the
run's config is kept except ``env.backend``, ``ppo.num_envs`` and ``--overrides``. The multiplier is
fixed (no PID), so the backends are compared on the same penalty: the drop of the lambda > 0 arm
below its lambda = 0 control is what the MI term did.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def build(run_dir: Path, backend: str, envs: int, overrides: list[str]):
    from omegaconf import OmegaConf

    from mipriv.config import typed_config, validate
    from mipriv.experiments import load_experiment

    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    if cfg.name not in ("ant", "pusher"):
        sys.exit(f"backend_mi_descent: {run_dir} is a {cfg.name!r} run, not ant or pusher")
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist([f"env.backend={backend}", f"ppo.num_envs={envs}", *overrides]))
    validate(cfg)
    _, algo = load_experiment(cfg.name).build(cfg)
    return cfg, algo


def checkpoint_members(run_dir: Path, algo) -> list[str]:
    """The labels of the members a run's checkpoint holds (a sweep member: one; a run: one per arm
    and seed). Exits with one line when there is no checkpoint, or when it holds the envs' states
    (written with checkpoint_env=true: their shapes are the run's, not this script's)."""
    from mipriv.checkpoint import checkpoint_members as labels
    from mipriv.errors import UserError
    from mipriv.runner import checkpoint_holds_env

    try:
        members = labels(run_dir)
    except UserError as e:
        sys.exit(f"backend_mi_descent: {e}")
    if checkpoint_holds_env(run_dir, algo):
        sys.exit(f"backend_mi_descent: {run_dir}'s checkpoint holds the environments' states "
                 "(checkpoint_env=true); this script needs one written with checkpoint_env=false (+preset=robotics_fast)")
    return members


def start_state(run_dir: Path, cfg, algo, lams: list[float], member: int = 0):
    """The train state of one member per lambda: checkpoint member ``member``'s learned state (policy,
    critic, predictor, optimiser, key), fresh environments, a fixed multiplier lambda."""
    import jax
    import jax.numpy as jnp

    from mipriv.lagrange import init_pid
    from mipriv.runner import MemberSpec, restore_checkpoint, stack_members

    labels = checkpoint_members(run_dir, algo)
    if not 0 <= member < len(labels):
        sys.exit(f"backend_mi_descent: --member {member} is out of range; the checkpoint holds "
                 + ", ".join(f"{i}: {label}" for i, label in enumerate(labels)))
    members = stack_members([MemberSpec(f"lam={lam}", int(cfg.seed), [lam], None, None) for lam in lams], 0.0)
    fresh = jax.jit(jax.vmap(algo.init))(members)
    # a template of the checkpoint's members (their envs are not restored: any fresh ones will do)
    template = jax.tree.map(lambda x: jnp.repeat(x[:1], len(labels), axis=0), fresh)
    restored, iteration = restore_checkpoint(run_dir, template, algo, keep_env=False)
    n = len(lams)
    state = jax.tree.map(lambda x: jnp.repeat(x[member:member + 1], n, axis=0), restored)
    print(f"backend_mi_descent: starting from {labels[member]} at iteration {iteration}", file=sys.stderr, flush=True)
    return state.replace(env_state=fresh.env_state, lagrange=jax.vmap(init_pid)(members.lam0[:, 0])), members, iteration


def descend(run_dir: Path, backend: str, lams: list[float], args, overrides: list[str], save=None) -> list[dict]:
    """One backend's rows (one per lambda); ``save(rows)`` after every evaluation (a run cut off by a
    time limit keeps what it measured)."""
    import jax
    import numpy as np

    from mipriv.runner import evaluate_members

    cfg, algo = build(run_dir, backend, args.envs, overrides)
    state, members, it0 = start_state(run_dir, cfg, algo, lams, args.member)
    # warm-up: the fresh envs start at their reset pose (at desynchronised clocks), states the policy
    # never saw at those times; a few unrolls without learning bring the pool of MI start states and
    # the PPO batch on-policy before anything is measured
    collect = jax.jit(jax.vmap(algo.collect))
    for w in range(args.warmup):
        keys = jax.vmap(lambda k: jax.random.fold_in(k, w))(members.key)
        env_state, _ = collect(state.policy_params, state.critic_params, state.env_state, keys)
        state = state.replace(env_state=jax.block_until_ready(env_state))
        print(f"[{backend}] warm-up unroll {w + 1}/{args.warmup} done", file=sys.stderr, flush=True)
    t0 = time.time()
    update = jax.jit(jax.vmap(algo.update)).lower(state, members).compile()
    evaluate = jax.jit(evaluate_members(lambda p, k: algo.evaluate(p, k, args.episodes, 0), algo.eval_chunk))
    compile_s = time.time() - t0
    print(f"[{backend}] update compiled in {compile_s:.0f} s", file=sys.stderr, flush=True)
    rows = [{"backend": backend, "lam": lam, "start_iteration": it0, "compile_s": compile_s, "evals": [],
             "iterations": []} for lam in lams]

    def record_eval(i):
        key = jax.random.fold_in(jax.random.PRNGKey(args.seed), i)  # the same episodes' noise for every backend
        ev = jax.device_get(evaluate(state.policy_params, jax.numpy.stack([key] * len(lams))))
        for m, row in enumerate(rows):
            row["evals"].append({"iteration": i, "mi_mean": float(np.mean(ev["mi_per_t"][m])),
                                 "return_mean": float(ev["return_mean"][m]), "alive_fraction": float(ev["alive_fraction"][m])})
        print(f"[{backend}] it {i:3d} eval: " + "  ".join(
            f"lam={lam:g} MI {r['evals'][-1]['mi_mean']:.3f} return {r['evals'][-1]['return_mean']:.1f}"
            for lam, r in zip(lams, rows)), file=sys.stderr, flush=True)

    record_eval(0)
    train_s = 0.0
    for i in range(1, args.iterations + 1):
        t = time.time()
        state, metrics = update(state, members)
        metrics = jax.device_get(metrics)
        train_s += time.time() - t
        for m, row in enumerate(rows):
            row["iterations"].append({k: float(metrics[k][m]) for k in
                                      ("return", "mi_batch", "mi_grad_norm", "lam", "mi_dropped", "steps_skipped")})
        print(f"[{backend}] it {i:3d} {train_s / i:.2f} s/it  " + "  ".join(
            f"lam={lam:g} I_k {metrics['mi_batch'][m]:.3f} |dI| {metrics['mi_grad_norm'][m]:.3g}"
            for m, lam in enumerate(lams)), file=sys.stderr, flush=True)
        if i % args.eval_every == 0 or i == args.iterations:
            record_eval(i)
            for row in rows:
                row.update(train_s_per_iteration=train_s / i, iterations_done=i,
                           env_steps_per_iteration=algo.env_steps_per_iteration)
            if save is not None:
                save(rows)
    return rows


def table(rows: list[dict]) -> str:
    import numpy as np

    its = [e["iteration"] for e in rows[0]["evals"]]
    head = (f"| backend | lambda | full-trajectory MI (nats) at iteration {' / '.join(map(str, its))} | "
            f"eval return, first -> last | I_k (training predictor), first 5 -> last 5 its | "
            f"median dI_k/dphi norm | s / iteration (all arms) | compile |\n|---|---:|---|---|---|---:|---:|---:|")
    out = [head]
    for r in rows:
        ik = [x["mi_batch"] for x in r["iterations"]]
        mis = " / ".join(f"{e['mi_mean']:.3f}" for e in r["evals"])
        out.append(f"| {r['backend']} | {r['lam']:g} | {mis} | "
                   f"{r['evals'][0]['return_mean']:.1f} -> {r['evals'][-1]['return_mean']:.1f} | "
                   f"{np.mean(ik[:5]):.3f} -> {np.mean(ik[-5:]):.3f} | "
                   f"{np.median([x['mi_grad_norm'] for x in r['iterations']]):.3g} | "
                   f"{r['train_s_per_iteration']:.2f} | {r['compile_s']:.0f} s |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--backends", default="mjx,generalized,positional")
    p.add_argument("--lams", default="0,0.5", help="fixed multipliers, one member each (include 0 as the control)")
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--eval-every", type=int, default=10)
    p.add_argument("--envs", type=int, default=128)
    p.add_argument("--warmup", type=int, default=5, help="unrolls of the fresh envs, without learning, before iteration 0")
    p.add_argument("--episodes", type=int, default=512, help="evaluation episodes (half fit the fresh predictor)")
    p.add_argument("--overrides", default="", help="more config overrides, ';'-separated")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--member", type=int, default=0, help="which of the checkpoint's members to start from (a run: one per arm)")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.eval_every < 1 or args.envs < 1 or args.episodes < 4 or args.warmup < 0:
        p.error("--iterations, --eval-every, --envs must be >= 1, --warmup >= 0 and --episodes >= 4")
    if not (args.run_dir / "config.yaml").is_file():
        p.error(f"{args.run_dir} holds no config.yaml (give one run or sweep member)")
    try:
        lams = [float(x) for x in args.lams.split(",") if x]
    except ValueError:
        p.error(f"--lams must be comma-separated numbers, got {args.lams!r}")
    if not lams or min(lams) < 0:
        p.error("--lams needs one or more multipliers >= 0")
    overrides = [o for o in args.overrides.split(";") if o]

    from mipriv.errors import UserError

    rows = []

    def save(current: list[dict]) -> None:  # after every evaluation: a long run keeps what it measured
        if args.out:
            Path(args.out).write_text(json.dumps({"run_dir": str(args.run_dir), "args": vars(args) | {"run_dir": str(args.run_dir)},
                                                  "rows": rows + current}, indent=1))

    try:
        for backend in [b for b in args.backends.split(",") if b]:
            rows += descend(args.run_dir, backend, lams, args, overrides, save)
    except UserError as e:
        sys.exit(f"backend_mi_descent: {e}")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
