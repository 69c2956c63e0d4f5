"""PPO with the reparameterised truncated MI term and a PID Lagrangian (paper Algorithms 3 and 4).

PureJaxRL-shaped: one iteration rolls ``ppo.num_envs`` vmapped envs (auto-reset, u redrawn per
episode, see mipriv.envs.robotics.EpisodeEnv) for ``ppo.unroll_length`` steps in a ``lax.scan``,
computes GAE, then runs ``ppo.update_epochs`` passes over ``ppo.num_minibatches`` minibatches of
env rows. Each gradient step (Algorithm 3's inner loop) minimises

    L = L_PPO(phi, value) + lambda * I(phi; stop-grad psi) + L_psi(psi)

with L_PPO the clipped surrogate + value loss - entropy bonus, I the truncated MI of k-step
differentiable rollouts from r start states of the minibatch (mipriv.estimators.reparameterized;
one start state per env and unroll is kept, not every physics state), and L_psi the predictor's
negative log-likelihood on (a_{t-k:t}, u) windows of the minibatch (with dropout ``mi.dropout``,
0.1 as in the paper; the MI term scores with the deterministic predictor). One AdamW (weight decay,
global-norm clipping) steps all three parameter sets, as in the paper (with ``mi.enabled=false``
only the policy and value: the untrained predictor is left out of the optimizer; ``mi.max_grad_norm``
also clips d I / d phi alone, before lambda scales it, and ``mi.predictor_lr`` scales the predictor's
AdamW update to its own step size; neither is in the paper). After each step
the PID controller (mipriv.lagrange.pid_update, Algorithm 4) moves lambda to hold I under eps; arms with
a fixed multiplier (dual_lr = 0, e.g. the unconstrained one) keep lambda = lam0.

GPU schedules (not Algorithm 3 verbatim; the k-step reverse-mode unroll is sequential and
latency-bound): ``mi.every = n`` runs the unroll (and the PID step) on every n-th gradient step
only; ``mi.hold`` then adds that step's d I / d phi, times the current lambda, on the n - 1 steps
after it as well (a gradient at most n steps stale, as PPO's samples are), so the constraint acts on
every step at the unroll cost of 1/n of them. The PID steps on the unroll's step only, so its
integral gains 1/n as fast per gradient step as Algorithm 4's; ``mi.hold_pid`` also runs Algorithm 4
after each held step with the held measurement (the integral then gains n x (I - eps) per unroll).
``mi.predictor_every = m`` (m divides n) takes the predictor's likelihood step on every m-th
gradient step only (those of the unrolls among them), each on m x ``mi.windows`` windows of the
whole iteration's batch: as many windows per iteration in 1/m as many small, latency-bound
transformer steps. (On the steps between, the predictor's gradient is zero but the shared AdamW
still moves it by its decaying first moment and weight decay, like a held gradient; its parameters
are not frozen there.) ``mi.every`` may also be a multiple q of the gradient steps per iteration:
the unroll (and the PID step; ``mi.hold_pid`` adds the held ones) then runs on the first step of
every q-th iteration only (``run_chunk`` alternates ``update(..., unroll=True)`` with q - 1
``unroll=False`` iterations), and ``mi.hold`` carries its d I / d phi over the iterations between in
``TrainState.mi_held`` (at most q iterations stale); their metrics repeat the last unroll's MI.

What the training predictor reads (not in the paper; off by default): ``mi.pre_tanh`` feeds it atanh(a),
the pre-tanh action, so that d I / d phi is not damped by tanh's slope where the policy saturates; and
``mi.standardize`` feeds it each (pre-tanh) action standardised per timestep and dimension by running
statistics of the training batches (``TrainState.action_norm``, moved once per iteration before its
gradient steps), so that u-dependent differences far below the actions' scale are visible to it. Both are
invertible maps of each a_t (pre_tanh up to its clip at |a| = 1 - 1e-6, atanh 7.25, and float32's rounding
of tanh near 1, which quantises the rebuilt pre-tanh value by up to ~1e-3 at x = 5 and ~0.07 at x = 7): the MI
they constrain is the same. The statistics are saved with the
predictor (``eval_params``), so its reading of evaluation episodes applies them too.

The policy is a tanh-squashed Gaussian (Brax's default; softplus scale + 1e-3). The PPO ratio
uses the Gaussian log-density of the pre-tanh sample (the tanh Jacobian does not depend on phi
and cancels), the entropy bonus the Gaussian entropy. Observations are normalised by running
statistics (updated once per iteration from its batch, as Brax does); they live in
``policy_params["norm"]`` so that ``evaluate`` needs nothing but the policy parameters.
Time-limit ends bootstrap with the value of the last observation; falls (the ant's ``done``)
do not.

Interfaces as :class:`mipriv.algorithms.score_pg.ScorePG`: ``init(member)``,
``run_chunk(state, member) -> (state, metrics, {})`` and ``evaluate(policy_params, key,
episodes, keep)``, so ``mipriv run/sweep``, checkpoints and resume work unchanged.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import flax.linen as nn
import flax.struct as struct
import jax
import jax.numpy as jnp
import jaxlib
import optax

from mipriv.algorithms.score_pg import global_norm, scan_iterations
from mipriv.config import check_grad_halves
from mipriv.errors import UserError
from mipriv.estimators.predictor import (CausalTransformerPredictor, FittedPredictor, fit_predictor, heldout_mi,
                                        init_position_stats, predictor_nll, reading_mi_per_t, standardized_at,
                                        stats_standardizer, update_position_stats)
from mipriv.estimators.reparameterized import truncated_mi_curve, truncated_mi_term, with_prefix
from mipriv.lagrange import PIDState, init_pid, pid_hold, pid_update

LOG_2PI = float(jnp.log(2 * jnp.pi))
PRE_TANH_CLIP = 1.0 - 1e-6  # mi.pre_tanh: |a| clipped here before atanh (atanh 7.25)


class SwishMLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for w in self.hidden:
            x = nn.swish(nn.Dense(w)(x))
        return nn.Dense(self.out)(x)


@struct.dataclass
class TrainState:
    policy_params: dict  # {"net": flax params, "norm": {"mean", "var", "count"}}
    critic_params: dict
    predictor_params: dict
    opt_state: Any
    lagrange: PIDState  # scalar fields: lambda of the one constraint (1/T) sum_t I(a_{t-k:t}; u_t) <= eps
    env_state: Any  # EpisodeState [num_envs]
    key: jax.Array
    iteration: jax.Array
    # the last unroll's d I / d phi (policy-net shaped) and {"mi", "grad_norm"}: held across the
    # iterations between unrolls when mi.every exceeds the gradient steps per iteration
    mi_held: Any
    mi_last: dict
    # mi.standardize: the running per-(timestep, dim) action statistics the training predictor reads
    # its actions standardised by ({"mean", "var"} [T, A], "count"; mipriv.estimators.predictor)
    action_norm: dict


class Transition(NamedTuple):
    obs: jax.Array  # [L, N, O] raw observation
    raw: jax.Array  # [L, N, A] pre-tanh action
    action: jax.Array  # [L, N, A] tanh action (what the env and the predictor see)
    logp: jax.Array  # [L, N]
    value: jax.Array  # [L, N]
    reward: jax.Array  # [L, N] (unscaled)
    value_final: jax.Array  # [L, N] value of the pre-reset next observation (truncation bootstrap)
    terminal: jax.Array
    truncated: jax.Array
    done: jax.Array
    u: jax.Array  # int [L, N]
    t: jax.Array  # int [L, N]


class EvalBatch(NamedTuple):
    """Fresh episodes for ``mipriv audit`` (its continuous-observation path)."""

    actions: jax.Array  # float [n, T, A]
    u: jax.Array  # int [n, T]
    x: jax.Array  # float [n, T, P] positions (ant torso xy; pusher balls and fingertip xy)


def init_norm(size: int) -> dict:
    return {"mean": jnp.zeros((size,)), "var": jnp.ones((size,)), "count": jnp.zeros(())}


def update_norm(norm: dict, x) -> dict:
    """Merge a batch x [..., O] into running mean/variance (parallel Welford)."""
    x = x.reshape(-1, x.shape[-1])
    n = jnp.float32(x.shape[0])
    m, v = jnp.mean(x, 0), jnp.var(x, 0)
    total = norm["count"] + n
    delta = m - norm["mean"]
    mean = norm["mean"] + delta * n / total
    var = (norm["var"] * norm["count"] + v * n + delta**2 * norm["count"] * n / total) / total
    return {"mean": mean, "var": var, "count": total}


def normalize(norm: dict, x, enabled: bool = True):
    if not enabled:
        return x
    return jnp.clip((x - norm["mean"]) / jnp.sqrt(norm["var"] + 1e-6), -10.0, 10.0)


def approx_kl(log_ratio):
    """The k3 estimate mean((r - 1) - log r) of KL(behaviour || pi) from log r = log pi - log behaviour
    at actions the behaviour policy drew (non-negative per sample; used by ``ppo.target_kl``)."""
    return jnp.mean(jnp.expm1(log_ratio) - log_ratio)


def learning_rate(lr: float, lr_final: float | None, total_steps: int):
    """AdamW's step size: ``lr`` throughout (``ppo.lr_final`` null, Brax's PPO), else linear from ``lr``
    at the first gradient step to ``lr_final`` at the last of ``total_steps`` and constant after. The
    count is the optimizer state's (checkpointed: a resumed run goes on along the line), which a
    step left out (``ppo.target_kl``, a non-finite gradient) does not advance."""
    if lr_final is None:
        return float(lr)
    return optax.linear_schedule(float(lr), float(lr_final), max(1, total_steps - 1))


def scale_updates_of(tx: optax.GradientTransformation, name: str, factor: float) -> optax.GradientTransformation:
    """``tx`` with the updates of the parameter set ``name`` (a key of the update dict) times ``factor``,
    i.e. that set steps at ``factor`` x the rate, weight decay included (``mi.predictor_lr``). The state
    is ``tx``'s own, so checkpoints made without it restore; a dict without ``name`` passes unchanged."""

    def update(updates, state, params=None):
        updates, state = tx.update(updates, state, params)
        if name in updates:
            updates = {**updates, name: jax.tree.map(lambda u: u * factor, updates[name])}
        return updates, state

    return optax.GradientTransformation(tx.init, update)


def gae(tr: Transition, last_value, gamma: float, lam: float, scale: float):
    """Generalised advantage estimates and value targets, float [L, N] each."""
    reward = tr.reward * scale + gamma * tr.truncated * tr.value_final  # time limit: bootstrap once

    def back(carry, x):
        adv_next, v_next = carry
        r, v, d = x
        delta = r + gamma * (1.0 - d) * v_next - v
        adv = delta + gamma * lam * (1.0 - d) * adv_next
        return (adv, v), adv

    _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), (reward, tr.value, tr.done), reverse=True)
    return adv, adv + tr.value


# envs per XLA:CPU program below the stall that jaxlib 0.10's batched LAPACK kernels cause (they block
# XLA's intra-op pool; programs stepping >= 512 MJX multi-pusher envs stopped with every thread idle;
# mipriv/envs/mjx_compat.py, benchmarks/RESULTS.md sessions 9, 15 and 17). Only needed where neither
# cure of mjx_compat is in place (lapack_stall_possible).
CPU_SAFE_ENVS = 256


def lapack_stall_possible(env_cfg) -> bool:
    """True where MJX's physics can still deadlock in jaxlib's LAPACK kernels: MJX on a CPU with jaxlib
    < 0.11, neither the sliced lowering (mjx_compat.install_lapack_slicing) nor env.inline_cholesky."""
    if getattr(env_cfg, "backend", None) != "mjx":
        return False
    from mipriv.envs.mjx_compat import lapack_stall_possible as stall_possible  # needs mujoco

    return stall_possible(getattr(env_cfg, "inline_cholesky", None))


def eval_chunk(chunk, env_cfg=None) -> int:
    """Envs per slice of the evaluation episodes (``eval.chunk``; 0 = one program for all of them).

    null picks :data:`CPU_SAFE_ENVS` where :func:`lapack_stall_possible`, else one program."""
    if chunk is None:
        return CPU_SAFE_ENVS if env_cfg is not None and lapack_stall_possible(env_cfg) else 0
    return int(chunk)


def cpu_stall_warning(cfg) -> str | None:
    """The warning before training a multi-pusher with more than :data:`CPU_SAFE_ENVS` envs per member
    where :func:`lapack_stall_possible`: such programs of 512 envs stalled after 0-3 iterations in 7 of
    9 runs (session 15; the cause, session 17: jaxlib 0.10's batched Cholesky blocking XLA's pool)."""
    n = int(cfg.ppo.num_envs)
    if not (cfg.env.kind == "pusher" and n > CPU_SAFE_ENVS and lapack_stall_possible(cfg.env)):
        return None
    return (f"ppo.num_envs={n} multi-pusher envs on MJX on a CPU with env.inline_cholesky=false: jaxlib "
            f"{jaxlib.__version__}'s batched LAPACK kernels deadlock XLA:CPU's thread pool in programs of "
            f"512 or more (every thread idle, no error) and this jax's lowerings could not be sliced; set "
            f"env.inline_cholesky=true or use ppo.num_envs<={CPU_SAFE_ENVS}")


class MIPPO:
    """Algorithm 3 (reparameterised MI-constrained PPO) for an EpisodeEnv (mipriv.envs.robotics)."""

    # TrainState fields whose leaves carry the env axis first (per member): the runner's
    # `parallel=data` splits them over devices and replicates the rest
    data_parallel_fields = ("env_state",)
    # fields added after checkpoints of earlier versions were written: a resume from one of those
    # starts them from their initial values (mipriv.runner.missing_late_fields)
    late_fields = ("mi_held", "mi_last", "action_norm")
    METHOD = "ours (PPO + reparameterised truncated MI term, PID lambda; Algorithms 3-4)"
    MI_QUANTITY = "mean I(a_1:t;u_t)"  # full-trajectory MI from a fresh held-out predictor

    def __init__(self, env, cfg):
        p, m = cfg.ppo, cfg.mi
        # mi.context=episode: the training predictor reads the episode's whole action prefix, which
        # the env states then record
        self.context = str(m.context) if m.enabled else "window"
        self.env = env.with_history() if self.context == "episode" else env  # EpisodeEnv
        self.cfg = cfg
        self.T = int(env.horizon)
        self.A = int(env.action_size)
        self.O = int(env.obs_size)
        self.num_u = int(env.num_u)
        self.N = int(p.num_envs)
        self.L = int(p.unroll_length)
        self.M = int(p.num_minibatches)
        self.epochs_per_batch = int(p.update_epochs)
        self.env_steps_per_iteration = self.N * self.L
        self.epochs = int(cfg.train.epochs)
        self.chunk = int(cfg.train.log_every)
        self.eval_chunk = eval_chunk(cfg.eval.chunk, cfg.env)
        self.use_norm = bool(p.normalize_obs)
        self.mi_on = bool(m.enabled)
        self.k = int(m.k)
        self.r = int(m.rollouts)
        self.W = int(m.windows)
        self.S = None if m.sequences is None else int(m.sequences)  # mi.context=episode's prefixes per step
        self.term = str(m.term)  # the MI term's per-step score (mi_scores)
        self.grad_temperature = float(m.grad_temperature)  # its gradient's predictor temperature (1: Algorithm 3)
        self.standardize = bool(m.standardize) and self.mi_on  # the training predictor reads standardised actions
        self.standardize_momentum = float(m.standardize_momentum)
        self.pre_tanh = bool(m.pre_tanh) and self.mi_on  # the training predictor reads atanh(a)
        self.scale_grad = bool(m.scale_grad)  # the MI term's gradient reaches the policy's scale (Algorithm 3)
        check_grad_halves(m)  # (validate_robotics says so first for mipriv run / sweep)
        self.grad_halves = bool(m.grad_halves) and self.mi_on  # two half-batch MI gradients, their cosine logged
        self.mi_every = int(m.every)
        self.mi_hold = bool(m.hold)
        self.mi_hold_pid = bool(m.hold_pid)
        self.psi_every = int(m.predictor_every)
        self.steps_per_iteration = self.epochs_per_batch * self.M
        # mi.every > gradient steps per iteration: one unroll per `mi_cycle` iterations (1 otherwise)
        self.mi_cycle = max(1, self.mi_every // self.steps_per_iteration) if self.mi_on else 1
        self.mi_remat = bool(m.remat)
        self.grad_norm_ks = [int(k) for k in m.grad_norm_ks]
        self.policy_net = SwishMLP(tuple(p.hidden), 2 * self.A)
        self.value_net = SwishMLP(tuple(p.critic_hidden), 1)
        self.predictor = CausalTransformerPredictor(num_u=self.num_u, horizon=self.T, d_model=int(m.d_model),
                                                    num_heads=int(m.num_heads), num_layers=int(m.num_layers),
                                                    dropout=float(m.dropout), precision=m.predictor_precision)
        self.tx = optax.chain(optax.clip_by_global_norm(p.max_grad_norm),
                              optax.adamw(learning_rate(cfg.train.lr, p.lr_final, self.epochs * self.steps_per_iteration),
                                          weight_decay=p.weight_decay))
        if m.predictor_lr is not None:  # the predictor's own step size: its update times predictor_lr / train.lr
            self.tx = scale_updates_of(self.tx, "predictor", float(m.predictor_lr) / float(cfg.train.lr))

    def optimized(self, tree: dict) -> dict:
        """The parameter sets (``{"policy", "value", "predictor"}``) that the AdamW steps: all three,
        or without the predictor when the MI term is off (it would only be weight-decayed there)."""
        return tree if self.mi_on else {k: tree[k] for k in ("policy", "value")}

    # ------------------------------------------------------------------ policy
    def dist(self, net, norm, obs):
        """(loc, scale) float [..., A] of the pre-tanh Gaussian at raw observations ``obs``."""
        out = self.policy_net.apply(net, normalize(norm, obs, self.use_norm))
        loc, raw_scale = jnp.split(out, 2, axis=-1)
        return loc, jax.nn.softplus(raw_scale) + 1e-3

    def value(self, vparams, norm, obs):
        return self.value_net.apply(vparams, normalize(norm, obs, self.use_norm))[..., 0]

    def batch_kl(self, net, norm, tr: Transition):
        """:func:`approx_kl` of pi_net over a batch, at its pre-tanh actions."""
        return approx_kl(self.log_prob(*self.dist(net, norm, tr.obs), tr.raw) - tr.logp)

    @staticmethod
    def log_prob(loc, scale, raw):
        return jnp.sum(-0.5 * ((raw - loc) / scale) ** 2 - jnp.log(scale) - 0.5 * LOG_2PI, -1)

    def policy_action(self, net, norm):
        """The reparameterised policy a = tanh(loc + scale * zeta) as a function of (obs, zeta). With
        ``mi.scale_grad=false`` its scale is that of the stop-gradiented parameters (still a function of obs,
        so the pathwise gradient through the dynamics is kept): the MI term's gradient is then taken through
        the Gaussian's mean alone, the scale held constant in phi (the same actions and values). Its step on
        the hidden layers, which the mean and the scale share, still moves the scale as a side effect."""
        norm = jax.lax.stop_gradient(norm)

        def act(obs, zeta):
            loc, scale = self.dist(net, norm, obs)
            if not self.scale_grad:
                scale = self.dist(jax.lax.stop_gradient(net), norm, obs)[1]
            return jnp.tanh(sum_loc_scale((loc, scale), zeta))
        return act

    def training_warning(self) -> str | None:
        """A line the runner prints before training (:func:`cpu_stall_warning`), or None."""
        return cpu_stall_warning(self.cfg)

    # -------------------------------------------------------------------- init
    def init(self, member) -> TrainState:
        k_pi, k_v, k_psi, k_env, k_t, key = jax.random.split(member.key, 6)
        obs = jnp.zeros((self.O,))
        net = self.policy_net.init(k_pi, obs)
        vparams = self.value_net.init(k_v, obs)
        psi = self.predictor.init(k_psi, jnp.zeros((1, self.k, self.A)), jnp.zeros((1, self.k), jnp.int32))
        t0 = jax.random.randint(k_t, (self.N,), 0, self.T)  # desynchronised episode clocks
        env_state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.N), t0)
        return TrainState(
            policy_params={"net": net, "norm": init_norm(self.O)},
            critic_params=vparams,
            predictor_params=psi,
            opt_state=self.tx.init(self.optimized({"policy": net, "value": vparams, "predictor": psi})),
            lagrange=init_pid(member.lam0[0], float(self.cfg.mi.ki)),  # lambda holds lam0 until I leaves eps
            env_state=env_state,
            key=key,
            iteration=jnp.asarray(0, jnp.int32),
            mi_held=jax.tree.map(jnp.zeros_like, net),
            mi_last={"mi": jnp.zeros(()), "grad_norm": jnp.zeros(()),
                     **({"grad_cos": jnp.zeros(())} if self.grad_halves else {})},
            action_norm=init_position_stats(self.T, self.A),
        )

    # ------------------------------------------------------------ warm start
    warm_start_fields = ("policy_params", "critic_params")

    def warm_start(self, parts: dict, source_observes_u: bool) -> dict:
        """``train.init_from``: the policy (with its observation normaliser) and value networks of
        another run, ``parts`` = {"policy_params", "critic_params"} (one member's), as this run's
        start; the predictor, optimiser, PID and environments start afresh.

        From a u-blind run (``env.observe_u=false``: the observation's last entry was always 0, so its
        first layers' weights on it never trained and its normaliser's variance there is ~0) into one
        that sees u: those weights are zeroed and the normaliser's u statistics set to u ~ Bernoulli(1/2)'s
        (mean 1/2, variance 1/4, as EpisodeEnv draws it), so the started policy and value act exactly as
        the blind ones did on every observation (I(a; u) = 0 at the start) and u enters only as training
        moves those weights off zero: a constrained run then starts on the private side of its budget.
        """
        sees_u = self.env.observe_u
        policy, critic = parts["policy_params"], parts["critic_params"]
        if source_observes_u and not sees_u:
            raise UserError("train.init_from: the source run saw u and this one is u-blind "
                            "(env.observe_u=false): its policy would act as for u = 0 in every episode")
        if source_observes_u == sees_u:
            return {"policy_params": policy, "critic_params": critic}
        norm = dict(policy["norm"])
        norm["mean"] = jnp.asarray(norm["mean"]).at[-1].set(0.5)
        norm["var"] = jnp.asarray(norm["var"]).at[-1].set(0.25)
        return {"policy_params": {"net": zero_last_input(policy["net"]), "norm": norm},
                "critic_params": zero_last_input(critic)}

    # ----------------------------------------------------------------- rollout
    def collect(self, params, vparams, env_state, key):
        """One unroll of L steps of the N training envs (auto-reset); Transition [L, N]."""
        net, norm = params["net"], params["norm"]

        def step(es, k):
            obs = es.env.obs
            loc, scale = self.dist(net, norm, obs)
            raw = loc + scale * jax.random.normal(k, loc.shape)
            a = jnp.tanh(raw)
            es2, tr = jax.vmap(self.env.step)(es, a)
            out = Transition(obs, raw, a, self.log_prob(loc, scale, raw), self.value(vparams, norm, obs), tr["reward"],
                             self.value(vparams, norm, tr["final_obs"]), tr["terminal"], tr["truncated"], tr["done"],
                             tr["u"], tr["t"])
            return es2, out

        return jax.lax.scan(step, env_state, jax.random.split(key, self.L))

    # ------------------------------------------------------------------ losses
    def ppo_loss(self, net, vparams, norm, mb: Transition, adv, target):
        p = self.cfg.ppo
        loc, scale = self.dist(net, norm, mb.obs)
        log_ratio = self.log_prob(loc, scale, mb.raw) - mb.logp
        ratio = jnp.exp(log_ratio)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - p.clip_eps, 1 + p.clip_eps) * adv)
        loss_pi = -jnp.mean(surrogate)
        loss_v = 0.5 * jnp.mean((self.value(vparams, norm, mb.obs) - target) ** 2)
        entropy = jnp.mean(jnp.sum(jnp.log(scale) + 0.5 * (1.0 + LOG_2PI), -1))
        loss = loss_pi + p.value_cost * loss_v - p.entropy_cost * entropy
        return loss, (loss_pi, loss_v, entropy, jax.lax.stop_gradient(approx_kl(log_ratio)))

    def predictor_input(self, actions):
        """What the training predictor reads of tanh actions before any standardisation: the actions
        (Algorithm 3), or with ``mi.pre_tanh`` the pre-tanh ones, atanh(a) (a clipped to 1 - 1e-6 in
        magnitude, atanh 7.25: float32 tanh rounds to 1 beyond ~9), whose derivative through the policy's
        tanh is 1: d atanh(tanh(x)) / dx = 1, so the MI term's gradient does not vanish where tanh is flat."""
        if not self.pre_tanh:
            return actions
        return jnp.arctanh(jnp.clip(actions, -PRE_TANH_CLIP, PRE_TANH_CLIP))

    def predictor_apply(self, standardizer=None, **kwargs):
        """The training predictor as ``apply(psi, actions, t_index)`` of tanh actions: it reads
        :meth:`predictor_input` of them, standardised per timestep with ``standardizer`` (``mi.standardize``:
        :meth:`action_standardizer`; None: unstandardised, Algorithm 3); ``kwargs`` go to flax's apply (dropout)."""
        return lambda p, a, t: self.predictor.apply(p, standardized_at(standardizer, self.predictor_input(a), t), t,
                                                    **kwargs)

    def action_standardizer(self, action_norm):
        """(shift, scale) [T, A] of the running action statistics with ``mi.standardize``, else None."""
        return stats_standardizer(action_norm) if self.standardize else None

    def mi_loss(self, net, norm, psi, starts, key, standardizer=None, r: int | None = None):
        """Algorithm 3's I on r start states drawn (with replacement) from ``starts`` [n] (``r``: that
        many instead of ``mi.rollouts``); the predictor reads the actions through ``standardizer``
        (:meth:`predictor_apply`)."""
        k = self.k
        r = self.r if r is None else int(r)
        k_idx, k_roll = jax.random.split(key)
        n = starts.t.shape[0]
        if self.context == "episode":  # drawn among the starts with a full history (all of them after ~T / L iterations)
            valid = (starts.history_from == 0).astype(jnp.float32)
            count = jnp.sum(valid)
            idx = jax.random.choice(k_idx, n, (r,), p=jnp.where(count > 0, valid / jnp.maximum(count, 1.0), 1.0 / n))
        else:
            idx = jax.random.randint(k_idx, (r,), 0, n)
        s = jax.tree.map(lambda x: x[idx], starts)
        prefix = {"history": s.history, "valid": valid[idx]} if self.context == "episode" else {}
        mi, _ = truncated_mi_term(self.env.env, self.policy_action(net, norm), self.predictor_apply(standardizer), psi,
                                  s.env, s.t, s.env.info["u"], k, self.T, self.num_u, k_roll, self.mi_remat, term=self.term,
                                  grad_temperature=self.grad_temperature, **prefix)
        return mi

    def mi_value_and_grad(self, net, norm, psi, starts, key, standardizer=None):
        """(I, d I / d phi, cosine) of one unroll (:meth:`mi_loss`). With ``mi.grad_halves`` the r rollouts
        are two independent halves of r / 2 (vmapped), I and its gradient their means, and the cosine
        between the halves' gradients measures the gradient's signal against its sampling noise (0 for
        pure noise); without it the cosine is 0 and nothing else changes."""
        if not self.grad_halves:
            mi, g = jax.value_and_grad(self.mi_loss)(net, norm, psi, starts, key, standardizer)
            return mi, g, jnp.zeros(())
        half = lambda kk: jax.value_and_grad(self.mi_loss)(net, norm, psi, starts, kk, standardizer, self.r // 2)
        mis, gs = jax.vmap(half)(jax.random.split(key))
        g1, g2 = (jax.tree.map(lambda x: x[i], gs) for i in (0, 1))
        dot = sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)))
        cos = dot / jnp.maximum(global_norm(g1) * global_norm(g2), 1e-30)
        return jnp.mean(mis), jax.tree.map(lambda x: jnp.mean(x, axis=0), gs), cos

    def mi_curve(self, net, norm, psi, starts, key, standardizer=None):
        """I_k for k in ``mi.grad_norm_ks`` on r start states of ``starts`` (one unroll of max k)."""
        k_idx, k_roll = jax.random.split(key)
        idx = jax.random.randint(k_idx, (self.r,), 0, starts.t.shape[0])
        s = jax.tree.map(lambda x: x[idx], starts)
        return truncated_mi_curve(self.env.env, self.policy_action(net, norm), self.predictor_apply(standardizer), psi,
                                  s.env, s.t, s.env.info["u"], tuple(self.grad_norm_ks), self.T, self.num_u, k_roll,
                                  self.mi_remat, term=self.term)

    def predictor_loss(self, psi, mb: Transition, key, windows: int | None = None, episodes=None, standardizer=None):
        """L_psi: NLL of u on ``windows`` (default W) windows (a_{t..t+k-1}, t) of the batch ``mb``
        [L, n]; positions after an episode boundary inside a window are masked (their u belongs to
        another episode). mi.context=episode: on ``mi.sequences`` of the envs' episode prefixes instead
        (:meth:`prefix_predictor_loss`; ``episodes`` = (the envs' states at the batch's start, after it)).
        ``standardizer``: the actions read standardised per timestep (:meth:`predictor_apply`)."""
        if self.context == "episode":
            if episodes is None:
                raise ValueError("mi.context=episode: predictor_loss needs episodes=(start states, end states)")
            return self.prefix_predictor_loss(psi, mb, *episodes, key, standardizer)
        k_env, k_off, k_drop = jax.random.split(key, 3)
        n = mb.t.shape[1]
        windows = self.W if windows is None else int(windows)
        cols = jax.random.randint(k_env, (windows,), 0, n)
        offs = jax.random.randint(k_off, (windows,), 0, self.L - self.k + 1)

        def window(c, o):
            sl = lambda x: jax.lax.dynamic_slice_in_dim(x[:, c], o, self.k, 0)
            return sl(mb.action), sl(mb.t), sl(mb.u)

        acts, ts, us = jax.vmap(window)(cols, offs)  # [W, k, A], [W, k], [W, k]
        mask = (ts == ts[:, :1] + jnp.arange(self.k)[None]).astype(jnp.float32)
        train_apply = self.predictor_apply(standardizer, deterministic=False, rngs={"dropout": k_drop})
        return predictor_nll(train_apply, psi, acts, ts, us, mask)

    def prefix_batch(self, mb: Transition, starts, ends):
        """(actions float [2n, T, A], mask float [2n, T], u int [2n]) of mi.context=episode's predictor:
        first each env's episode at the batch's start (``starts``: the envs' states there), its
        recorded actions then the batch ``mb`` [L, n]'s up to that episode's end, masked to its whole
        prefix so far (every step the causal predictor reads; none where it began part-way: no full
        history); then, for envs whose episode ended in the batch, the one running at its end
        (``ends``: the states after it), all of whose rows the batch took. So each step t is trained
        on at every batch from the one that took it until its episode ends (its earlier rows were
        acted by the policies of up to ceil(T / L) - 1 iterations before), except those of an episode
        that began and ended inside one batch (episodes shorter than ppo.unroll_length)."""
        keep = jnp.concatenate([jnp.ones_like(mb.done[:1]), jnp.cumprod(1.0 - mb.done, axis=0)[:-1]])  # [L, n]
        rows = jnp.where(keep > 0, mb.t, self.T)  # steps of a later episode: row T, dropped
        seq = jax.vmap(with_prefix, in_axes=(0, 1, 1))(starts.history, mb.action, rows)  # [n, T, A]
        upto = starts.t + jnp.sum(keep, axis=0).astype(starts.t.dtype)  # [n] rows recorded by the episode's last batch step
        mask = ((jnp.arange(self.T)[None] < upto[:, None]) & (starts.history_from == 0)[:, None]).astype(jnp.float32)
        new_episode = jnp.max(mb.done, axis=0) > 0  # [n] (an auto-reset's episode always has its full history)
        mask_end = (jnp.arange(self.T)[None] < ends.t[:, None]) & new_episode[:, None]
        return (jnp.concatenate([seq, ends.history]), jnp.concatenate([mask, mask_end.astype(mask.dtype)]),
                jnp.concatenate([mb.u[0], ends.env.info["u"]]))

    def prefix_predictor_loss(self, psi, mb: Transition, starts, ends, key, standardizer=None):
        """L_psi of mi.context=episode: NLL of u at each step t of the episodes' recorded prefixes, the
        predictor reading the episode's actions a_{1:t} (:meth:`prefix_batch`; ``mi.windows`` is not
        used), on ``mi.sequences`` of its 2n prefixes drawn without replacement among those with a
        step to train on (a ratio estimate of the whole batch's per-step mean)."""
        seq, mask, u = self.prefix_batch(mb, starts, ends)
        k_pick, k_drop = jax.random.fold_in(key, 1), key
        if self.S is not None and self.S < seq.shape[0]:
            has = (jnp.sum(mask, axis=1) > 0).astype(jnp.float32)
            pick = jax.random.choice(k_pick, seq.shape[0], (self.S,), replace=False,
                                     p=has / jnp.maximum(jnp.sum(has), 1.0))  # empty ones only once these run out
            seq, mask, u = seq[pick], mask[pick], u[pick]
        positions = jnp.broadcast_to(jnp.arange(self.T, dtype=jnp.int32), mask.shape)
        train_apply = self.predictor_apply(standardizer, deterministic=False, rngs={"dropout": k_drop})
        return predictor_nll(train_apply, psi, seq, positions, u, mask)

    # ------------------------------------------------------------------ update
    def update(self, state: TrainState, member, unroll: bool = True):
        """One PPO iteration (Algorithm 3's outer loop body). ``unroll=False``: an iteration between
        two unrolls (``mi.every`` > gradient steps per iteration, ``run_chunk`` alternates them): no
        k-step unroll and no PID step (with ``mi.hold_pid``: the held measurement's, after each step);
        with ``mi.hold`` the last unroll's d I / d phi acts on all its gradient steps."""
        p = self.cfg.ppo
        key, k_roll, k_perm, k_steps, k_diag = jax.random.split(state.key, 5)
        start_states = state.env_state  # one start state per env and unroll: the pool of Algorithm 3
        norm = state.policy_params["norm"]
        env_state, tr = self.collect(state.policy_params, state.critic_params, state.env_state, k_roll)
        last_value = self.value(state.critic_params, norm, env_state.env.obs)
        adv, target = gae(tr, last_value, p.gamma, p.gae_lambda, p.reward_scaling)
        # mi.standardize: this batch moves the predictor's action statistics before its gradient steps
        action_norm = (update_position_stats(state.action_norm, self.predictor_input(tr.action), tr.t,
                                             self.standardize_momentum)
                       if self.standardize else state.action_norm)
        stdz = self.action_standardizer(action_norm)
        eps = member.eps[0]
        use_pid = (member.dual_lr > 0) & jnp.isfinite(eps)  # eps = inf: the unconstrained sweep member
        lam0 = member.lam0[0]

        pe = self.psi_every

        def pid_select(new_pid, pid, ok):
            """The PID step's state where it counts (ok) on a constrained member; lam0 on an
            unconstrained one (eps = inf or dual_lr = 0); else unchanged."""
            return jax.tree.map(lambda a, b, c: jnp.where(use_pid & ok, a, jnp.where(use_pid, c, b)), new_pid,
                                init_pid(lam0), pid)

        def grad_step(carry, inp, with_mi: bool, held=None, with_psi: bool = True, held_pid=None):
            """One minibatch step; ``held``: an earlier step's d I / d phi, added (times the current
            lambda) on a step without its own unroll (``mi.hold``); ``with_psi``: whether the predictor
            takes its likelihood step here (``mi.predictor_every``); ``held_pid`` (``mi.hold_pid``; bool,
            whether the held unroll was good): Algorithm 4's update after this step too, with the held
            unroll's measurement I = delta_prev + eps. Returns the step's d I / d phi too.
            ``ppo.target_kl``: once a minibatch's approximate KL from the behaviour policy exceeds 1.5 x
            the target (checked before its step, as Stable-Baselines3's PPO), this and the iteration's
            later steps change nothing (nor does the PID step; the carry counts those steps)."""
            params, opt_state, pid, kl_skips = carry
            idx, k = inp
            mb = jax.tree.map(lambda x: x[:, idx], tr)
            a_mb, t_mb = adv[:, idx], target[:, idx]
            k_mi, k_psi = jax.random.split(k)
            (loss, (l_pi, l_v, ent, kl)), g = jax.value_and_grad(self.ppo_loss, argnums=(0, 1), has_aux=True)(
                params["policy"], params["value"], norm, mb, a_mb, t_mb)
            stopped = jnp.asarray(False)
            if p.target_kl is not None:
                stopped = (kl_skips > 0) | (kl > 1.5 * p.target_kl)
            grads = {"policy": g[0], "value": g[1], "predictor": jax.tree.map(jnp.zeros_like, params["predictor"])}
            lam = pid.lam
            mi = l_psi = mi_gn = mi_cos = jnp.zeros(())
            starts = jax.tree.map(lambda x: x[idx], start_states)
            if self.mi_on and with_psi:  # the predictor's likelihood (every step by default), the unrolls on MI steps
                data, windows = (mb, self.W) if pe == 1 else (tr, self.W * pe)  # predictor_every: the whole batch
                episodes = (starts, jax.tree.map(lambda x: x[idx], env_state)) if self.context == "episode" else None
                l_psi, grads["predictor"] = jax.value_and_grad(self.predictor_loss)(params["predictor"], data, k_psi,
                                                                                   windows, episodes, stdz)
            g_mi = held
            mi_ok = jnp.asarray(True)
            if with_mi:
                mi, g_mi, mi_cos = self.mi_value_and_grad(params["policy"], norm, params["predictor"], starts, k_mi, stdz)
                fault = jnp.where(state.iteration == self.cfg.debug.nan_mi_at_iteration, jnp.nan, 1.0)  # tests
                mi, g_mi = mi * fault, jax.tree.map(lambda x: x * fault, g_mi)
                mi_gn = global_norm(g_mi)
                # a non-finite unroll (value or gradient) is dropped, not applied and not fed to the PID
                mi_ok = jnp.isfinite(mi) & jnp.isfinite(mi_gn)
                mi, mi_gn, mi_cos = (jnp.where(mi_ok, x, 0.0) for x in (mi, mi_gn, mi_cos))
                g_mi = jax.tree.map(lambda x: jnp.where(mi_ok, x, 0.0), g_mi)
                if self.cfg.mi.max_grad_norm is not None:  # its own clip (mi_grad_norm reports the raw norm)
                    g_mi = clip_global_norm(g_mi, mi_gn, self.cfg.mi.max_grad_norm)
            if g_mi is not None:
                grads["policy"] = jax.tree.map(lambda a, b: a + lam * b, grads["policy"], g_mi)
            gn = global_norm(grads)
            step_ok = jnp.isfinite(gn)  # a non-finite gradient skips the step (counted in steps_skipped)
            updates, new_opt = self.tx.update(self.optimized(grads), opt_state, self.optimized(params))
            new_params = {**params, **optax.apply_updates(self.optimized(params), updates)}
            params, opt_state = jax.tree.map(lambda a, b: jnp.where(step_ok & ~stopped, a, b), (new_params, new_opt),
                                             (params, opt_state))
            m = self.cfg.mi
            if with_mi:  # Algorithm 4 after each gradient step that measured I
                pid = pid_select(pid_update(pid, mi, eps, m.kp, m.ki, m.kd), pid, mi_ok & ~stopped)
            elif held_pid is not None:  # mi.hold_pid: the held measurement stands for this step as well
                pid = pid_select(pid_hold(pid, m.kp, m.ki), pid, held_pid & ~stopped)
            out = {"loss": loss, "loss_pi": l_pi, "loss_v": l_v, "entropy": ent, "mi": mi, "loss_psi": l_psi,
                   "mi_grad_norm": mi_gn, "grad_norm": jnp.where(step_ok, gn, 0.0), "lam": lam,
                   "mi_dropped": 1.0 - mi_ok.astype(jnp.float32), "skipped": 1.0 - step_ok.astype(jnp.float32)}
            if self.grad_halves:
                out["mi_grad_cos"] = mi_cos
            return (params, opt_state, pid, kl_skips + stopped.astype(jnp.int32)), out, g_mi

        n_steps = self.steps_per_iteration
        perms = jax.vmap(lambda kk: jax.random.permutation(kk, self.N))(jax.random.split(k_perm, self.epochs_per_batch))
        idxs = perms.reshape(n_steps, self.N // self.M)
        keys = jax.random.split(k_steps, n_steps)
        params = {"policy": state.policy_params["net"], "value": state.critic_params, "predictor": state.predictor_params}
        carry = (params, state.opt_state, state.lagrange, jnp.zeros((), jnp.int32))
        every = self.mi_every if self.mi_on else 1
        if every == 1:
            carry, out = jax.lax.scan(lambda c, x: grad_step(c, x, self.mi_on)[:2], carry, (idxs, keys))
            out = dict(out, skipped_total=out["skipped"])
        else:  # mi.every > 1: the k-step unrolls on every `every`-th step only (metrics: those steps);
            # mi.hold: that step's MI gradient is also applied on the steps up to the next unroll
            # mi.predictor_every = pe (divides every): the predictor steps on the first of each pe steps
            # every > n_steps: one group per iteration, its unroll on the first of each mi_cycle
            # iterations only (``unroll``); the others start from the state's held gradient
            every = min(every, n_steps)
            def steps(c, fn, ig, kg):
                """lax.scan of ``fn`` over steps ig/kg; (c, skipped steps); none when there are none."""
                if ig.shape[0] == 0:
                    return c, jnp.zeros(())
                c, skipped = jax.lax.scan(fn, c, (ig, kg))
                return c, jnp.sum(skipped)

            def group(c, x):
                ig, kg = x
                # mi.hold_pid: whether the held gradient is a good unroll's (with mi_cycle > 1 a dropped
                # unroll falls back to the last good one, whose measurement the PID state still holds.
                # Before any good unroll the held gradient is zero and the held steps keep lambda at lam0:
                # init_pid's delta is 0 and its integral lam0 / k_i, so Algorithm 4's lambda = k_i x
                # integral = lam0, which the first good unroll's step then scales its gradient by)
                held_ok = jnp.asarray(True)
                if unroll:
                    c, out, g_mi = grad_step(c, (ig[0], kg[0]), True)
                    ok = out["mi_dropped"] == 0
                    if self.mi_cycle > 1:  # a dropped (non-finite) unroll: the last good one's gradient
                        g_mi = jax.tree.map(lambda a, b: jnp.where(ok, a, b), g_mi, state.mi_held)
                    else:
                        held_ok = ok
                held_pid = held_ok if self.mi_hold_pid else None
                if not unroll:  # an iteration between unrolls: the last one's gradient, held from the state
                    g_mi = state.mi_held
                    c, out, _ = grad_step(c, (ig[0], kg[0]), False, g_mi if self.mi_hold else None, True, held_pid)
                held = g_mi if self.mi_hold else None

                def plain(c2, x2):  # a step with neither an unroll nor a predictor step
                    c2, o2, _ = grad_step(c2, x2, False, held, False, held_pid)
                    return c2, o2["skipped"]

                def sub(c3, x3):  # a predictor step, then pe - 1 plain ones
                    i3, k3 = x3
                    c3, o3, _ = grad_step(c3, (i3[0], k3[0]), False, held, True, held_pid)
                    c3, rest = steps(c3, plain, i3[1:], k3[1:])
                    return c3, o3["skipped"] + rest

                c, first = steps(c, plain, ig[1:pe], kg[1:pe])  # the rest of the unroll's own pe steps
                per = lambda z: z[pe:].reshape((every // pe - 1, pe) + z.shape[1:])
                c, later = steps(c, sub, per(ig), per(kg))
                out = dict(out, skipped_total=out["skipped"] + first + later)
                return c, (out, g_mi) if self.mi_cycle > 1 else out

            shape = lambda z: z.reshape((n_steps // every, every) + z.shape[1:])
            carry, out = jax.lax.scan(group, carry, (shape(idxs), shape(keys)))
            if self.mi_cycle > 1:  # one group: its unroll's gradient is held in the state
                out, g_held = out
                mi_held = jax.tree.map(lambda x: x[-1], g_held)
        params, opt_state, pid, kl_skips = carry
        valid_mi, own_ok = 1.0 - out["mi_dropped"], 1.0 - out["skipped"]
        masked = lambda x, w: jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)  # mean over the valid steps
        # this iteration's unrolls (0 where all were dropped, as mi_dropped says); an iteration
        # without one repeats the last good unroll's, whose held gradient stays in force until the
        # next good one (a dropped unroll does not zero the penalty of the iterations after it)
        own = {"mi": masked(out["mi"], valid_mi), "grad_norm": masked(out["mi_grad_norm"], valid_mi),
               **({"grad_cos": masked(out["mi_grad_cos"], valid_mi)} if self.grad_halves else {})}
        mi_shown = own if unroll else state.mi_last
        fresh = jnp.sum(valid_mi) > 0 if self.mi_on and unroll else jnp.asarray(False)
        mi_last = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), own, state.mi_last)
        new_norm = update_norm(norm, tr.obs) if self.use_norm else norm
        # the fault injection of the failure-path tests (debug.nan_at_iteration)
        bad = jnp.where(state.iteration == self.cfg.debug.nan_at_iteration, jnp.nan, 1.0)
        new_state = TrainState(
            policy_params={"net": params["policy"], "norm": new_norm},
            critic_params=params["value"],
            predictor_params=params["predictor"],
            opt_state=opt_state,
            lagrange=pid,
            env_state=env_state,
            key=key,
            iteration=state.iteration + 1,
            mi_held=mi_held if self.mi_cycle > 1 else state.mi_held,
            mi_last=mi_last,
            action_norm=action_norm,
        )
        mean = lambda x: jnp.mean(x)
        # every gradient step of the iteration non-finite: nothing was learned, so grad_norm is NaN
        # and the run stops with "non-finite grad_norm" (check_finite) instead of stalling silently
        all_skipped = jnp.sum(out["skipped_total"]) >= n_steps
        metrics = {
            "return": jnp.mean(tr.reward) * self.T * bad,  # per-step mean reward x T (episodes span unrolls)
            "mi_batch": mi_shown["mi"],  # truncated MI I of Algorithm 3 (training predictor), nats
            "lam": out["lam"][-1],
            "entropy": mean(out["entropy"]),
            "loss_policy": mean(out["loss_pi"]) * bad,
            "loss_critic": mean(out["loss_v"]),
            "loss_predictor": mean(out["loss_psi"]),
            "grad_norm": jnp.where(all_skipped, jnp.nan, masked(out["grad_norm"], own_ok)),
            "mi_grad_norm": mi_shown["grad_norm"],
            **({"mi_grad_cos": mi_shown["grad_cos"]} if self.grad_halves else {}),  # mi.grad_halves' signal / noise
            "mi_dropped": jnp.sum(out["mi_dropped"]),  # unrolls with a non-finite I or d I / d phi (dropped)
            "steps_skipped": jnp.sum(out["skipped_total"]),  # gradient steps skipped for a non-finite gradient
            "episodes_done": jnp.sum(tr.done),
            "approx_kl": self.batch_kl(params["policy"], norm, tr),  # how far the iteration moved the policy
            "kl_stopped_steps": kl_skips,  # gradient steps left out by ppo.target_kl
            "fell": jnp.sum(tr.terminal),
        }
        if self.grad_norm_ks:  # diagnostic: d I_k / d phi for several k, one unroll and one reverse pass
            jac = jax.jacrev(self.mi_curve)(params["policy"], new_norm, params["predictor"], start_states, k_diag, stdz)
            for i, kk in enumerate(self.grad_norm_ks):
                metrics[f"mi_grad_norm_k{kk}"] = global_norm(jax.tree.map(lambda x: x[i], jac))
        return new_state, metrics

    def run_chunk(self, state: TrainState, member):
        """``train.log_every`` iterations as one lax.scan; iterations past ``train.epochs`` are no-ops."""

        state, metrics = scan_iterations(self.update, state, member, self.epochs, self.chunk, self.mi_cycle)
        return state, metrics, {}

    # -------------------------------------------------------------- evaluation
    def episodes(self, params, key, n: int, chunk: int | None = None, reset_kwargs: dict | None = None):
        """n fresh episodes of length T with the stochastic policy, no auto-reset.

        Returns actions [n, T, A], u [n], rewards [n, T] (0 after done), alive [n, T], positions [n, T, P]
        and the env's forward reward [n, T] (ant; zeros for pusher). With ``chunk`` (default: the
        ``eval.chunk`` of the config) and n > chunk, the episodes run as ceil(n / chunk) slices of
        ``chunk`` envs under ``lax.map`` (one slice's memory; a CPU work-around, see README).
        ``reset_kwargs``: arrays with leading dimension n passed per episode to the env's ``reset``
        (e.g. the pusher's ``balls``, to replay given start states)."""
        chunk = self.eval_chunk if chunk is None else int(chunk)
        if chunk and n > chunk:
            c = -(-n // chunk)
            wrap = jnp.arange(c * chunk) % n  # the last slice wraps round to the first episodes' kwargs
            sliced = jax.tree.map(lambda x: x[wrap].reshape(c, chunk, *x.shape[1:]), reset_kwargs or {})
            out = jax.lax.map(lambda kw: self.episodes(params, kw[0], chunk, chunk=0, reset_kwargs=kw[1]),
                              (jax.random.split(key, c), sliced))
            return jax.tree.map(lambda x: x.reshape(c * chunk, *x.shape[2:])[:n], out)
        env = self.env.env
        net, norm = params["net"], params["norm"]
        k_reset, k_act = jax.random.split(key)
        s0 = jax.vmap(lambda k, kw: env.reset(k, **kw))(jax.random.split(k_reset, n), reset_kwargs or {})
        act = self.policy_action(net, norm)

        def step(carry, zeta):
            s, alive = carry
            a = jax.vmap(act)(s.obs, zeta)
            s2 = jax.vmap(env.step)(s, a)
            pos = jax.vmap(env.positions)(s2.pipeline_state)
            fwd = s2.metrics.get("reward_forward", jnp.zeros_like(s2.reward))  # ant: velocity along the active axis
            out = (a, s2.reward * alive, alive, pos, fwd * alive)
            return (s2, alive * (1.0 - s2.done)), out

        zetas = jax.random.normal(k_act, (self.T, n, self.A))
        _, (a, r, alive, pos, fwd) = jax.lax.scan(step, (s0, jnp.ones((n,))), zetas)
        sw = lambda x: jnp.swapaxes(x, 0, 1)
        return sw(a), s0.info["u"], sw(r), sw(alive), sw(pos), sw(fwd)

    tabular = False  # no exact evaluation; ``mipriv audit`` uses ``rollout`` below

    def finish_evaluation(self, ev: dict) -> dict:
        """Host side: name the MI estimator of ``evaluate`` for results.json and the run table."""
        reads = ", reading each a_t standardised per timestep (mi.eval_standardize)" if self.cfg.mi.eval_standardize else ""
        return {**ev, "mi_estimator": "fresh predictor of u from a_1:t, fit on half the evaluation episodes, "
                                      f"scored on the other half (a lower bound){reads}"}

    def rollout(self, params, key, n: int) -> EvalBatch:
        a, u, _, _, pos, _ = self.episodes(params, key, n)
        return EvalBatch(a, jnp.broadcast_to(u[:, None], (n, self.T)), pos)

    def eval_params(self, state: TrainState) -> dict:
        """What :meth:`evaluate` is given: the policy's parameters, with the training predictor's
        (``"predictor"``) where the MI term is on, for :meth:`training_predictor_mi`."""
        if not self.mi_on:
            return state.policy_params
        psi = state.predictor_params
        if self.standardize:  # what it reads by: saved with it (params.npz's predictor/action_norm/...)
            psi = {**psi, "action_norm": state.action_norm}
        return {**state.policy_params, "predictor": psi}

    def training_predictor_mi(self, psi, a, u, alive):
        """The MI term's score (``mi.term``) per t as the TRAINING predictor psi reads evaluation episodes
        a [n, T, A] (:func:`reading_mi_per_t`: the prefix a_{1:t} for mi.context=episode, else the
        k-action windows it was trained on). Beside the fresh predictor's lower bound
        (:meth:`evaluate`): where psi is far below it, psi was blind to what the policy tells of u."""
        window = None if self.context == "episode" else self.k
        stats = psi.get("action_norm")  # mi.standardize (eval_params)
        if self.standardize and stats is None:
            raise ValueError("training_predictor_mi: mi.standardize is on but these predictor parameters carry no "
                             "'action_norm' statistics; pass eval_params(state)['predictor']")
        standardizer = None if stats is None else stats_standardizer(stats)
        psi = {k: v for k, v in psi.items() if k != "action_norm"}
        return reading_mi_per_t(FittedPredictor(self.predictor, psi, None, standardizer=standardizer),
                                self.predictor_input(a), u,
                                -jnp.log(float(self.num_u)),
                                window=window, mask=alive, term=self.term)

    def evaluate(self, params, key, episodes: int, keep: int, reset_kwargs: dict | None = None):
        """Episode return and the full-trajectory MI I(a_{1:t}; u_t) per t, from a FRESH predictor
        (``fit_predictor``) trained on one half of the evaluation episodes (early-stopped on
        ``mi.eval_validation`` of that half) and scored on the other. Given the training predictor
        (``params["predictor"]``, :meth:`eval_params`), also its reading of that other half
        (``mi_per_t_training_predictor``, :meth:`training_predictor_mi`). ``reset_kwargs``: as
        :meth:`episodes` (e.g. the pusher's ``balls``, to evaluate from given start states)."""
        m = self.cfg.mi
        k_ep, k_fit = jax.random.split(key)
        a, u, r, alive, pos, fwd = self.episodes(params, k_ep, episodes, reset_kwargs=reset_kwargs)
        ret = jnp.sum(r, 1)
        h = episodes // 2
        ts = jnp.arange(self.T)
        fitted = fit_predictor(k_fit, a[:h], ts, u[:h], num_u=self.num_u, horizon=self.T, steps=int(m.eval_steps),
                               lr=float(m.eval_lr), d_model=int(m.eval_d_model), num_heads=int(m.num_heads),
                               num_layers=int(m.eval_layers), mask=alive[:h], validation=float(m.eval_validation),
                               standardize=bool(m.eval_standardize))
        mi_per_t, _ = heldout_mi(fitted, a[h:], ts, u[h:], -jnp.log(float(self.num_u)), mask=alive[h:])
        keep = min(keep, episodes)
        extra = {}
        if "predictor" in params:
            extra["mi_per_t_training_predictor"] = self.training_predictor_mi(params["predictor"], a[h:], u[h:], alive[h:])
        return {
            **extra,
            "return_mean": jnp.mean(ret),
            "return_std": jnp.std(ret),
            "mi_per_t": mi_per_t,
            "predictor_final_nll": jnp.mean(fitted.losses[-10:]),
            # 0: the fresh predictor kept its initial (uniform) parameters, so mi_per_t is exactly 0
            # because nothing was measured (runner.mi_caveats says so)
            "predictor_best_step": fitted.best_step,
            "eval_episodes": jnp.int32(episodes),
            "alive_fraction": jnp.mean(alive),
            "trajectories": {
                "u": jnp.broadcast_to(u[:keep, None], (keep, self.T)),
                "x": pos[:keep],
                "a": a[:keep],
                "r": r[:keep],
                "forward": fwd[:keep],  # ant: the forward reward term (velocity along the active axis)
            },
        }


def zero_last_input(params: dict) -> dict:
    """A SwishMLP's parameters with its first layer's weights on the last input entry (u) zeroed."""
    layers = dict(params["params"])
    first = dict(layers["Dense_0"])
    first["kernel"] = jnp.asarray(first["kernel"]).at[-1].set(0.0)
    layers["Dense_0"] = first
    return {**params, "params": layers}


def clip_global_norm(tree, norm, max_norm: float):
    """``tree`` (of global norm ``norm``) scaled down to global norm ``max_norm`` if it is longer
    (optax.clip_by_global_norm's rule, for a gradient that is not an optimizer's input)."""
    scale = jnp.where(norm > max_norm, max_norm / jnp.maximum(norm, 1e-30), 1.0)
    return jax.tree.map(lambda x: x * scale.astype(x.dtype), tree)


def sum_loc_scale(dist, zeta):
    loc, scale = dist
    return loc + scale * zeta
