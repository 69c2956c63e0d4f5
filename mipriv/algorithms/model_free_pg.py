"""Model-free MI-constrained policy gradients (paper section 3.3 / 4.2, Algorithm 2).

The constraint is on the whole trajectory, I(tau_a, tau_x; tau_u) <= eps, which needs no
dynamics model: with a learned predictor p_psi(tau_u | tau_a, tau_x) of the sensitive
trajectory from the actions and the public states,

    R_psi(tau) = log p_psi(tau_u | tau_a, tau_x) - log p(tau_u),
    grad_phi E[R_psi] = E[ R_psi(tau) sum_t grad log q_phi(a_t|s_t) ]       (section 3.3)

One iteration (Algorithm 2 with n = ``model_free.predictor_steps``, m = 1):
  1. n maximum-likelihood steps on psi, each on a fresh batch of B trajectories;
  2. a fresh batch; R_psi(tau) for each trajectory, p(tau_u) the batch's smoothed frequency
     of u (u is constant over an episode here, so tau_u = u);
  3. policy loss = -1/(BT) sum log q(a_t|s_t)(G_t - theta(s_t, t))
                   + lam * 1/B sum_b (R_psi(tau_b) - baseline_b) sum_t log q(a_t|s_t)
                   - beta_i * entropy;
     the baseline is the leave-one-out mean of R (unbiased); one Adam step each on phi, theta;
  4. budget arms: projected dual ascent on the single multiplier with the batch mean of R.

There is one constraint per trajectory, so lam has one entry (arms give ``lam: [value]``).
The bound is loose on u-shielded MDPs (paper appendix): with the customer env's
x_1 ~ N(2u, 0.5^2), I(tau_a, tau_x; u) >= I(x_1; u) = 0.633 nats whatever the policy does.
"""

from __future__ import annotations

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax

from mipriv.algorithms.score_pg import Batch, ScorePG, entropy_schedule
from mipriv.estimators.model_free import model_free_mi_surrogate, trajectory_features
from mipriv.lagrange import LagrangeState, init_lagrange
from mipriv.networks import MLP


@struct.dataclass
class ModelFreeTrainState:
    policy_params: dict
    critic_params: dict
    predictor_params: dict
    policy_opt: optax.OptState
    critic_opt: optax.OptState
    predictor_opt: optax.OptState
    lagrange: LagrangeState
    key: jax.Array
    iteration: jax.Array  # int32 scalar


def log_marginal(u: jax.Array, num_u: int, pseudocount: float) -> jax.Array:
    """float [B] log p(u_b) from the batch's frequencies with additive smoothing."""
    counts = jnp.bincount(u, length=num_u).astype(jnp.float32) + pseudocount
    return jnp.log(counts / jnp.sum(counts))[u]


class ModelFreePG(ScorePG):
    """Algorithm 2 for an env with discrete, episode-constant u (no dynamics model needed)."""

    def __init__(self, env, cfg, mf):
        super().__init__(env, cfg)
        self.mf = mf
        self.predictor_net = MLP(tuple(mf.predictor_hidden), self.num_u, out_scale=1.0)
        self.predictor_tx = optax.adam(mf.predictor_lr)
        self.n_pred = int(mf.predictor_steps)

    # ---------------------------------------------------------------------- predictor
    def features(self, batch: Batch) -> jax.Array:
        return trajectory_features(batch.x, batch.actions, self.A)

    def predictor_log_prob(self, params, batch: Batch) -> jax.Array:
        """float [B] log p_psi(u | tau_a, tau_x)."""
        logits = self.predictor_net.apply(params, self.features(batch))
        return jnp.take_along_axis(jax.nn.log_softmax(logits), batch.u[:, :1], -1)[:, 0]

    def init(self, member) -> ModelFreeTrainState:
        base = super().init(member)
        k_psi, key = jax.random.split(base.key)
        feats = jnp.zeros((1, self.T * (1 + self.A)))
        pp = self.predictor_net.init(k_psi, feats)
        return ModelFreeTrainState(
            policy_params=base.policy_params, critic_params=base.critic_params, predictor_params=pp,
            policy_opt=base.policy_opt, critic_opt=base.critic_opt, predictor_opt=self.predictor_tx.init(pp),
            lagrange=init_lagrange(member.lam0), key=key, iteration=base.iteration,
        )

    # ------------------------------------------------------------------------ update
    def update(self, state: ModelFreeTrainState, member):
        cfg = self.cfg
        key, k_pred, k_roll = jax.random.split(state.key, 3)

        def predictor_step(carry, k):  # Algorithm 2, first inner loop
            params, opt = carry
            b = self.rollout(state.policy_params, k, self.B)
            loss, g = jax.value_and_grad(lambda p: -jnp.mean(self.predictor_log_prob(p, b)))(params)
            upd, opt = self.predictor_tx.update(g, opt, params)
            return (optax.apply_updates(params, upd), opt), loss

        (pred_params, pred_opt), pred_losses = jax.lax.scan(
            predictor_step, (state.predictor_params, state.predictor_opt), jax.random.split(k_pred, self.n_pred))

        batch = self.rollout(state.policy_params, k_roll, self.B)
        u = batch.u[:, 0]
        ratio = self.predictor_log_prob(pred_params, batch) - log_marginal(u, self.num_u, self.mf.pseudocount)  # [B]
        mi_estimate = jnp.mean(ratio)
        beta = entropy_schedule(
            state.iteration, self.epochs, cfg.train.entropy_coef, cfg.train.entropy_schedule, cfg.train.entropy_until
        )
        lam = state.lagrange.lam  # float [1]

        def mi_term(log_pi, log_pi_a):
            return model_free_mi_surrogate(log_pi_a, ratio, lam[0], baseline=cfg.estimator.mi_baseline)

        pp, vp, opt_pi, opt_v, info = self.policy_critic_step(state, batch, mi_term, beta)
        lagrange = self.dual_step(state, member, mi_estimate[None])
        new_state = ModelFreeTrainState(
            policy_params=pp,
            critic_params=vp,
            predictor_params=pred_params,
            policy_opt=opt_pi,
            critic_opt=opt_v,
            predictor_opt=pred_opt,
            lagrange=lagrange,
            key=key,
            iteration=state.iteration + 1,
        )
        metrics = {
            "return": jnp.mean(jnp.sum(batch.rewards, 1)),
            "mi_batch": mi_estimate[None],  # the predictor's estimate of I(tau_a, tau_x; tau_u)
            "lam": lam,
            "entropy_coef": beta,
            **info,
            "loss_predictor": jnp.mean(pred_losses),
        }
        return new_state, metrics

    # -------------------------------------------------------------------- evaluation
    def trajectory_mi(self, params, batch: Batch) -> jax.Array:
        """Monte-Carlo I(u; tau_a, tau_x) from the exact likelihoods p(tau|u') of an env with
        ``trajectory_log_prob`` (no learned predictor):
        mean_b [log p(tau_b|u_b) - log sum_u' p(u') p(tau_b|u')], p(u') uniform."""
        log_pi_fn = lambda obs, t: self.log_pi(params, obs, t)
        per_u = jax.vmap(lambda u: jax.vmap(lambda x, a: self.env.trajectory_log_prob(log_pi_fn, x, a, u))(
            batch.x, batch.actions))(jnp.arange(self.num_u))  # [U, B]
        own = jnp.take_along_axis(per_u, batch.u[None, :, 0], 0)[0]
        marginal = jax.scipy.special.logsumexp(per_u, axis=0) - jnp.log(self.num_u)
        return jnp.mean(own - marginal)

    def evaluation(self, params, batch: Batch, keep: int) -> dict:
        """ScorePG's evaluation plus every episode's public trajectory (x, a) and u, from which
        the experiment estimates I(tau_a, tau_x; u) with a predictor trained afresh, and (envs
        with ``trajectory_log_prob``) the exact-likelihood Monte-Carlo value."""
        out = super().evaluation(params, batch, keep)
        out["public"] = {"x": batch.x, "a": batch.actions, "u": batch.u[:, 0]}
        if hasattr(self.env, "trajectory_log_prob"):
            out["mi_traj_exact"] = self.trajectory_mi(params, batch)
        return out
