"""VPN throughput benchmark: prints a table (no assertions; targets are in the README).

Measures, on whatever device JAX picks (CPU here, GPU on the device machine):
  1. one paper-configuration run (5000 iterations, batch 32, T=10, one policy), after
     compilation, as the compiled chunks of ``mipriv run`` execute it;
  2. a 20-member vmapped sweep (one program: compile once, train all) vs that single run;
  3. N separate ``mipriv run vpn`` processes (each: start-up, compile, train, evaluate,
     logs) vs one ``mipriv sweep`` process of the same N members, end to end.

    python benchmarks/bench_vpn.py                # all, 20 members / processes
    python benchmarks/bench_vpn.py --cores 1      # pin to one CPU core (set before jax loads)
    python benchmarks/bench_vpn.py --processes 0  # skip the (slow) process comparison
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def parse():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cores", type=int, default=0, help="pin this process (and its children) to N cores; 0 = all")
    p.add_argument("--members", type=int, default=20)
    p.add_argument("--processes", type=int, default=20, help="separate `mipriv run` processes to time (0 = skip)")
    p.add_argument("--epochs", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=3)
    return p.parse_args()


def timed_train(algo, members, chunks, repeats):
    """Compile once, then time `chunks` compiled chunks (median of `repeats`)."""
    import jax

    init = jax.jit(jax.vmap(algo.init))
    t0 = time.perf_counter()
    state0 = init(members)
    step = jax.jit(jax.vmap(algo.run_chunk)).lower(state0, members).compile()
    jax.block_until_ready(step(state0, members))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        state = state0
        t = time.perf_counter()
        for _ in range(chunks):
            state, metrics, summary = step(state, members)
            jax.device_get(metrics["return"])  # what the driver does per chunk
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t)
    times.sort()
    return compile_s, times[len(times) // 2], times


def main():
    args = parse()
    if args.cores:
        os.sched_setaffinity(0, set(range(args.cores)))
    import jax
    import jax.numpy as jnp

    from mipriv.algorithms.score_pg import Member, ScorePG
    from mipriv.cli import compose_config
    from mipriv.envs import make_env

    cfg, _, _ = compose_config("vpn", [f"train.epochs={args.epochs}"])
    env = make_env(cfg.env)
    algo = ScorePG(env, cfg)
    T = env.horizon
    chunks = -(-algo.epochs // algo.chunk)

    def members(n):
        return Member(
            key=jax.vmap(jax.random.PRNGKey)(jnp.arange(n)),
            lam0=jnp.ones((n, T)),
            eps=jnp.zeros((n, T)),
            dual_lr=jnp.zeros(n),
        )

    device = jax.devices()[0]
    cores = args.cores or os.cpu_count()
    print(f"device: {device.platform} {device.device_kind}; cpu cores used: {cores}; jax {jax.__version__}", flush=True)
    rows = []
    c1, t1, all1 = timed_train(algo, members(1), chunks, args.repeats)
    rows.append(("single run (1 policy), train after compile", t1, f"compile {c1:.1f}s; runs {', '.join(f'{x:.2f}' for x in all1)}"))
    cn, tn, alln = timed_train(algo, members(args.members), chunks, args.repeats)
    rows.append((f"{args.members}-member vmapped sweep, train after compile", tn, f"compile {cn:.1f}s; {tn / t1:.2f}x the single run"))

    if args.processes:
        with tempfile.TemporaryDirectory() as tmp:
            base = [sys.executable, "-m", "mipriv"]
            common = [f"train.epochs={args.epochs}", "progress=false"]
            t = time.perf_counter()
            for i in range(args.processes):
                subprocess.run(base + ["run", "vpn", "only=[constrained]", "seeds=1", f"seed={i}", *common,
                                       f"hydra.run.dir={tmp}/run{i}"], check=True, capture_output=True)
            procs_s = time.perf_counter() - t
            t = time.perf_counter()
            subprocess.run(base + ["sweep", "vpn", "--eps", "0", "--seeds", str(args.processes), *common,
                                   f"hydra.sweep.dir={tmp}/sweep"], check=True, capture_output=True)
            sweep_s = time.perf_counter() - t
        rows.append((f"{args.processes} separate `mipriv run` processes, end to end", procs_s, f"{procs_s / args.processes:.1f}s each"))
        rows.append((f"one `mipriv sweep` of {args.processes} members, end to end", sweep_s, f"{sweep_s / procs_s:.2f}x the separate processes"))

    width = max(len(r[0]) for r in rows)
    print(f"\n{'measurement':<{width}}  {'seconds':>8}  notes")
    for name, secs, note in rows:
        print(f"{name:<{width}}  {secs:>8.2f}  {note}")
    print(f"\n(epochs={args.epochs}, batch={cfg.train.batch_size}, T={T}, policy MLP {list(cfg.policy.hidden)}, "
          f"critic MLP {list(cfg.policy.critic_hidden)})")


if __name__ == "__main__":
    main()
