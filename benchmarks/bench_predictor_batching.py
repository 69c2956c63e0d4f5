"""The training predictor's likelihood gradient: n small steps vs one large one (``mi.predictor_every``).

``mi.predictor_every = n`` replaces n predictor-gradient evaluations of W windows each by one of
n x W windows (mipriv.algorithms.mi_ppo). Whether that is faster depends on the hardware: on a GPU
small steps are latency-bound (many small kernels), on a CPU a large batch can fall out of cache.
This times, for each (W, n) with W x n fixed, ``lax.scan`` of n gradients of the predictor's NLL
(Algorithm 3's L_psi, dropout on) on W random windows each, jitted, median of ``--repeats``.

    python benchmarks/bench_predictor_batching.py                  # small predictor (2 x 64), k = 10
    python benchmarks/bench_predictor_batching.py --layers 6 --d-model 256 --out pred.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from mipriv.estimators.predictor import CausalTransformerPredictor, predictor_nll


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--total-windows", type=int, default=8192, help="W x n, fixed across rows (32 steps x 256)")
    p.add_argument("--steps", default="32,8,4,1", help="n: gradient evaluations per row, comma-separated")
    p.add_argument("--k", type=int, default=10, help="window length (the truncation horizon)")
    p.add_argument("--act-dim", type=int, default=8, help="action size (the ant's 8)")
    p.add_argument("--layers", type=int, default=2)
    p.add_argument("--d-model", type=int, default=64)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="", help="write the rows as JSON here")
    return p.parse_args(argv)


def timed_row(model, params, windows: int, n: int, k: int, act_dim: int, repeats: int) -> dict:
    def loss(p, a, t, u, key):
        apply = lambda pp, aa, tt: model.apply(pp, aa, tt, deterministic=False, rngs={"dropout": key})
        return predictor_nll(apply, p, a, t, u)

    @jax.jit
    def grads(p, a, t, u, key):
        def body(acc, x):
            g = jax.grad(loss)(p, *x)
            return jax.tree.map(jnp.add, acc, g), None
        return jax.lax.scan(body, jax.tree.map(jnp.zeros_like, p), (a, t, u, jax.random.split(key, n)))[0]

    a = jax.random.normal(jax.random.PRNGKey(1), (n, windows, k, act_dim))
    t = jnp.broadcast_to(jnp.arange(k), (n, windows, k))
    u = jax.random.bernoulli(jax.random.PRNGKey(2), shape=(n, windows)).astype(jnp.int32)
    t0 = time.perf_counter()
    compiled = grads.lower(params, a, t, u, jax.random.PRNGKey(3)).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(params, a, t, u, jax.random.PRNGKey(3)))  # warm-up, not timed
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(params, a, t, u, jax.random.PRNGKey(10 + i)))
        times.append(time.perf_counter() - t0)
    return {"windows_per_step": windows, "steps": n, "median_s": sorted(times)[len(times) // 2],
            "min_s": min(times), "compile_s": compile_s}


def main(argv=None):
    args = parse(argv)
    model = CausalTransformerPredictor(num_u=2, horizon=100, d_model=args.d_model, num_heads=args.heads,
                                       num_layers=args.layers, dropout=0.1)
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((1, args.k, args.act_dim)), jnp.zeros((1, args.k), jnp.int32))
    info = {"jax": jax.__version__, "device_kind": jax.devices()[0].device_kind,
            "matmul_precision": str(jax.config.jax_default_matmul_precision),
            "predictor": f"{args.layers} x {args.d_model}, {args.heads} heads", "k": args.k}
    print(json.dumps(info))
    rows = []
    for n in [int(s) for s in args.steps.split(",")]:
        if args.total_windows % n:
            raise SystemExit(f"--steps {n} does not divide --total-windows {args.total_windows}")
        rows.append(timed_row(model, params, args.total_windows // n, n, args.k, args.act_dim, args.repeats))
    base = rows[0]["median_s"]
    print(f"\n| gradient steps x windows | median s | vs {rows[0]['steps']} x {rows[0]['windows_per_step']} | compile s |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['steps']} x {r['windows_per_step']} | {r['median_s']:.4f} | {r['median_s'] / base:.2f}x | "
              f"{r['compile_s']:.1f} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"info": info, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
