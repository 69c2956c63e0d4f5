"""Where the MJX smokes' compile time goes: trace (jaxpr + lowering) and XLA compile seconds of the
physics pieces that an MI-PPO training program holds, for the turning-ant or the multi-pusher.

The CI's two MJX smokes (``tests/test_robotics_cli.py``) are the default suite's two longest tests;
each is one training chunk holding three copies of the physics (the rollout step, and the k-step
unroll forward and backward), plus init and evaluation programs. This prints, per piece, the seconds
spent tracing and compiling it alone, at XLA:CPU level 0 as in the test suite (``XLA_FLAGS`` from the
caller otherwise):

- ``step``: one vmapped ``EpisodeEnv.step`` of ``--envs`` envs (the rollout's physics);
- ``unroll_fwd``: the k-step unroll of ``estimators.reparameterized.unroll_batch`` from ``--rollouts``
  start states (values only);
- ``unroll_grad``: its reverse-mode gradient with respect to a linear policy (the MI term's d I / d phi).

    python benchmarks/mjx_compile_pieces.py --env pusher [--k K] [--envs N] [--rollouts R] [--pieces step,unroll_fwd,unroll_grad]

The env (``env.*``) and the default sizes are the smoke's own (``+preset=robotics_smoke``: ``mi.k``,
``ppo.num_envs``, ``mi.rollouts``); the flags override them.

Each piece is a fresh ``jax.jit``, compiled with the persistent compilation cache off (a cached
program would time its loading); a trivial program is compiled first, so the first piece does not
pay JAX's one-time start-up. Measured in session 45 (2 cores, jax 0.10.2, brax 0.14.2, mujoco-mjx
4.2.0; benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the repository root
from tests.xla_flags import with_level0  # noqa: E402  (the suite's level 0, the same flag)

os.environ["XLA_FLAGS"] = with_level0(os.environ.get("XLA_FLAGS", ""))

PIECES = ("step", "unroll_fwd", "unroll_grad")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=("ant", "pusher"), default="pusher")
    p.add_argument("--k", type=int, help="unroll length (default: the smoke's mi.k)")
    p.add_argument("--envs", type=int, help="vmapped envs of the step (default: the smoke's ppo.num_envs)")
    p.add_argument("--rollouts", type=int, help="start states of the unroll (default: the smoke's mi.rollouts)")
    p.add_argument("--pieces", default=",".join(PIECES))
    args = p.parse_args(argv)
    pieces = args.pieces.split(",")
    bad = [x for x in pieces if x not in PIECES]
    if bad:
        p.error(f"unknown pieces {bad}; choose from {', '.join(PIECES)}")
    for name in ("k", "envs", "rollouts"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")

    import jax
    import jax.numpy as jnp

    from mipriv.cli import compose_config

    cfg, _, _ = compose_config(args.env, ["+preset=robotics_smoke"])
    k = int(cfg.mi.k) if args.k is None else args.k
    n_envs = int(cfg.ppo.num_envs) if args.envs is None else args.envs
    n_starts = int(cfg.mi.rollouts) if args.rollouts is None else args.rollouts

    jax.config.update("jax_enable_compilation_cache", False)
    jax.jit(lambda x: x + 1).lower(jnp.zeros(())).compile()  # JAX's one-time start-up, outside the timings

    from mipriv.envs.robotics import make_robotics_env
    from mipriv.estimators.reparameterized import unroll_batch

    env = make_robotics_env(cfg.env)
    key = jax.random.PRNGKey(0)

    def reset(n):
        return jax.vmap(env.reset)(jax.random.split(key, n), jnp.zeros(n, jnp.int32))

    states, starts = reset(n_envs), reset(n_starts)
    actions = jnp.zeros((n_envs, env.action_size))
    w = jnp.zeros((env.obs_size, env.action_size))

    def policy(w):
        return lambda obs, zeta: jnp.tanh(obs @ w + zeta)

    def unrolled(w, s):
        a, _, mask = unroll_batch(env.env, policy(w), s.env, s.t, k, env.horizon, key)
        return jnp.sum(a**2 * mask[..., None])

    programs = {"step": (lambda s, a: jax.vmap(env.step)(s, a), (states, actions)),
                "unroll_fwd": (unrolled, (w, starts)),
                "unroll_grad": (jax.grad(unrolled), (w, starts))}
    print(f"{args.env} ({cfg.env.backend}): step of {n_envs} envs, unroll of {n_starts} start states, k = {k}, "
          f"XLA_FLAGS={os.environ['XLA_FLAGS']!r}, jax {jax.__version__}")
    print(f"{'piece':<12} {'trace s':>8} {'compile s':>10}")
    for name in pieces:
        fn, inputs = programs[name]
        t0 = time.perf_counter()
        lowered = jax.jit(fn).lower(*inputs)
        t1 = time.perf_counter()
        lowered.compile()
        t2 = time.perf_counter()
        print(f"{name:<12} {t1 - t0:8.1f} {t2 - t1:10.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
