"""Robotics throughput benchmark (issue 5): env steps per second, one call on the GPU machine.

Parts (``--parts``, comma-separated; each prints a table row and goes into ``--out`` as JSON):
  env    stepping alone: ``jit(scan(vmap(env.step)))`` with random actions, for Brax's ant and our
         TurningAnt / MultiPusher (mipriv.envs.robotics), per backend;
  grad   reverse-mode gradient of k un-wrapped steps' reward w.r.t. the actions (finite? norm, time);
  brax   brax.training's PPO on Brax's ant (``--envs`` 4096, ``--batch`` 2048, ``--minibatches`` 32,
         unroll 5, 4 updates per batch, episode length 1000: Brax's ant example settings); jax >= 0.11
         removed ``jax.device_put_replicated``, which it needs: a shim puts it back (below);
  compile  trace and XLA-compile time of our PPO's chunk for several variants (MI off/on, predictor size,
         gradient-norm diagnostics), without running it;
  mi_parts  the pieces of one MI-on iteration timed alone (collection, PPO-loss gradient, predictor
         likelihood gradient, k-step MI unroll gradient for several r), with XLA's flops estimate:
         where the MI term's cost goes;
  ours   our PPO (mipriv.algorithms.mi_ppo through the ``ant`` experiment) with the MI term off and on
         (k = 10, PID on, eps 0.01), timed as ``mipriv run`` executes it (compiled chunks, metrics fetched
         per chunk); 4096 envs x unroll 20, minibatches holding as many env steps as brax.training's
         (2048 x 5), 4 update epochs: the same samples per gradient step and gradient steps per sample.
         Skipped, with a message, while that experiment does not exist.

Targets (issue 5): ours unconstrained >= brax.training's PPO; the MI term (k=10) costs <= 40% of it.

    python benchmarks/bench_robotics.py                              # everything, default sizes
    python benchmarks/bench_robotics.py --parts env --backends mjx,generalized
    python benchmarks/bench_robotics.py --parts brax --brax-steps 6000000 --out bench.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import traceback


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="env,grad,brax,ours")
    p.add_argument("--backends", default="mjx", help="physics backends for env/brax parts (mjx,generalized,positional)")
    p.add_argument("--envs", type=int, default=4096, help="parallel environments")
    p.add_argument("--batch", type=int, default=2048, help="PPO batch size (brax.training's meaning)")
    p.add_argument("--minibatches", type=int, default=32)
    p.add_argument("--env-steps", type=int, default=100, help="steps per timed env rollout (env part)")
    p.add_argument("--env-names", default="brax_ant,turning_ant,multi_pusher",
                   help="comma-separated; our envs take @barrier / @nobarrier (env.rotation_barrier) and "
                        "@inline / @lapack (env.inline_cholesky), joined with + (e.g. multi_pusher@barrier+lapack)")
    p.add_argument("--grad-k", default="10", help="k-step gradient checks (grad part), comma-separated")
    p.add_argument("--grad-envs", type=int, default=128)
    p.add_argument("--brax-steps", type=int, default=6_000_000, help="num_timesteps of the brax.training run")
    p.add_argument("--ours-chunks", type=int, default=2, help="compiled chunks to time for our PPO")
    p.add_argument("--ours-overrides", default="", help="extra Hydra overrides for our PPO, ';'-separated")
    p.add_argument("--ours-mi-k", type=int, default=10)
    p.add_argument("--ours-unroll", type=int, default=20, help="our PPO's unroll length (>= k)")
    p.add_argument("--ours-size", default="ppo.num_envs={envs};ppo.unroll_length={unroll};ppo.num_minibatches={minibatches};"
                   "ppo.update_epochs=4;train.log_every=5",
                   help="overrides that set our PPO's size, ';'-separated, formatted with envs/unroll/minibatches "
                        "(minibatches chosen so a minibatch holds as many env steps as brax.training's)")
    p.add_argument("--ours-variants", default="mi_off:mi.enabled=false|mi_on:mi.enabled=true;mi.k={k}",
                   help="LABEL:override;override|... timed in order ({k} formatted; every variant but mi_off "
                        "runs with the PID controller on, eps 0.01); e.g. add "
                        "'|mi_on_every8:mi.k={k};mi.every=8;mi.rollouts=1024' (+preset=robotics_fast's MI schedule)")
    p.add_argument("--compile-experiments", default="ant")
    p.add_argument("--compile-base", default="ppo.num_envs=64;ppo.num_minibatches=4;train.log_every=1",
                   help="overrides shared by the compile variants (sizes barely change compile time)")
    p.add_argument("--compile-variants", default="mi_off:mi.enabled=false|mi_on:mi.enabled=true|"
                   "mi_on_small_predictor:mi.num_layers=2;mi.d_model=64|mi_on_grad_norm_ks:mi.grad_norm_ks=[5,20]",
                   help="LABEL:override;override|... (compile part)")
    p.add_argument("--parts-variants", default="paper_predictor:mi.k={k};mi.every=32;mi.hold=true;mi.rollouts=512|"
                   "small_predictor:mi.k={k};mi.every=32;mi.hold=true;mi.rollouts=512;mi.num_layers=2;mi.d_model=64",
                   help="LABEL:override;...|... for the mi_parts part (our PPO's size as in the ours part; an item "
                        "r=R1,R2 sets that variant's own r list)")
    p.add_argument("--parts-experiment", default="ant",
                   help="the mi_parts part's experiment (e.g. pusher, with --ours-size '' for its own PPO sizes)")
    p.add_argument("--parts-r", default="128,512,4096", help="rollouts r of the MI unrolls timed by the mi_parts part")
    p.add_argument("--parts-repeats", type=int, default=5, help="timed runs per piece (0: compile and cost analysis only)")
    p.add_argument("--out", default="", help="write all numbers as JSON here")
    return p.parse_args(argv)


# --------------------------------------------------------------------------- shims
def install_device_put_replicated_shim():
    """``jax.device_put_replicated(x, devices)`` (removed in jax 0.11): stack x once per device and
    shard the leading axis over ``devices`` (what brax.training's pmap code expects)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        devices = list(devices)
        mesh = jax.sharding.Mesh(np.array(devices), ("d",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
        return jax.tree.map(
            lambda a: jax.device_put(jnp.broadcast_to(jnp.asarray(a), (len(devices),) + jnp.shape(a)), sharding), x)

    jax.device_put_replicated = device_put_replicated
    return True


# ------------------------------------------------------------------------- env part
ENV_SUFFIXES = {"barrier": ("rotation_barrier", True), "nobarrier": ("rotation_barrier", False),
                "inline": ("inline_cholesky", True), "lapack": ("inline_cholesky", False)}


def make_env(name, backend):
    """``name``: brax_ant | turning_ant | multi_pusher, our envs optionally with ``@`` and '+'-joined
    suffixes: ``barrier`` / ``nobarrier`` (env.rotation_barrier forced on / off) and ``inline`` /
    ``lapack`` (env.inline_cholesky forced on / off); unset ones take the env's defaults (both on
    only on a CPU, inline only with jaxlib < 0.11). E.g. ``multi_pusher@barrier+lapack``."""
    if name == "brax_ant":
        from brax import envs

        return envs.get_environment("ant", backend=backend)
    from mipriv.envs.robotics import MultiPusher, TurningAnt

    base, _, suffix = name.partition("@")
    kwargs = {}
    for part in filter(None, suffix.split("+")):
        if part not in ENV_SUFFIXES:
            raise SystemExit(f"--env-names: unknown suffix {part!r} in {name!r} (use {', '.join(ENV_SUFFIXES)})")
        key, value = ENV_SUFFIXES[part]
        kwargs[key] = value
    return {"turning_ant": TurningAnt, "multi_pusher": MultiPusher}[base](backend=backend, **kwargs)


def bench_env(name, backend, n_envs, n_steps, repeats=3):
    import jax
    import jax.numpy as jnp

    env = make_env(name, backend)
    act = int(env.action_size)

    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))

        def body(s, k):
            a = jax.random.uniform(k, (n_envs, act), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.reward.mean()

        state, rewards = jax.lax.scan(body, state, jax.random.split(k_act, n_steps))
        return rewards.mean()

    run = jax.jit(rollout)
    t0 = time.perf_counter()
    jax.block_until_ready(run(jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - t)
    best = sorted(times)[len(times) // 2]
    # the rollout includes one reset of all envs; it is small next to n_steps steps
    return {"part": "env", "env": name, "backend": backend, "envs": n_envs, "steps": n_steps,
            "compile_s": compile_s, "times_s": times, "steps_per_s": n_envs * n_steps / best}


def bench_grad(name, backend, n_envs, k):
    """Reverse-mode gradient of the summed reward of k un-wrapped steps w.r.t. the k actions (per env),
    from states after 20 random steps: finite?, its per-env norm, compile and run time."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    env = make_env(name, backend)
    act = int(env.action_size)

    @jax.jit
    def start(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))

        def body(s, kk):
            return jax.vmap(env.step)(s, jax.random.uniform(kk, (n_envs, act), minval=-1.0, maxval=1.0)), None

        return jax.lax.scan(body, state, jax.random.split(k_act, 20))[0]

    def ret(actions, state):  # one env: actions [k, act]
        def body(s, a):
            s = env.step(s, a)
            return s, s.reward

        return jax.lax.scan(body, state, actions)[1].sum()

    grad = jax.jit(jax.vmap(jax.grad(ret)))
    state = start(jax.random.PRNGKey(0))
    actions = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (n_envs, k, act))
    t0 = time.perf_counter()
    g = jax.block_until_ready(grad(actions, state))
    compile_s = time.perf_counter() - t0
    t = time.perf_counter()
    g = jax.block_until_ready(grad(actions, state))
    run_s = time.perf_counter() - t
    norms = np.linalg.norm(np.asarray(g).reshape(n_envs, -1), axis=1)
    return {"part": "grad", "env": name, "backend": backend, "envs": n_envs, "k": k, "finite": bool(np.isfinite(norms).all()),
            "grad_norm_median": float(np.median(norms)), "grad_norm_max": float(np.max(norms)),
            "compile_s": compile_s, "run_s": run_s}


# ------------------------------------------------------------------------ brax part
def bench_brax_ppo(backend, n_envs, batch, minibatches, num_timesteps):
    import functools

    import jax  # noqa: F401

    shim = install_device_put_replicated_shim()
    from brax import envs
    from brax.training.agents.ppo import train as ppo

    env = envs.get_environment("ant", backend=backend)
    calls = []

    def progress(step, metrics):
        calls.append((time.perf_counter(), int(step), float(metrics.get("training/sps", float("nan"))),
                      float(metrics.get("eval/episode_reward", float("nan")))))

    train = functools.partial(
        ppo.train, num_timesteps=num_timesteps, num_evals=3, reward_scaling=10, episode_length=1000,
        normalize_observations=True, action_repeat=1, unroll_length=5, num_minibatches=minibatches,
        num_updates_per_batch=4, discounting=0.97, learning_rate=3e-4, entropy_cost=1e-2, num_envs=n_envs,
        batch_size=batch, seed=0, progress_fn=progress)
    t0 = time.perf_counter()
    train(environment=env)
    total_s = time.perf_counter() - t0
    # calls: step 0 (eval before training), then after each training epoch (+ its eval)
    (t_a, s_a, _, _), (t_b, s_b, sps_b, _) = calls[-2], calls[-1]
    return {"part": "brax", "env": "brax_ant", "backend": backend, "envs": n_envs, "batch": batch,
            "minibatches": minibatches, "num_timesteps": num_timesteps, "shim": shim, "total_s": total_s,
            "steps_per_s": sps_b, "steps_per_s_incl_eval": (s_b - s_a) / (t_b - t_a),
            "eval_reward": calls[-1][3], "progress": calls}


# ------------------------------------------------------------------------ our part
def bench_ours(label, experiment, overrides, chunks, eps=None):
    """Time compiled chunks of our PPO as ``mipriv run`` runs them (one member; metrics fetched per chunk).

    Uses the runner interface of the experiment's algorithm: ``init(member)``, ``run_chunk(state, member)``,
    ``chunk`` (iterations per chunk) and ``env_steps_per_iteration``; one member from the runner's own
    ``stack_members`` (seed 0, the config's budget if it has one)."""
    import jax
    import numpy as np

    from mipriv.cli import _setup
    from mipriv.runner import MemberSpec, stack_members

    _, cfg, _, algo, _, _ = _setup(experiment, overrides)
    # eps given: the PID controller runs (dual_lr > 0 switches it on, as for a budgeted arm)
    members = stack_members([MemberSpec("bench", 0, [0.0], None if eps is None else [eps], None)], 1.0)
    init = jax.jit(jax.vmap(algo.init))
    run_chunk = jax.jit(jax.vmap(algo.run_chunk))
    t0 = time.perf_counter()
    state = init(members)
    compiled = run_chunk.lower(state, members).compile()
    lowered_s = time.perf_counter() - t0
    state, metrics, _ = compiled(state, members)  # warm-up chunk (first-touch allocations)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    t = time.perf_counter()
    for _ in range(chunks):
        state, metrics, _ = compiled(state, members)
        metrics = jax.device_get(metrics)
    jax.block_until_ready(state)
    train_s = time.perf_counter() - t
    per_iteration = getattr(algo, "env_steps_per_iteration", None) or int(cfg.ppo.num_envs) * int(cfg.ppo.unroll_length)
    steps = int(per_iteration) * int(algo.chunk) * chunks
    last = {k: float(np.mean(np.asarray(v)[..., -1])) for k, v in metrics.items()
            if k in ("return", "mi_batch", "mi_trunc", "lam", "grad_norm") and np.asarray(v).size}
    return {"part": "ours", "label": label, "overrides": overrides, "compile_s": compile_s, "lower_compile_s": lowered_s,
            "train_s": train_s, "env_steps": steps, "steps_per_s": steps / train_s, "last_metrics": last}


def bench_mi_parts(label, experiment, overrides, rs, repeats=5):
    """Where an MI-on iteration's time goes: each piece of ``MIPPO.update`` jitted and timed alone
    (median of ``repeats`` runs after a compile) on the experiment's own state, one member:
    the L-step collection, one minibatch's PPO-loss gradient, one minibatch's predictor-likelihood
    gradient (``mi.windows`` windows; ``mi.sequences`` episode prefixes with mi.context=episode)
    and one k-step MI unroll's gradient for each r in ``rs``.
    Per-iteration cost ~ collect + steps x (ppo + predictor) + unrolls x mi(r), to set beside the
    ``ours`` part's measured iteration (the pieces also pay the optimizer and the minibatch gathers)."""
    import jax
    import numpy as np

    from mipriv.cli import _setup
    from mipriv.runner import MemberSpec, stack_members

    _, cfg, _, algo, _, _ = _setup(experiment, overrides)
    members = stack_members([MemberSpec("bench", 0, [0.0], [0.01], None)], 1.0)
    member = jax.tree.map(lambda x: x[0], members)
    state = jax.jit(algo.init)(member)
    net, norm = state.policy_params["net"], state.policy_params["norm"]
    key = jax.random.PRNGKey(1)
    _, tr = jax.jit(algo.collect)(state.policy_params, state.critic_params, state.env_state, key)
    n_mb = algo.N // algo.M
    mb = jax.tree.map(lambda x: x[:, :n_mb], tr)
    starts = jax.tree.map(lambda x: x[:n_mb], state.env_state)
    adv = tr.reward[:, :n_mb]

    def timed(f, *a):
        """Compile, then the median of ``repeats`` runs (0: compile only), with XLA's own estimate of
        the program's flops and bytes accessed (``cost_analysis``)."""
        t0 = time.perf_counter()
        compiled = f.lower(*a).compile()
        compile_s = time.perf_counter() - t0
        cost = compiled.cost_analysis()
        cost = (cost[0] if isinstance(cost, (list, tuple)) else cost) or {}
        out = {"compile_s": compile_s, "gflops": float(cost.get("flops", float("nan"))) / 1e9,
               "gbytes": float(cost.get("bytes accessed", float("nan"))) / 1e9}
        if repeats:
            jax.block_until_ready(compiled(*a))
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                jax.block_until_ready(compiled(*a))
                ts.append(time.perf_counter() - t)
            out["median_ms"] = 1e3 * float(np.median(ts))
        return out

    row = {"part": "mi_parts", "label": label, "experiment": experiment, "overrides": overrides, "envs": algo.N, "unroll": algo.L,
           "minibatch_envs": n_mb, "steps_per_iteration": algo.epochs_per_batch * algo.M, "k": algo.k,
           "windows": algo.W, "every": algo.mi_every}
    row["collect"] = timed(jax.jit(algo.collect), state.policy_params, state.critic_params, state.env_state, key)
    row["ppo_grad"] = timed(jax.jit(jax.grad(lambda a, b: algo.ppo_loss(a, b, norm, mb, adv, adv)[0], argnums=(0, 1))),
                            net, state.critic_params)
    episodes = (starts, starts) if algo.context == "episode" else None  # (the end states' shapes are the same)
    stdz = algo.action_standardizer(state.action_norm)  # mi.standardize (None: off)
    row["predictor_grad"] = timed(jax.jit(jax.grad(lambda psi: algo.predictor_loss(psi, mb, key, episodes=episodes,
                                                                                   standardizer=stdz))),
                                  state.predictor_params)
    row["mi_grad"] = {}
    for r in rs:
        algo.r = int(r)  # read at trace time: a fresh jit per r
        row["mi_grad"][str(r)] = timed(jax.jit(jax.grad(lambda w: algo.mi_loss(w, norm, state.predictor_params, starts, key,
                                                                               stdz))), net)
    algo.r = int(cfg.mi.rollouts)
    print(json.dumps(row), flush=True)
    return row


def bench_compile(label, experiment, overrides):
    """Trace (lower) and XLA-compile times of one member's compiled chunk, without running it: the
    compile of the MI program is what dominates a short device call (see benchmarks/RESULTS.md)."""
    import jax

    from mipriv.cli import _setup
    from mipriv.runner import MemberSpec, stack_members

    _, cfg, _, algo, _, _ = _setup(experiment, overrides)
    members = stack_members([MemberSpec("bench", 0, [0.0], [0.01], None)], 1.0)
    t0 = time.perf_counter()
    state = jax.jit(jax.vmap(algo.init))(members)
    jax.block_until_ready(state)
    t1 = time.perf_counter()
    lowered = jax.jit(jax.vmap(algo.run_chunk)).lower(state, members)
    t2 = time.perf_counter()
    lowered.compile()
    t3 = time.perf_counter()
    return {"part": "compile", "label": label, "experiment": experiment, "overrides": overrides,
            "init_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2}


# ------------------------------------------------------------------------------ main
def ours_size(args) -> list:
    """The overrides that size our PPO (``--ours-size``) for the ours and mi_parts parts: the same
    samples per gradient step as brax.training, whose minibatch is batch x unroll 5 env steps."""
    minibatches = max(1, args.envs * args.ours_unroll // (args.batch * 5))
    return [o.format(envs=args.envs, unroll=args.ours_unroll, minibatches=minibatches)
            for o in args.ours_size.split(";") if o]


def main(argv=None):
    args = parse(argv)
    import jax

    from mipriv.envs.brax_compat import install_validate_model_shim

    install_validate_model_shim()  # Brax's own ant off MJX on MuJoCo >= 4.1 (every part may build it)

    parts = [p for p in args.parts.split(",") if p]
    backends = [b for b in args.backends.split(",") if b]
    info = {"jax": jax.__version__, "python": platform.python_version(),
            "devices": [str(d) for d in jax.devices()],
            "device_kind": jax.devices()[0].device_kind, "matmul_precision": str(jax.config.jax_default_matmul_precision)}
    try:
        import brax
        import mujoco

        info.update(brax=brax.__version__, mujoco=mujoco.__version__)
    except Exception as e:  # noqa: BLE001
        info["brax_import_error"] = repr(e)
    print(json.dumps(info), flush=True)
    rows = []

    def attempt(fn, *a):
        try:
            row = fn(*a)
        except Exception as e:  # noqa: BLE001 - a benchmark part that fails is reported, the rest still run
            traceback.print_exc()
            row = {"part": fn.__name__, "args": [str(x) for x in a], "error": f"{type(e).__name__}: {e}"[:500]}
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "progress"}), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"info": info, "rows": rows}, f, indent=1)

    for part in parts:  # in the order given
        if part == "env":
            for backend in backends:
                for name in args.env_names.split(","):
                    attempt(bench_env, name, backend, args.envs, args.env_steps)
        elif part == "grad":
            for backend in backends:
                for name in args.env_names.split(","):
                    for k in (int(x) for x in args.grad_k.split(",")):
                        attempt(bench_grad, name, backend, args.grad_envs, k)
        elif part == "brax":
            for backend in backends:
                attempt(bench_brax_ppo, backend, args.envs, args.batch, args.minibatches, args.brax_steps)
        elif part == "ours":
            from mipriv.experiments import get_experiment

            if not get_experiment("ant").implemented:
                print("ours: skipped (the ant experiment / our PPO is not implemented yet)", flush=True)
                continue
            base = ours_size(args) + [o for o in args.ours_overrides.split(";") if o]
            for variant in args.ours_variants.split("|"):
                label, _, mi = variant.partition(":")
                eps = None if label == "mi_off" else 0.01
                attempt(bench_ours, label, "ant", base + [o for o in mi.format(k=args.ours_mi_k).split(";") if o],
                        args.ours_chunks, eps)
        elif part == "mi_parts":
            base = ours_size(args)
            rs = [int(x) for x in args.parts_r.split(",") if x]
            for variant in args.parts_variants.split("|"):
                label, _, extra = variant.partition(":")
                over = [o for o in extra.format(k=args.ours_mi_k).split(";") if o]
                own = [o for o in over if o.startswith("r=")]  # "r=512,1024": this variant's own r list
                attempt(bench_mi_parts, label, args.parts_experiment, base + [o for o in over if not o.startswith("r=")],
                        [int(x) for x in own[-1][2:].split(",")] if own else rs, args.parts_repeats)
        elif part == "compile":
            base = [o for o in args.compile_base.split(";") if o]
            for variant in args.compile_variants.split("|"):
                label, _, extra = variant.partition(":")
                for experiment in args.compile_experiments.split(","):
                    attempt(bench_compile, label, experiment, base + [o for o in extra.split(";") if o])
        else:
            print(f"unknown part {part!r}", flush=True)

    print("\n| part | what | backend | env steps/s | notes |\n|---|---|---|---:|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['part']} | {r.get('args')} | | | ERROR {r['error'][:120]} |")
        elif r["part"] == "env":
            print(f"| env stepping | {r['env']} x{r['envs']} | {r['backend']} | {r['steps_per_s']:,.0f} | compile {r['compile_s']:.1f} s |")
        elif r["part"] == "brax":
            print(f"| brax.training PPO | ant x{r['envs']}, batch {r['batch']}, {r['minibatches']} mb | {r['backend']} | "
                  f"{r['steps_per_s']:,.0f} | incl. eval {r['steps_per_s_incl_eval']:,.0f}; {r['num_timesteps']:,} steps in {r['total_s']:.0f} s |")
        elif r["part"] == "compile":
            print(f"| compile {r['label']} | {r['experiment']} | | | trace {r['lower_s']:.0f} s, XLA compile {r['compile_s']:.0f} s |")
        elif r["part"] == "mi_parts":
            ms = lambda d: (f"{d['median_ms']:.1f}" if "median_ms" in d else "-") + f" ({d['gflops']:.3g} GF)"
            mi = ", ".join(f"r={r_}: {ms(d)}" for r_, d in r["mi_grad"].items())
            print(f"| MI pieces {r['label']} | {r['experiment']} x{r['envs']} | | | ms: collect {ms(r['collect'])}, ppo grad {ms(r['ppo_grad'])}, "
                  f"predictor grad {ms(r['predictor_grad'])} (x{r['steps_per_iteration']}), MI unroll grad {mi} |")
        elif r["part"] == "grad":
            print(f"| grad k={r['k']} | {r['env']} x{r['envs']} | {r['backend']} | | finite {r['finite']}, "
                  f"norm median {r['grad_norm_median']:.3g} max {r['grad_norm_max']:.3g}; compile {r['compile_s']:.1f} s, run {r['run_s']*1e3:.1f} ms |")
        else:
            print(f"| our PPO {r['label']} | ant | | {r['steps_per_s']:,.0f} | compile {r['compile_s']:.0f} s; {r['last_metrics']} |")
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    sys.exit(main())
