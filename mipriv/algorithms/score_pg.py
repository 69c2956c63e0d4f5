"""MI-constrained score-function policy gradients (paper Algorithm 1), written once for every env.

``ScorePG(env, cfg)`` gives pure functions: ``init(member) -> TrainState`` and
``run_chunk(state, member) -> (state, metrics)``, a ``lax.scan`` over ``train.log_every``
iterations. Callers jit and vmap them over a batch of :class:`Member` settings (seeds,
fixed multipliers, budgets) so a whole grid trains as one compiled program; the Python loop
over chunks is only for logging and progress.

One iteration (Algorithm 1's inner loop, with n = m = 1):
  1. draw B trajectories from q_phi;
  2. R_t = log p(u_t|a_t) - log p(u_t) from the discriminator (``estimator.discriminator``):
     the batch's (a_t, u_t) frequency table (discrete u), or a Gaussian MLP p_psi(u_t|a_t, t)
     with p(u_t) the batch's Gaussian moments (continuous u, paper 5.4), whose parameters are
     then updated by maximum likelihood on the same batch (R uses them before the update);
  3. policy loss = -1/(BT) sum log q(a_t|s_t) (G_t - theta(s_t, t))
                   + sum_t lam_t * [model-based MI surrogate, eq. 4]
                   - beta_i * mean entropy            (exploration bonus, see below)
     baseline loss = 1/(BT) sum (theta(s_t, t) - G_t)^2; one Adam step on each;
  4. budget arms: projected dual ascent on lam (mipriv.lagrange).

The objective's units follow Algorithm 1: the reward term is averaged over B*T samples,
the MI term summed over t, i.e. phi maximises E[sum_t r_t]/T - sum_t lam_t I(a_t;u_t).

Exploration: the paper gives no exploration scheme; its authors' code adds an entropy bonus
(coefficient 10, annealed as 1/log(i+2)). Here beta_i = train.entropy_coef * schedule(i),
by default decaying linearly to 0 at ``train.entropy_until`` of training.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax

from mipriv.envs.base import is_tabular
from mipriv.estimators.discriminators import gaussian_mi, make_discriminator
from mipriv.estimators.model_based import model_based_mi_surrogate, reward_surrogate
from mipriv.exact import exact_metrics
from mipriv.information import plugin_mi_per_t
from mipriv.lagrange import LagrangeState, dual_ascent_update, init_lagrange
from mipriv.sampling import inverse_cdf_sample
from mipriv.networks import MLP, Critic, time_features


class Member(NamedTuple):
    """Per-member settings of a vmapped run (one trained policy)."""

    key: jax.Array  # PRNG key (from the seed)
    lam0: jax.Array  # float [T] initial (or fixed) multipliers
    eps: jax.Array  # float [T] budgets (unused when dual_lr = 0)
    dual_lr: jax.Array  # float scalar; 0 = fixed multipliers


@struct.dataclass
class TrainState:
    policy_params: dict
    critic_params: dict
    policy_opt: optax.OptState
    critic_opt: optax.OptState
    lagrange: LagrangeState
    key: jax.Array
    iteration: jax.Array  # int32 scalar
    discriminator: Any = ()  # the discriminator's state (parameters, optimizer); () for the tabular one


class Batch(NamedTuple):
    """B trajectories of length T."""

    obs: jax.Array  # float [B, T, O] env observation
    actions: jax.Array  # int [B, T]
    rewards: jax.Array  # float [B, T]
    u: jax.Array  # [B, T] sensitive state
    x: jax.Array  # [B, T] public state
    trans_logp: jax.Array  # float [B, T, A] log p(s_{t+1}|s_t, a') for every a'


def returns_to_go(rewards: jax.Array) -> jax.Array:
    """G_t = sum_{t'>=t} r_t' along axis 1 (undiscounted, Algorithm 1)."""
    return jnp.flip(jnp.cumsum(jnp.flip(rewards, 1), 1), 1)


def global_norm(tree) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


def scan_iterations(update, state, member, epochs: int, length: int, cycle: int = 1):
    """``length`` calls of ``update(state, member) -> (state, metrics)`` as one lax.scan (a compiled
    chunk); iterations at or past ``epochs`` leave the state unchanged and are marked inactive
    (``metrics["active"]``), so members that finish early idle while the rest train.

    ``cycle = q > 1`` (q divides ``length``): iterations come in groups of q, the first of each
    calling ``update(state, member, True)`` and the other q - 1 ``update(state, member, False)``
    (each traced once), e.g. MI-PPO's k-step unroll on every q-th iteration only (``mi.every``)."""

    def one(s, fn):
        new, metrics = fn(s, member)
        active = s.iteration < epochs
        new = jax.tree.map(lambda a, b: jnp.where(active, a, b), new, s)
        metrics["iteration"] = s.iteration
        metrics["active"] = active
        return new, metrics

    if cycle == 1:
        return jax.lax.scan(lambda s, _: one(s, update), state, None, length=length)
    if length % cycle:
        raise ValueError(f"a chunk of {length} iterations is not a whole number of cycles of {cycle}")

    def group(s, _):
        s, first = one(s, lambda s1, mb: update(s1, mb, True))
        s, rest = jax.lax.scan(lambda s2, _: one(s2, lambda s3, mb: update(s3, mb, False)), s, None,
                               length=cycle - 1)
        return s, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rest)

    state, metrics = jax.lax.scan(group, state, None, length=length // cycle)
    return state, jax.tree.map(lambda x: x.reshape((length,) + x.shape[2:]), metrics)


def entropy_schedule(iteration, epochs: int, coef: float, kind: str, until: float):
    i = jnp.asarray(iteration, jnp.float32)
    if kind == "constant":
        return jnp.asarray(coef, jnp.float32)
    if kind == "inv_log":
        return coef / jnp.log(i + 2.0)
    if kind == "linear":
        end = max(until * epochs, 1.0)
        return coef * jnp.clip(1.0 - i / end, 0.0, 1.0)
    raise ValueError(f"unknown entropy schedule {kind!r}")


def rollout(env, log_pi_fn, key, n: int) -> Batch:
    """n trajectories of ``env`` under log q(.|s_t) = log_pi_fn(obs [n, O], t) (float [n, A]).

    One lax.scan over t, vectorised over the n trajectories.
    """
    k_reset, k_steps = jax.random.split(key)
    s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))
    actions_all = jnp.arange(env.num_actions)
    trans_all = lambda s, sn: jax.vmap(lambda a: env.transition_log_prob(s, a, sn))(actions_all)

    def step(s, inp):
        t, k_s, uniform = inp
        obs = jax.vmap(env.observe)(s)
        a = inverse_cdf_sample(jnp.exp(log_pi_fn(obs, t)), uniform)
        s_next, r = jax.vmap(env.step)(jax.random.split(k_s, n), s, a)
        out = (obs, a, r, jax.vmap(env.sensitive)(s), jax.vmap(env.public)(s), jax.vmap(trans_all)(s, s_next))
        return s_next, out

    k_steps, k_actions = jax.random.split(k_steps)
    xs = (jnp.arange(env.horizon), jax.random.split(k_steps, env.horizon), jax.random.uniform(k_actions, (env.horizon, n)))
    _, (obs, a, r, u, x, trans) = jax.lax.scan(step, s0, xs)
    swap = lambda z: jnp.swapaxes(z, 0, 1)
    return Batch(swap(obs), swap(a), swap(r), swap(u), swap(x), swap(trans))


class ScorePG:
    """Algorithm 1 for an env implementing the protocol with a dynamics model (discrete or continuous u)."""

    def __init__(self, env, cfg):
        self.env = env
        self.T = int(env.horizon)
        self.A = int(env.num_actions)
        self.num_u = env.num_u
        self.cfg = cfg
        self.B = int(cfg.train.batch_size)
        self.epochs = int(cfg.train.epochs)
        self.chunk = int(cfg.train.log_every)
        self.time_input = bool(cfg.policy.time_input)
        self.policy_net = MLP(tuple(cfg.policy.hidden), self.A)
        self.critic_net = Critic(tuple(cfg.policy.critic_hidden))
        self.policy_tx = optax.adam(cfg.train.lr)
        self.critic_tx = optax.adam(cfg.train.critic_lr)
        self.variant = str(cfg.estimator.variant)
        self.tabular = is_tabular(env)
        self.discriminator = make_discriminator(cfg, env)

    def epochs_dependence(self) -> str | None:
        """What of training depends on train.epochs (``run --resume --epochs`` warns of it), or None."""
        if self.cfg.train.entropy_schedule == "linear":
            return "train.entropy_schedule=linear decays the entropy bonus over train.epochs"
        return None

    # ---------------------------------------------------------------- network inputs
    def _with_time(self, obs, t):
        tf = jnp.broadcast_to(time_features(t, self.T), obs.shape[:-1] + (self.T,))
        return jnp.concatenate([obs, tf], -1)

    def policy_input(self, obs, t):
        return self._with_time(obs, t) if self.time_input else obs

    def critic_input(self, obs, t):
        return self._with_time(obs, t)

    def log_pi(self, params, obs, t):
        """float [..., A] log q(.|s_t)."""
        return jax.nn.log_softmax(self.policy_net.apply(params, self.policy_input(obs, t)))

    # ------------------------------------------------------------------------- init
    def init(self, member: Member) -> TrainState:
        k_pi, k_v, key = jax.random.split(member.key, 3)
        obs = jnp.zeros((self.env.obs_size,))
        pp = self.policy_net.init(k_pi, self.policy_input(obs, 0))
        vp = self.critic_net.init(k_v, self.critic_input(obs, 0))
        return TrainState(
            policy_params=pp,
            critic_params=vp,
            policy_opt=self.policy_tx.init(pp),
            critic_opt=self.critic_tx.init(vp),
            lagrange=init_lagrange(member.lam0),
            key=key,
            iteration=jnp.asarray(0, jnp.int32),
            discriminator=self.discriminator.init(jax.random.fold_in(member.key, 1)),
        )

    # ---------------------------------------------------------------------- rollout
    def rollout(self, params, key, n: int) -> Batch:
        return rollout(self.env, lambda obs, t: self.log_pi(params, obs, t), key, n)

    # ------------------------------------------------------------------------ update
    def update(self, state: TrainState, member: Member):
        cfg = self.cfg
        key, k_roll, k_est = jax.random.split(state.key, 3)
        batch = self.rollout(state.policy_params, k_roll, self.B)
        disc = self.discriminator
        ratio = disc.log_ratio(state.discriminator, batch.actions, batch.u)  # [B, T]
        mi_batch, mi_for_dual = disc.batch_mi(state.discriminator, batch.actions, batch.u)  # [T] each
        disc_state, disc_metrics = disc.update(state.discriminator, batch.actions, batch.u)
        beta = entropy_schedule(
            state.iteration, self.epochs, cfg.train.entropy_coef, cfg.train.entropy_schedule, cfg.train.entropy_until
        )
        lam = state.lagrange.lam

        def mi_term(log_pi, log_pi_a):
            return model_based_mi_surrogate(
                log_pi,
                batch.actions,
                batch.trans_logp,
                ratio,
                lam,
                variant=self.variant,
                baseline=cfg.estimator.mi_baseline,
                key=k_est,
            )

        pp, vp, opt_pi, opt_v, info = self.policy_critic_step(state, batch, mi_term, beta)

        lagrange = self.dual_step(state, member, mi_for_dual)
        new_state = TrainState(
            policy_params=pp,
            critic_params=vp,
            policy_opt=opt_pi,
            critic_opt=opt_v,
            lagrange=lagrange,
            key=key,
            iteration=state.iteration + 1,
            discriminator=disc_state,
        )
        metrics = {
            "return": jnp.mean(jnp.sum(batch.rewards, 1)),
            "mi_batch": mi_batch,
            "lam": lam,
            "entropy_coef": beta,
            **info,
            **disc_metrics,
        }
        return new_state, metrics

    def dual_step(self, state, member: Member, mi_estimate) -> LagrangeState:
        """Projected dual ascent on lambda every ``lagrange.dual_every`` iterations (fixed-lambda
        members have dual_lr = 0); ``mi_estimate`` has lambda's shape."""
        cfg = self.cfg
        do_dual = (state.iteration % cfg.lagrange.dual_every) == 0
        return dual_ascent_update(
            state.lagrange,
            mi_estimate,
            member.eps,
            jnp.where(do_dual, member.dual_lr, 0.0),
            cfg.lagrange.lam_max,
            cfg.lagrange.mi_ema,
            first=state.iteration == 0,
        )

    def policy_critic_step(self, state, batch: Batch, mi_term, beta):
        """One Adam step on the policy and on the baseline (Algorithm 1 / 2, step 3):
        policy loss = -1/(BT) sum log q(a_t|s_t) (G_t - theta(s_t, t)) + mi_term(log_pi, log_pi_a)
        - beta * entropy; baseline loss = 1/(BT) sum (theta - G_t)^2. ``mi_term`` is the
        estimator's surrogate (its gradient is lam * grad I). Returns the new policy and
        baseline parameters, their optimiser states and the losses (metrics)."""
        cfg = self.cfg
        ts = jnp.arange(self.T)
        g = returns_to_go(batch.rewards)
        critic_in = self.critic_input(batch.obs, ts[None, :])

        def policy_loss(pp, vp):
            log_pi = self.log_pi(pp, batch.obs, ts[None, :])
            log_pi_a = jnp.take_along_axis(log_pi, batch.actions[..., None], -1)[..., 0]
            adv = g - self.critic_net.apply(vp, critic_in)
            l_reward = -reward_surrogate(log_pi_a, adv)
            l_mi = mi_term(log_pi, log_pi_a)
            entropy = -jnp.mean(jnp.sum(jnp.exp(log_pi) * log_pi, -1))
            loss = l_reward + l_mi - beta * entropy
            loss = jnp.where(state.iteration == cfg.debug.nan_at_iteration, jnp.nan, 1.0) * loss  # fault injection
            return loss, (entropy, l_reward, l_mi)

        def critic_loss(vp):
            return jnp.mean((self.critic_net.apply(vp, critic_in) - g) ** 2)

        (loss_pi, (entropy, l_reward, l_mi)), grads_pi = jax.value_and_grad(policy_loss, has_aux=True)(
            state.policy_params, state.critic_params
        )
        loss_v, grads_v = jax.value_and_grad(critic_loss)(state.critic_params)
        upd_pi, opt_pi = self.policy_tx.update(grads_pi, state.policy_opt, state.policy_params)
        upd_v, opt_v = self.critic_tx.update(grads_v, state.critic_opt, state.critic_params)
        info = {"entropy": entropy, "loss_policy": loss_pi, "loss_reward": l_reward, "loss_mi": l_mi,
                "loss_critic": loss_v, "grad_norm": global_norm(grads_pi)}
        return (optax.apply_updates(state.policy_params, upd_pi), optax.apply_updates(state.critic_params, upd_v),
                opt_pi, opt_v, info)

    def run_chunk(self, state: TrainState, member: Member):
        """``train.log_every`` iterations as one lax.scan; iterations past ``train.epochs`` are no-ops."""
        state, metrics = scan_iterations(self.update, state, member, self.epochs, self.chunk)
        summary = self.exact(state.policy_params) if self.tabular else {}
        return state, metrics, summary

    # -------------------------------------------------------------------- evaluation
    def policy_table(self, params) -> jax.Array:
        """float [T, S, A] q(a|s) at every timestep (tabular envs)."""
        obs = self.env.observe_all()
        return jax.vmap(lambda t: jnp.exp(self.log_pi(params, obs, t)))(jnp.arange(self.T))

    def exact(self, params) -> dict:
        pi = self.policy_table(params)
        m = exact_metrics(self.env.tabular(), pi, self.num_u)
        return {"return": m.expected_return, "mi_per_t": m.mi_per_t, "action_given_u": m.action_given_u,
                "policy": jnp.mean(pi, axis=0)}

    def evaluate(self, params, key, episodes: int, keep: int):
        """Monte-Carlo evaluation: sampled return and I(a_t;u_t); the first ``keep`` episodes.

        Discrete u: plug-in I(a_t;u_t). Continuous u: the Gaussian-discriminator MI of a
        discriminator fitted afresh (to convergence, in closed form) on the evaluation episodes,
        :func:`gaussian_mi`, plus the per-t variances of u and x; the episodes' (a, u) go to
        :meth:`finish_evaluation` for the nonparametric estimate outside jit.
        """
        return self.evaluation(params, self.rollout(params, key, episodes), keep)

    def evaluation(self, params, batch: Batch, keep: int) -> dict:
        """The figures of :meth:`evaluate` from its evaluation episodes ``batch``."""
        ret = jnp.sum(batch.rewards, 1)
        if self.num_u is None:
            extra = {"mi_per_t": gaussian_mi(batch.actions, batch.u, self.A), "u_var_per_t": jnp.var(batch.u, 0),
                     "x_var_per_t": jnp.var(batch.x, 0), "mi_samples": {"a": batch.actions, "u": batch.u}}
        else:
            extra = {"mi_per_t": plugin_mi_per_t(batch.actions, batch.u, self.A, self.num_u)}
        out = {
            "return_mean": jnp.mean(ret),
            "return_std": jnp.std(ret),
            **extra,
            "trajectories": {
                "u": batch.u[:keep],
                "x": batch.x[:keep],
                "a": batch.actions[:keep],
                "r": batch.rewards[:keep],
            },
        }
        if self.tabular:
            out["exact"] = self.exact(params)
        return out

    def finish_evaluation(self, ev: dict) -> dict:
        """Host-side (NumPy) part of one member's evaluation, continuous u: the Ross (2014)
        k-nearest-neighbour estimate of I(a_t;u_t) per t (no Gaussian assumption), which
        replaces the episodes' (a, u) samples."""
        if "mi_samples" not in ev:
            return ev
        import numpy as np

        from mipriv.mi_estimators import knn_mi_discrete

        ev = dict(ev)
        samples = ev.pop("mi_samples")
        a, u = np.asarray(samples["a"]), np.asarray(samples["u"])
        # knn_mi_discrete(continuous, discrete): u_t is the continuous variable, a_t the label
        ev["mi_per_t_knn"] = np.asarray([knn_mi_discrete(u[:, t], a[:, t]) for t in range(a.shape[1])])
        ev["mi_estimator"] = "Gaussian discriminator, ML fit on evaluation rollouts (kNN: Ross, k=3)"
        return ev
