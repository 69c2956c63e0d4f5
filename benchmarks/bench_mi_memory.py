"""Memory of the reparameterised MI term's gradient (Algorithm 3), with and without ``mi.remat``.

Compiles (does not run) ``value_and_grad`` of MI-PPO's ``mi_loss`` -- r k-step unrolls through the
simulator, scored by the predictor -- for each (experiment, backend, remat) and prints XLA's buffer
assignment: temporary bytes (the reverse pass's residuals live here), argument / output bytes, and the
compile time. XLA's numbers come from the compiled program, so they hold for the platform it is
compiled for (run it on the GPU machine for GPU numbers; CPU numbers show the same residual
structure). A sweep of m members needs about m times the temporaries.

    python benchmarks/bench_mi_memory.py                                  # ant and pusher, mjx, r=1024
    python benchmarks/bench_mi_memory.py --experiments pusher --backends generalized --rollouts 1024
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiments", default="ant,pusher")
    p.add_argument("--backends", default="mjx")
    p.add_argument("--rollouts", type=int, default=1024, help="r, start states per MI evaluation")
    p.add_argument("--k", type=int, default=10)
    p.add_argument("--remat", default="false,true")
    p.add_argument("--repeats", type=int, default=0, help="also time this many runs of the compiled gradient (0: compile only)")
    p.add_argument("--out", default="", help="write the rows as JSON here")
    return p.parse_args(argv)


def measure(experiment: str, backend: str, rollouts: int, k: int, remat: bool, repeats: int = 0) -> dict:
    import jax

    from mipriv.cli import _setup
    from mipriv.runner import MemberSpec, stack_members

    overrides = [f"env.backend={backend}", f"mi.rollouts={rollouts}", f"mi.k={k}", f"mi.remat={str(remat).lower()}",
                 f"ppo.num_envs={rollouts}", "ppo.num_minibatches=1", "mi.every=1", "+preset=robotics_fast"]
    _, _, _, algo, _, _ = _setup(experiment, overrides)
    member = jax.tree.map(lambda x: x[0], stack_members([MemberSpec("bench", 0, [0.0], [0.01], None)], 1.0))
    state = jax.jit(algo.init)(member)
    pp = state.policy_params
    args = (pp["net"], pp["norm"], state.predictor_params, state.env_state, jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    compiled = jax.jit(jax.value_and_grad(algo.mi_loss)).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    get = lambda name: int(getattr(mem, name, 0) or 0) if mem is not None else None
    run_s = None
    if repeats:
        jax.block_until_ready(compiled(*args))  # warm-up
        t0 = time.perf_counter()
        for _ in range(repeats):
            out = compiled(*args)
        jax.block_until_ready(out)
        run_s = (time.perf_counter() - t0) / repeats
    return {"experiment": experiment, "backend": backend, "rollouts": rollouts, "k": k, "remat": remat,
            "platform": jax.devices()[0].platform, "compile_s": round(compile_s, 1),
            "temp_bytes": get("temp_size_in_bytes"), "argument_bytes": get("argument_size_in_bytes"),
            "output_bytes": get("output_size_in_bytes"), "run_s": run_s}


def main(argv=None) -> int:
    args = parse(argv)
    rows = []
    print("| experiment | backend | r | k | remat | temporaries | arguments | compile | one gradient |")
    print("|---|---|---:|---:|---|---:|---:|---:|---:|")
    for experiment in args.experiments.split(","):
        for backend in args.backends.split(","):
            for remat in (r.strip().lower() == "true" for r in args.remat.split(",")):
                try:
                    row = measure(experiment, backend, args.rollouts, args.k, remat, args.repeats)
                except Exception as e:  # noqa: BLE001 - a failing configuration is reported, the rest still run
                    row = {"experiment": experiment, "backend": backend, "remat": remat, "error": f"{type(e).__name__}: {e}"[:300]}
                    print(f"| {experiment} | {backend} | {args.rollouts} | {args.k} | {remat} | error: {row['error']} | | |", flush=True)
                else:
                    gib = lambda b: "-" if b is None else f"{b / 2**30:.2f} GiB"
                    run = "-" if row["run_s"] is None else f"{row['run_s']:.3f} s"
                    print(f"| {experiment} | {backend} | {args.rollouts} | {args.k} | {remat} | {gib(row['temp_bytes'])} | "
                          f"{gib(row['argument_bytes'])} | {row['compile_s']} s | {run} |", flush=True)
                rows.append(row)
                if args.out:
                    with open(args.out, "w") as f:
                        json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
