"""Multi-device scaling of MI-PPO (issue 8): env steps per second on 1, 2, 4, 8 local devices.

One call measures every device count that the machine has (powers of two up to
``len(jax.local_devices())``), for one member of ``EXP`` (default ``ant``) with its environments
split over the devices (the runner's ``parallel=data``: :func:`mipriv.runner.place_data_parallel`),
and prints a table: devices, steps/s, speed-up, scaling efficiency (speed-up / devices), and the
first update's policy loss, which must agree across device counts up to reduction order.

    python benchmarks/bench_multigpu.py                          # on a multi-GPU host
    python benchmarks/bench_multigpu.py --overrides "ppo.num_envs=4096;mi.enabled=true"
    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu \\
        python benchmarks/bench_multigpu.py --overrides "ppo.num_envs=64;ppo.unroll_length=10;mi.k=3;train.log_every=1"
        (fake CPU devices: shows the code path, not a speed-up: they share the same cores)
"""

from __future__ import annotations

import argparse
import json
import time


def measure(experiment: str, overrides: list[str], n_devices: int, chunks: int) -> dict:
    import jax
    import numpy as np

    from mipriv.cli import _setup
    from mipriv.runner import MemberSpec, place_data_parallel, stack_members

    _, cfg, _, algo, _, _ = _setup(experiment, overrides)
    members = stack_members([MemberSpec("bench", 0, [0.0], [0.01], None)], 1.0)  # eps 0.01: the PID runs
    init = jax.jit(jax.vmap(algo.init))
    run_chunk = jax.jit(jax.vmap(algo.run_chunk))
    state = init(members)
    if n_devices > 1:
        state = place_data_parallel(state, algo, jax.local_devices()[:n_devices])
    t0 = time.perf_counter()
    state, metrics, _ = run_chunk(state, members)  # compile + first chunk
    first_loss = float(np.asarray(metrics["loss_policy"])[0, 0])
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    t = time.perf_counter()
    for _ in range(chunks):
        state, metrics, _ = run_chunk(state, members)
        jax.device_get(metrics["return"])
    jax.block_until_ready(state)
    train_s = time.perf_counter() - t
    per_iteration = getattr(algo, "env_steps_per_iteration", None) or int(cfg.ppo.num_envs) * int(cfg.ppo.unroll_length)
    steps = int(per_iteration) * int(algo.chunk) * chunks
    return {"devices": n_devices, "steps_per_s": steps / train_s, "train_s": train_s, "compile_s": compile_s,
            "first_loss_policy": first_loss}


def main(argv=None):
    import jax

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", default="ant")
    p.add_argument("--overrides", default="", help="Hydra overrides, ';'-separated")
    p.add_argument("--chunks", type=int, default=3, help="timed chunks (train.log_every iterations each)")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    overrides = [o for o in args.overrides.split(";") if o.strip()]
    available = len(jax.local_devices())
    counts = [n for n in (1, 2, 4, 8, 16) if n <= available]
    rows = [measure(args.experiment, overrides, n, args.chunks) for n in counts]
    base = rows[0]["steps_per_s"]
    dev = jax.local_devices()[0]
    print(f"# {args.experiment} MI-PPO, data-parallel over local devices ({available} x {dev.device_kind}, "
          f"jax {jax.__version__}); overrides: {' '.join(overrides) or '(defaults)'}")
    print("| devices | env steps/s | speed-up | efficiency | compile s | first update's policy loss |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        r["speedup"] = r["steps_per_s"] / base
        r["efficiency"] = r["speedup"] / r["devices"]
        print(f"| {r['devices']} | {r['steps_per_s']:,.0f} | {r['speedup']:.2f}x | {100 * r['efficiency']:.0f}% | "
              f"{r['compile_s']:.1f} | {r['first_loss_policy']:.6f} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device_kind": dev.device_kind, "jax": jax.__version__, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
