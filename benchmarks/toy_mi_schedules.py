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

  every1_w512 / every1_plr / every16_holdpid_w512  the training predictor given 8x the windows per likelihood
               step (``mi.windows`` 512 for 64) or a 3.3x faster step (``mi.predictor_lr`` 1e-2 for train.lr
               3e-3): each timestep's embedding sees ~W k / T positions a step, 5x fewer at T = 40 than at 8
  episode / episode_pkl / every16_holdpid_episode_pkl  ``mi.context=episode``: the training predictor reads
               the whole action prefix a_{1:t}, not k-action windows (with ``mi.term=posterior_kl`` for _pkl);
               the last is the ant GPU recipe's schedule with it (session 52)
  every1_std / every16_holdpid_std / episode_std / episode_pkl_std / every16_holdpid_episode_pkl_std
               ``mi.standardize``: the training predictor (so the MI term and
               the constraint) reads each a_t standardised per timestep with running batch statistics, as
               ``--standardize`` has the fresh one read them (session 53)
  every16_holdpid_episode  the ant's GPU schedule with the prefix predictor on raw actions (likelihood term)
  *_std_pt     the same with ``mi.pre_tanh``: the training predictor reads atanh(a), so the MI gradient does not
               vanish where the policy's tanh is flat (session 53)
  *_kl         the same with ``ppo.target_kl=0.1`` (each iteration's policy change capped; the ant's session 54
               warm-start recipe is every16_holdpid_episode_std_pt_kl with ``--init-blind``)
  *_mean       the same with ``mi.scale_grad=false``: the MI term's gradient through the policy's mean only, so
               that it cannot hide u by noisier actions (session 56; the table's entropy column shows which)
  *_blindctl   the MI-noise control: the schedule on a policy that never sees u (``env.observe_u=false``, the MI
               term on): its MI is 0 by construction, so what it loses is the MI gradient's cost apart from privacy
  *_blindctl_pkl / *_blindctl_r4  the control scored with ``mi.term=posterior_kl`` (its gradient does not read
               the sampled u) / with 4x the rollouts (``mi.rollouts`` 128: the likelihood score's u-noise halved)
  *_kl_r4 / *_kl_r4_plr  the recipe itself with 4x the rollouts, and with a 3.3x faster training predictor as well

Each schedule is one compiled program over the seeds (vmapped members); after training, a FRESH
predictor on held-out episodes measures the full-trajectory MI (as `mipriv run` evaluates), and the
training predictor reads the same episodes (what the constraint saw: k-action windows, or the prefix).
Prints a table; ``--out`` writes the numbers as JSON. CPU: about 1 min per schedule at the default sizes.

    python benchmarks/toy_mi_schedules.py --seeds 4 --iterations 120

``--horizon`` / ``--k``: the episode length and the MI term's truncation k (default 8 / 4). The turning
ant is T = 100 with k = 10; a longer toy episode (``--horizon 40 --k 4``) asks the same question the
ant's sessions 51-52 ask: does holding I over k-action windows hold it over the whole trajectory?
``--catchup N`` (window-context schedules): after training, the policy frozen, the training predictor
takes N more likelihood steps on fresh batches (``--catchup-windows`` each) and reads the same evaluation
episodes again: how far behind the policy the adversary was when training stopped.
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
    "every1_w512": {"mi.every": 1, "mi.windows": 512},
    "every1_plr": {"mi.every": 1, "mi.predictor_lr": 1e-2},
    "every16_holdpid_w512": {"mi.every": 16, "mi.hold": True, "mi.hold_pid": True, "mi.windows": 512},
    "episode": {"mi.every": 1, "mi.context": "episode"},
    "episode_pkl": {"mi.every": 1, "mi.context": "episode", "mi.term": "posterior_kl"},
    "every16_holdpid_episode_pkl": {"mi.every": 16, "mi.hold": True, "mi.hold_pid": True, "mi.context": "episode",
                                    "mi.term": "posterior_kl"},
}
# session 53's input maps (mi.standardize, then mi.pre_tanh as well) on the schedules above, and session 54's KL guard
STD, PT = {"mi.standardize": True}, {"mi.pre_tanh": True}
for base in ("every1", "every16_holdpid", "episode", "episode_pkl", "every16_holdpid_episode_pkl"):
    SCHEDULES[f"{base}_std"] = {**SCHEDULES[base], **STD}
SCHEDULES["every16_holdpid_episode"] = {"mi.every": 16, "mi.hold": True, "mi.hold_pid": True, "mi.context": "episode"}
for base in ("every1", "episode", "episode_pkl"):
    SCHEDULES[f"{base}_std_pt"] = {**SCHEDULES[f"{base}_std"], **PT}
SCHEDULES["every16_holdpid_episode_std_pt"] = {**SCHEDULES["every16_holdpid_episode"], **STD, **PT}
SCHEDULES["every16_holdpid_episode_std_pt_kl"] = {**SCHEDULES["every16_holdpid_episode_std_pt"], "ppo.target_kl": 0.1}
SCHEDULES["unconstrained_kl"] = {**SCHEDULES["unconstrained"], "ppo.target_kl": 0.1}
# session 56's mi.scale_grad=false: the MI gradient through the policy's mean only (the constrained ant raised its
# entropy: privacy partly bought with noisier actions)
for base in ("every1", "every16_holdpid_episode_std_pt_kl"):
    SCHEDULES[f"{base}_mean"] = {**SCHEDULES[base], "mi.scale_grad": False}
# session 57's MI-noise control: the same schedule on a u-blind policy (env.observe_u=false), the MI term on. Its
# I(a; u) is 0 by construction, so what it loses against the blind policy trained as long is what the MI term's
# gradient costs apart from hiding u (with --init-blind it starts from the blind policy, as the others do)
SCHEDULES["every16_holdpid_episode_std_pt_kl_blindctl"] = {**SCHEDULES["every16_holdpid_episode_std_pt_kl"],
                                                         "env.observe_u": False}
# session 58: the same control scored with posterior_kl (no sampled u in its gradient), and with 4x the rollouts
# (the likelihood score's u-noise halved, its mean push unchanged): which part of the control's cost is the noise
SCHEDULES["every16_holdpid_episode_std_pt_kl_blindctl_pkl"] = {**SCHEDULES["every16_holdpid_episode_std_pt_kl_blindctl"],
                                                             "mi.term": "posterior_kl"}
SCHEDULES["every16_holdpid_episode_std_pt_kl_blindctl_r4"] = {**SCHEDULES["every16_holdpid_episode_std_pt_kl_blindctl"],
                                                            "mi.rollouts": 128}
# session 59: on the ant, 4x the rollouts nearly removed the control's cost but let the kl recipe leak past its training
# predictor (full MI 0.059 / 0.021 on seeds 0 / 1, against 0.012 at 1x): the recipe itself with 4x the rollouts, and
# with the training predictor's step 3.3x faster as well (mi.predictor_lr: can the adversary keep up with the cleaner push?)
SCHEDULES["every16_holdpid_episode_std_pt_kl_r4"] = {**SCHEDULES["every16_holdpid_episode_std_pt_kl"], "mi.rollouts": 128}
SCHEDULES["every16_holdpid_episode_std_pt_kl_r4_plr"] = {**SCHEDULES["every16_holdpid_episode_std_pt_kl_r4"],
                                                        "mi.predictor_lr": 1e-2}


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
    p.add_argument("--lam0", type=float, default=0.0, help="lambda at the start (the PID moves it from there)")
    p.add_argument("--standardize", action="store_true", help="the fresh predictor reads standardised actions "
                   "(mi.eval_standardize: near tanh saturation the raw fit can miss most of the MI)")
    p.add_argument("--horizon", type=int, default=8, help="episode length T (the ant's: 100)")
    p.add_argument("--k", type=int, default=4, help="the MI term's truncation k (the ant's: 10)")
    p.add_argument("--episodes", type=int, default=512, help="evaluation episodes (half fit the fresh predictor)")
    p.add_argument("--schedules", default=",".join(SCHEDULES))
    p.add_argument("--catchup", type=int, default=0, help="then, the policy frozen, this many more likelihood "
                   "steps of the training predictor on fresh batches (window-context schedules), and its reading again")
    p.add_argument("--catchup-windows", type=int, default=0, help="windows per catch-up step (0: mi.windows)")
    p.add_argument("--init-blind", type=int, default=0, help="first train a u-blind policy (env.observe_u=false, MI "
                   "off) this many iterations per seed and start every schedule from it (train.init_from's warm "
                   "start: it acts exactly as the blind policy, MI 0, until training moves its u weights); adds the "
                   "rows blind_N (the start) and blind_N+I (the blind policy trained on as long as the schedules)")
    p.add_argument("--grad-halves", action="store_true", help="mi.grad_halves on every MI schedule: each unroll as two "
                   "half-batch unrolls, and the cosine between their MI gradients in the table (the gradient's signal "
                   "against its noise; needs mi.rollouts = 32 even, as here)")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    if args.iterations % 2:
        raise SystemExit("--iterations must be even (every16_pe8 unrolls on every 2nd iteration)")
    unknown = [s for s in args.schedules.split(",") if s not in SCHEDULES]
    if unknown:
        raise SystemExit(f"--schedules: unknown {', '.join(unknown)} (use {', '.join(SCHEDULES)})")
    if args.init_blind < 0 or args.init_blind % 2:
        raise SystemExit("--init-blind must be an even number >= 0 of iterations")
    if not 1 <= args.k <= args.horizon or args.episodes < 4 or args.episodes % 2:
        raise SystemExit("need 1 <= --k <= --horizon and an even --episodes >= 4")

    sys.path.insert(0, ROOT)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mipriv.algorithms.mi_ppo import MIPPO
    from mipriv.algorithms.score_pg import Member
    from mipriv.envs.robotics import EpisodeEnv
    from mipriv.envs.toy_turning import ToyTurning, toy_config

    T = args.horizon
    base = {"train.epochs": args.iterations, "train.log_every": args.iterations, "ppo.num_envs": 64,
            "ppo.unroll_length": 8, "ppo.num_minibatches": 4, "mi.k": args.k, "mi.rollouts": 32, "mi.windows": 64,
            "mi.d_model": 16, "mi.eval_steps": 200, "mi.eval_d_model": 16, "eval.episodes": args.episodes,
            "env.horizon": T, "mi.eval_standardize": bool(args.standardize), "mi.grad_halves": bool(args.grad_halves)}
    members = jax.tree.map(lambda *x: jnp.stack(x), *[
        Member(key=jax.random.PRNGKey(100 + s), lam0=jnp.full((T,), args.lam0), eps=jnp.full((T,), args.eps),
               dual_lr=jnp.asarray(1.0)) for s in range(args.seeds)])
    rows = []

    def catch_up(algo, state, key, steps: int, windows: int):
        """The training predictor trained ``steps`` more likelihood steps (its own optimizer, Adam at
        mi.predictor_lr or train.lr) on fresh batches of the FROZEN final policy: how far behind the
        policy the adversary of Algorithm 3 was when training stopped."""
        import optax

        cfg = algo.cfg
        tx = optax.adam(float(cfg.mi.predictor_lr or cfg.train.lr))

        def body(carry, k):
            psi, opt, es = carry
            k_roll, k_fit = jax.random.split(k)
            es, mb = algo.collect(state.policy_params, state.critic_params, es, k_roll)
            grads = jax.grad(lambda q: algo.predictor_loss(q, mb, k_fit, windows=windows or None,
                                                           standardizer=stdz))(psi)
            updates, opt = tx.update(grads, opt, psi)
            return (optax.apply_updates(psi, updates), opt, es), None

        psi0 = state.predictor_params
        stdz = algo.action_standardizer(state.action_norm)  # mi.standardize: the final statistics, held
        (psi, _, _), _ = jax.lax.scan(body, (psi0, tx.init(psi0), state.env_state), jax.random.split(key, steps))
        return psi
    def blind_algo(iterations: int):
        over = {"mi.enabled": False, "env.observe_u": False, "train.epochs": iterations, "train.log_every": iterations}
        return MIPPO(EpisodeEnv(ToyTurning(observe_u=False), T), toy_config(**{**base, **over})), over

    def train(algo, start=None):
        """(state, metrics, seconds) of ``algo`` trained from its init, or from the u-blind ``start``'s
        policy and value networks (--init-blind: it starts acting exactly as the blind policy)."""
        t0 = time.perf_counter()
        state = jax.jit(jax.vmap(algo.init))(members)
        if start is not None:
            started = jax.vmap(lambda pp, cp: algo.warm_start({"policy_params": pp, "critic_params": cp}, False))(
                start.policy_params, start.critic_params)
            state = state.replace(**started)
        state, metrics, _ = jax.jit(jax.vmap(algo.run_chunk))(state, members)
        jax.block_until_ready(state)
        return state, metrics, time.perf_counter() - t0

    # (row name, algo, its overrides, its training already done or None)
    jobs = [(name, MIPPO(EpisodeEnv(ToyTurning(observe_u=SCHEDULES[name].get("env.observe_u", True)), T),
                         toy_config(**{**base, **SCHEDULES[name]})), SCHEDULES[name], None)
            for name in args.schedules.split(",")]
    blind_start = None
    if args.init_blind:  # a u-blind reference row each (MI 0 by construction); the first is the schedules' start
        source, over = blind_algo(args.init_blind)
        trained = train(source)
        blind_start = trained[0]
        jobs = [(f"blind_{args.init_blind}", source, over, trained),
                (f"blind_{args.init_blind + args.iterations}", *blind_algo(args.init_blind + args.iterations), None)] + jobs
    for name, algo, overrides, trained in jobs:
        reference = name.startswith("blind_")  # the blind rows train from their own init, the schedules from the start
        state, metrics, train_s = trained or train(algo, None if reference else blind_start)
        ev = jax.jit(jax.vmap(lambda prm, k: algo.evaluate(prm, k, args.episodes, 64)))(
            jax.vmap(algo.eval_params)(state), members.key)
        mi = np.asarray(ev["mi_per_t"]).mean(1)  # full-trajectory MI per seed, mean over t
        # the training predictor's reading of the same held-out episodes (None with the MI term off)
        seen = ev.get("mi_per_t_training_predictor")
        caught = None
        if args.catchup and seen is not None and algo.context == "window":
            psi = jax.jit(jax.vmap(lambda st, k: catch_up(algo, st, k, args.catchup, args.catchup_windows)))(
                state, jax.vmap(lambda k: jax.random.fold_in(k, 1))(members.key))
            psi = jax.vmap(lambda q, st: algo.eval_params(st.replace(predictor_params=q))["predictor"])(psi, state)
            ev2 = jax.jit(jax.vmap(lambda prm, k: algo.evaluate(prm, k, args.episodes, 64)))(
                {**state.policy_params, "predictor": psi}, members.key)  # the same evaluation episodes
            caught = np.asarray(ev2["mi_per_t_training_predictor"])
        ret = np.asarray(ev["return_mean"])
        x = np.asarray(ev["trajectories"]["x"])[:, :, -1]
        u = np.asarray(ev["trajectories"]["u"])[:, :, 0]
        gap = [float(np.linalg.norm(x[m][u[m] == 0].mean(0) - x[m][u[m] == 1].mean(0))) for m in range(args.seeds)]
        a = np.asarray(ev["trajectories"]["a"])  # [seeds, episodes, T, A] tanh actions
        slope = (1.0 - a**2).reshape(args.seeds, -1).mean(1)  # the tanh squashing's mean slope d a / d pre-tanh
        row = {"schedule": name, "overrides": overrides, "init_blind": args.init_blind, "seeds": args.seeds, "iterations": algo.epochs,
               "eps": args.eps, "lam0": args.lam0, "standardize": bool(args.standardize), "horizon": T, "k": args.k, "episodes": args.episodes, "full_mi": mi.tolist(),
               "training_predictor_mi": None if seen is None else np.asarray(seen).mean(1).tolist(),
               # per t, mean over seeds: where in the episode u leaks (fresh) and what the training predictor saw
               "full_mi_per_t": np.asarray(ev["mi_per_t"]).mean(0).tolist(),
               "training_predictor_mi_per_t": None if seen is None else np.asarray(seen).mean(0).tolist(),
               "catchup_steps": args.catchup if caught is not None else 0,
               "training_predictor_mi_after_catchup": None if caught is None else caught.mean(1).tolist(),
               "training_predictor_mi_per_t_after_catchup": None if caught is None else caught.mean(0).tolist(), "return": ret.tolist(), "end_gap_by_u": gap,
               "lam_final": np.asarray(state.lagrange.lam).tolist(),
               # mean 1 - a^2 of the evaluation actions: near 0, the policy sits where tanh is flat and the
               # pathwise MI gradient through its actions vanishes whatever the predictor says
               "tanh_slope": slope.tolist(),
               "mi_batch_last10": np.asarray(metrics["mi_batch"])[:, -10:].mean(1).tolist(),
               # the policy's (pre-tanh Gaussian) entropy: constrained policies raise it to blur u (session 56)
               "entropy_last10": np.asarray(metrics["entropy"])[:, -10:].mean(1).tolist(),
               # |d I / d phi| of the unrolls (with an unroll every 2nd iteration, the held one's repeated
               # between) and the training predictor's NLL on its likelihood steps: a saturated, confident
               # predictor has an NLL near 0 and a small gradient (None with the MI term off)
               "mi_grad_norm_last10": last10(metrics, "mi_grad_norm", overrides),
               "loss_predictor_last10": last10(metrics, "loss_predictor", overrides),
               # --grad-halves: the cosine between each unroll's two half-batch MI gradients (0: all noise)
               "mi_grad_cos_last10": last10(metrics, "mi_grad_cos", overrides) if "mi_grad_cos" in metrics else None,
               "compile_and_train_s": train_s}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"jax": jax.__version__, "rows": rows}, f, indent=1)

    f3 = lambda v: f"{np.mean(v):.3f} ± {np.std(v):.3f}"
    print(f"\ntoy turning task, T = {T}, k = {args.k}, eps = {args.eps}, PID lambda, {args.iterations} iterations x 8 "
          f"gradient steps, {args.seeds} seeds, {args.episodes} evaluation episodes (mean ± std over seeds)\n")
    print("| schedule | full-trajectory MI (fresh predictor) | worst seed | training predictor's reading "
          "| return | path ends apart by u | final lambda "
          "| training reading, last 10 it. | \\|d I / d phi\\|, last 10 it. | predictor NLL, last 10 it. "
          "| policy entropy, last 10 it. | half-batch MI-gradient cosine, last 10 it. |\n"
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    opt = lambda v: "-" if v is None else f3(v)
    for r in rows:
        print(f"| {r['schedule']} | {f3(r['full_mi'])} | {max(r['full_mi']):.3f} | {opt(r['training_predictor_mi'])} | "
              f"{f3(r['return'])} | "
              f"{f3(r['end_gap_by_u'])} | {f3(r['lam_final'])} | {f3(r['mi_batch_last10'])} | "
              f"{opt(r['mi_grad_norm_last10'])} | {opt(r['loss_predictor_last10'])} | {f3(r['entropy_last10'])} | "
              f"{opt(r['mi_grad_cos_last10'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
