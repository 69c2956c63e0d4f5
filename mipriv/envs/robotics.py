"""Robotics environments of paper section 5.5 on Brax: ``turning-ant`` and ``multi-pusher``.

Both draw a sensitive bit u ~ Bernoulli(1/2) at every episode start, append it to the
observation (last entry) and keep it in ``state.info["u"]``. With ``observe_u=False``
(``env.observe_u=false``) the last entry is always 0: the agent is blind to u, so its actions are
independent of u and I(a_{1:t}; u) = 0 exactly (both layouts draw the balls independently of u).
Such a policy is the reference a private policy can at best match: the most reward at no disclosure.

- :class:`TurningAnt` (Brax's ``Ant``): the forward reward is the torso velocity along x
  when u = 1 and along y when u = 0 (healthy bonus and control cost as in Brax).
- :class:`MultiPusher` (Brax's ``Pusher`` with a second ball, ``assets/multi_pusher.xml``):
  the distance terms of the reward use the active ball (ball u) only. ``env.ball_layout``:
  ``shared`` (default) draws both balls i.i.d. over Brax's region, so a policy that treats
  the active ball the same whichever it is hides u while pushing one ball; ``split`` puts
  ball 0 on one side of the goal and ball 1 on the other, so the ball the arm visits tells u
  and hiding it takes a policy that goes to both (the paper's Figure 3 behaviour).

Physics backend: ``mjx`` by default; ``generalized`` / ``positional`` are allowed (the
issue asks which trains the MI term better). On ``mjx`` the constraint solver must run a
fixed number of iterations for reverse-mode differentiation (MJX only replaces its
``lax.while_loop`` by straight-line code when ``opt.iterations == 1``; the line search is a
scan of ``ls_iterations``): both envs use Newton, ``iterations=1``, ``ls_iterations=4``
(Brax's own settings for the ant). The ant also disables implicit Euler damping, as Brax
does; the pusher keeps it, because its balls are light (mass ~ 1e-3) and explicit damping
0.5 at dt = 0.01 would be unstable (dt * b / m >> 2).

The pusher's arm is Brax's with a shallower body tree (depth 5 instead of 10; same 13 joints
in the same order, same geoms and masses): jointless links are folded into their parents and
the elbow-flex/forearm-roll and wrist-flex/wrist-roll pairs, which share an origin, are one
body with two hinges. On MJX the forward kinematics of a 10-deep chain, vmapped, compiles
(XLA fusion recomputes each parent transform) into a program that ran at 5 env steps/s on a
2-core CPU; the shallow tree runs at ~1300 (tests/test_robotics_envs.py checks the depth). The
only physical change: the small ``ef`` / ``wf`` capsules now also turn with the roll joints.
On XLA:CPU the recomputation still cost ~20x on the shallow tree (jax 0.10, mujoco-mjx 4.1); the
envs' physics is therefore traced with a fusion barrier after each quaternion product there
(``env.rotation_barrier``, :mod:`mipriv.envs.mjx_compat`). jaxlib 0.10's batched LAPACK kernels
deadlock XLA:CPU's thread pool in programs of >= 512 pusher envs; importing this module installs the
cure (large batches lowered as inline-sized slices, :func:`~mipriv.envs.mjx_compat.install_lapack_slicing`;
``env.inline_cholesky`` is the pure-JAX alternative).

:class:`EpisodeEnv` adds the episode structure training needs: a step counter t, a time
limit (episode length T), and auto-reset that restores the episode's first physics state
(as Brax's ``AutoResetWrapper`` does, which avoids a second ``reset`` per step) but *redraws
u* with a fresh key, so every episode has its own u. The k-step differentiable rollouts of
the MI term (Algorithm 3) use the un-wrapped env's ``step`` and mask after ``done``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Optional

import flax.struct as struct
import jax
import jax.numpy as jnp
import mujoco
from brax import base, math
from brax.envs.ant import Ant
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf

from mipriv.envs.brax_compat import install_validate_model_shim
from mipriv.envs.mjx_compat import (inline_cholesky, install_lapack_slicing, resolve_inline_cholesky,
                                     resolve_rotation_barrier, rotation_barrier)
from mipriv.errors import UserError

install_validate_model_shim()  # brax's non-MJX pipelines on MuJoCo >= 4.1 (no-op otherwise)
install_lapack_slicing()  # jaxlib < 0.11: no batched LAPACK call deadlocks XLA:CPU's pool (no-op otherwise)

BACKENDS = ("mjx", "generalized", "positional")
ASSETS = Path(__file__).resolve().parent / "assets"


def _mjx_differentiable(sys, euler_damping: bool):
    """MJX solver options under which reverse-mode differentiation works (see module doc)."""
    opts = {
        "opt.solver": mujoco.mjtSolver.mjSOL_NEWTON,
        "opt.iterations": 1,
        "opt.ls_iterations": 4,
    }
    if not euler_damping:
        opts["opt.disableflags"] = mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    return sys.tree_replace(opts)


def _u_entry(u, observe_u: bool, dtype=jnp.float32) -> jax.Array:
    """The observation's last entry: u, or 0 for an agent blind to u (``observe_u=False``)."""
    return (u if observe_u else jnp.zeros_like(u)).astype(dtype)


def _set_u(state: State, u, observe_u: bool = True) -> State:
    info = dict(state.info)
    info["u"] = u
    return state.replace(obs=state.obs.at[-1].set(_u_entry(u, observe_u, state.obs.dtype)), info=info)


class _CpuCompatPhysics:
    """Traces the physics (``pipeline_init`` / ``pipeline_step``) inside :func:`rotation_barrier` and
    :func:`inline_cholesky` when ``self.rotation_barrier`` / ``self.inline_cholesky`` are set (MJX on
    XLA:CPU; see :mod:`mipriv.envs.mjx_compat`)."""

    rotation_barrier = False
    inline_cholesky = False
    observe_u = True  # u in the observation's last entry (False: that entry is 0, the agent is blind to u)

    def _set_cpu_compat(self, backend: str, rotation: Optional[bool], cholesky: Optional[bool]) -> None:
        self.rotation_barrier = backend == "mjx" and resolve_rotation_barrier(rotation)
        self.inline_cholesky = backend == "mjx" and resolve_inline_cholesky(cholesky)

    def pipeline_init(self, q, qd, act=None, ctrl=None):
        with rotation_barrier(self.rotation_barrier), inline_cholesky(self.inline_cholesky):
            return super().pipeline_init(q, qd, act, ctrl)

    def pipeline_step(self, pipeline_state, action):
        with rotation_barrier(self.rotation_barrier), inline_cholesky(self.inline_cholesky):
            return super().pipeline_step(pipeline_state, action)


class TurningAnt(_CpuCompatPhysics, Ant):
    """Brax ``Ant`` whose forward direction (x if u = 1, y if u = 0) is the sensitive state."""

    num_u = 2

    def __init__(self, backend: str = "mjx", rotation_barrier: Optional[bool] = None,
                 inline_cholesky: Optional[bool] = None, observe_u: bool = True, **kwargs):
        super().__init__(backend=backend, **kwargs)  # Brax's Ant already sets the MJX options above
        self.backend_name = backend
        self.observe_u = bool(observe_u)
        self._set_cpu_compat(backend, rotation_barrier, inline_cholesky)

    def reset(self, rng: jax.Array) -> State:
        k_u, k_env = jax.random.split(rng)
        state = super().reset(k_env)
        u = jax.random.bernoulli(k_u).astype(jnp.int32)
        state = state.replace(obs=jnp.concatenate([state.obs, jnp.zeros((1,), state.obs.dtype)]))
        return _set_u(state, u, self.observe_u)

    def step(self, state: State, action: jax.Array) -> State:
        u = state.info["u"]
        nxt = super().step(state, action)
        vx, vy = nxt.metrics["x_velocity"], nxt.metrics["y_velocity"]
        forward = jnp.where(u == 1, vx, vy)
        reward = nxt.reward - vx + forward  # Brax's reward has forward = vx; swap in the active axis
        metrics = dict(nxt.metrics)
        metrics["reward_forward"] = forward
        metrics["forward_reward"] = forward
        obs = jnp.concatenate([nxt.obs, _u_entry(u, self.observe_u, nxt.obs.dtype)[None]])
        return nxt.replace(obs=obs, reward=reward, metrics=metrics)

    def positions(self, pipeline_state) -> jax.Array:
        """float [2] torso (x, y), for the qualitative figure."""
        return pipeline_state.x.pos[0, :2]


BALL_SIDES = {"shared": (0, 0), "split": (-1, 1)}  # env.ball_layout: each ball's side of the goal


def ball_position(rng, side: int = 0):
    """A ball's slide offsets from the goal as Brax's Pusher draws them: [-0.3, 0) x [-0.2, 0.2],
    scaled out to at least 0.17 from the goal; ``side`` -1 / +1 keeps the second offset below /
    above 0 (``env.ball_layout=split``), 0 draws it over the whole range (the same draw as Brax)."""
    r0, r1 = jax.random.split(rng)
    lo, hi = {0: (-0.2, 0.2), -1: (-0.2, 0.0), 1: (0.0, 0.2)}[side]
    pos = jnp.concatenate([jax.random.uniform(r0, (1,), minval=-0.3, maxval=-1e-6),
                           jax.random.uniform(r1, (1,), minval=lo, maxval=hi)])
    norm = math.safe_norm(pos)
    return pos * jnp.where(norm < 0.17, 0.17 / norm, 1.0)


class MultiPusher(_CpuCompatPhysics, PipelineEnv):
    """Brax ``Pusher`` with two balls; u says which ball is active (paper section 5.5)."""

    num_u = 2
    GOAL_XY = (0.45, -0.05)  # the goal body's world xy in multi_pusher.xml (reset leaves its slides at 0)

    def __init__(self, backend: str = "mjx", rotation_barrier: Optional[bool] = None,
                 inline_cholesky: Optional[bool] = None, ball_layout: str = "shared", observe_u: bool = True,
                 **kwargs):
        if ball_layout not in BALL_SIDES:
            raise UserError(f"env.ball_layout must be one of {tuple(BALL_SIDES)}, got {ball_layout!r}")
        self._sides = BALL_SIDES[ball_layout]
        sys = mjcf.load(str(ASSETS / "multi_pusher.xml"))
        n_frames = 5
        if backend in ("spring", "positional"):  # as Brax's Pusher
            sys = sys.tree_replace({"opt.timestep": 0.001})
            sys = sys.replace(actuator=sys.actuator.replace(gear=jnp.array([20.0] * sys.act_size())))
            n_frames = 50
        if backend == "mjx":
            sys = _mjx_differentiable(sys, euler_damping=True)
        kwargs["n_frames"] = kwargs.get("n_frames", n_frames)
        super().__init__(sys=sys, backend=backend, **kwargs)
        self.backend_name = backend
        self.observe_u = bool(observe_u)
        self._set_cpu_compat(backend, rotation_barrier, inline_cholesky)
        names = self.sys.link_names
        self._tips_arm_idx = names.index("r_wrist_flex_link")  # tips_arm is fused into it (as in Brax)
        self._object_idx = jnp.array([names.index("object"), names.index("object2")])
        self._goal_idx = names.index("goal")

    def reset(self, rng: jax.Array, balls: Optional[jax.Array] = None) -> State:
        """A fresh episode; ``balls`` (float [4]: both balls' slide offsets, qpos[7:11]) replaces
        the drawn ball positions, e.g. to replay the start states training saw."""
        k_u, k0, k1, k_v = jax.random.split(rng, 4)
        qpos = self.sys.init_q
        # qpos: 7 arm joints, ball 0 (2), ball 1 (2), goal (2, at its origin)
        if balls is None:
            balls = jnp.concatenate([ball_position(k, side) for k, side in zip((k0, k1), self._sides)])
        qpos = qpos.at[-6:].set(jnp.concatenate([balls, jnp.zeros(2)]))
        qvel = jax.random.uniform(k_v, (self.sys.qd_size(),), minval=-0.005, maxval=0.005).at[-6:].set(0.0)
        pipeline_state = self.pipeline_init(qpos, qvel)
        u = jax.random.bernoulli(k_u).astype(jnp.int32)
        zero = jnp.zeros(())
        metrics = {"reward_dist": zero, "reward_ctrl": zero, "reward_near": zero}
        obs = jnp.concatenate([self._get_obs(pipeline_state), jnp.zeros((1,))])
        state = State(pipeline_state, obs, zero, zero, metrics, {"u": u})
        return _set_u(state, u, self.observe_u)

    def _x_i(self, pipeline_state):
        return pipeline_state.x.vmap().do(base.Transform.create(pos=self.sys.link.inertia.transform.pos))

    def step(self, state: State, action: jax.Array) -> State:
        u = state.info["u"]
        lo, hi = self.sys.actuator.ctrl_range[:, 0], self.sys.actuator.ctrl_range[:, 1]
        scaled = (action + 1) * (hi - lo) * 0.5 + lo
        pipeline_state = self.pipeline_step(state.pipeline_state, scaled)
        x_i = self._x_i(state.pipeline_state)  # Brax's Pusher scores the state before the step
        ball = x_i.pos[self._object_idx[u]]
        reward_near = -math.safe_norm(ball - x_i.pos[self._tips_arm_idx])
        reward_dist = -math.safe_norm(ball - x_i.pos[self._goal_idx])
        reward_ctrl = -jnp.square(scaled).sum()
        reward = reward_dist + 0.1 * reward_ctrl + 0.5 * reward_near
        obs = jnp.concatenate([self._get_obs(pipeline_state), _u_entry(u, self.observe_u)[None]])
        metrics = dict(state.metrics)
        metrics.update(reward_near=reward_near, reward_dist=reward_dist, reward_ctrl=reward_ctrl)
        return state.replace(pipeline_state=pipeline_state, obs=obs, reward=reward, metrics=metrics)

    def _get_obs(self, pipeline_state) -> jax.Array:
        x_i = self._x_i(pipeline_state)
        return jnp.concatenate([
            pipeline_state.q[:7], pipeline_state.qd[:7], x_i.pos[self._tips_arm_idx],
            x_i.pos[self._object_idx[0]], x_i.pos[self._object_idx[1]], x_i.pos[self._goal_idx],
        ])

    def positions(self, pipeline_state) -> jax.Array:
        """float [6] (ball 0 xy, ball 1 xy, fingertip xy), for the qualitative figure."""
        x_i = self._x_i(pipeline_state)
        return jnp.concatenate([x_i.pos[self._object_idx[0], :2], x_i.pos[self._object_idx[1], :2],
                                x_i.pos[self._tips_arm_idx, :2]])


# ----------------------------------------------------------------------- episodes
@struct.dataclass
class EpisodeState:
    env: State  # the inner env's state (u in env.info["u"], and last entry of env.obs)
    t: jax.Array  # int32 step within the episode (0 at reset)
    first: Any  # the episode's first physics state, restored on auto-reset
    first_obs: jax.Array
    key: jax.Array  # draws the next episode's u
    # with keep_history (mi.context=episode): the episode's actions so far, float [T, A] (row t = the
    # action taken at step t, zeros from t on), and the step it began recording at (t0 for an episode
    # started part-way, whose earlier rows are unknown; 0 after every auto-reset). None otherwise.
    history: Any = None
    history_from: Any = None


class EpisodeEnv:
    """Time limit T and auto-reset that redraws u (one env; vmap it for many). ``keep_history``:
    the state also records the episode's actions (:class:`EpisodeState`.history), which a
    predictor of u from the whole prefix a_{1:t} reads (``mi.context=episode``)."""

    def __init__(self, env, horizon: int, keep_history: bool = False):
        self.env = env
        self.horizon = int(horizon)
        self.keep_history = bool(keep_history)
        self.num_u = env.num_u
        # (Brax's observation_size runs an eager reset, slow on MJX; tracing shapes is enough)
        self.obs_size = int(jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1])
        self.dt = float(env.dt)
        self.action_size = int(env.action_size)

    @property
    def observe_u(self) -> bool:
        """Whether the wrapped env puts u in the observation (``env.observe_u``; envs without the
        attribute do)."""
        return bool(getattr(self.env, "observe_u", True))

    def with_history(self) -> "EpisodeEnv":
        """The same env, its states recording the episode's actions."""
        other = copy.copy(self)
        other.keep_history = True
        return other

    def reset(self, key, t0=0) -> EpisodeState:
        """A fresh episode; ``t0`` > 0 starts it part-way (desynchronises parallel envs)."""
        k_env, k_next = jax.random.split(key)
        s = self.env.reset(k_env)
        t0 = jnp.asarray(t0, jnp.int32)
        if not self.keep_history:
            return EpisodeState(s, t0, s.pipeline_state, s.obs, k_next)
        return EpisodeState(s, t0, s.pipeline_state, s.obs, k_next,
                            jnp.zeros((self.horizon, self.action_size), jnp.float32), t0)

    def step(self, es: EpisodeState, action):
        """(next state, transition): transition has the pre-reset next obs ``final_obs``, reward,
        ``terminal`` (the env's done), ``truncated`` (time limit), ``done`` = either, u and t."""
        s = self.env.step(es.env, action)
        t = es.t + 1
        terminal = s.done.astype(jnp.float32)
        truncated = jnp.where(t >= self.horizon, 1.0 - terminal, 0.0)
        done = jnp.maximum(terminal, truncated)
        k_u, k_next = jax.random.split(es.key)
        u_new = jax.random.bernoulli(k_u).astype(jnp.int32)
        restart = _set_u(s.replace(pipeline_state=es.first, obs=es.first_obs, done=jnp.zeros_like(s.done),
                                   reward=jnp.zeros_like(s.reward)), u_new, self.observe_u)
        nxt = jax.tree.map(lambda a, b: jnp.where(done > 0, a, b), restart, s)
        trans = {"final_obs": s.obs, "reward": s.reward, "terminal": terminal, "truncated": truncated,
                 "done": done, "u": es.env.info["u"], "t": es.t}
        history = history_from = None
        if self.keep_history:
            recorded = es.history.at[es.t].set(jnp.asarray(action, jnp.float32), mode="drop")
            history = jnp.where(done > 0, jnp.zeros_like(recorded), recorded)
            history_from = jnp.where(done > 0, 0, es.history_from)
        new = EpisodeState(nxt, jnp.where(done > 0, 0, t), es.first, es.first_obs, jnp.where(done > 0, k_next, es.key),
                           history, history_from)
        return new, trans


ENV_CLASSES = {"ant": TurningAnt, "pusher": MultiPusher}


def make_robotics_env(cfg) -> EpisodeEnv:
    """``cfg``: a RoboticsEnvConfig (kind ant | pusher, backend, horizon, rotation_barrier, inline_cholesky,
    ball_layout, observe_u)."""
    if cfg.backend not in BACKENDS:
        raise UserError(f"env.backend must be one of {BACKENDS}, got {cfg.backend!r}")
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    extra = {"ball_layout": str(getattr(cfg, "ball_layout", "shared"))} if cfg.kind == "pusher" else {}
    env = ENV_CLASSES[cfg.kind](backend=str(cfg.backend), rotation_barrier=getattr(cfg, "rotation_barrier", None),
                                 inline_cholesky=getattr(cfg, "inline_cholesky", None),
                                 observe_u=bool(getattr(cfg, "observe_u", True)), **extra)
    return EpisodeEnv(env, int(cfg.horizon))
