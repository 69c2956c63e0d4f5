"""The Brax robotics envs on MJX: reverse-mode gradients through k steps are finite (the pusher's XML
solver settings would need a lax.while_loop), u is in the observation and picks the rewarded axis / ball.

The gradient tests compile a reverse-mode MJX program (one per env, vmapped over the two values of u):
about 6 and 9 minutes on the shared 2-core machine (load ~8), so they are marked slow; the default
suite checks the solver options that make MJX reverse-differentiable (MJX keeps a lax.while_loop in
its solver unless opt.iterations == 1) and, with the toy env of mipriv/envs/toy_turning.py, the unroll itself."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.envs.robotics import EpisodeEnv, MultiPusher, TurningAnt, _set_u, ball_position
from mipriv.errors import UserError

K = 2


def _grads_both_u(env, k: int = K):
    """Gradients of a k-step return w.r.t. the actions, from one start state with u = 0 and u = 1
    (one compile: the same jitted function on both starts)."""
    s0 = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager, an MJX reset takes ~70 s on 2 CPU cores
    actions = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (k, env.action_size))

    def ret(acts, s):
        def body(carry, a):
            st, alive = carry
            st2 = env.step(st, a)
            return (st2, alive * (1.0 - st2.done)), (st2.reward * alive, st2.metrics, st2.obs)

        _, (r, metrics, obs) = jax.lax.scan(body, (s, 1.0), acts)
        return jnp.sum(r), (r, metrics, obs)

    f = jax.jit(jax.value_and_grad(ret, has_aux=True))
    outs = [f(actions, _set_u(s0, jnp.int32(u))) for u in (0, 1)]
    stack = lambda *x: np.stack([np.asarray(v) for v in x])
    (total, (r, metrics, obs)), g = jax.tree.map(stack, *outs)
    return s0, actions, total, r, metrics, obs, g


def _rollout_obs(env, steps: int = 5, n: int = 2) -> np.ndarray:
    """Observations [steps, n, obs] of n envs under fixed uniform random actions (one jitted scan)."""
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, n))
        acts = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, env.action_size), minval=-1, maxval=1)
        s, obs = jax.lax.scan(lambda s, a: (lambda m: (m, m.obs))(jax.vmap(env.step)(s, a)), s, acts)
        return obs
    return np.asarray(jax.jit(run)(jax.random.PRNGKey(0)))


def _step_jaxpr(env) -> str:
    """The jaxpr of one env step, traced from the reset state's shapes (an eager MJX reset takes ~70 s
    on 2 CPU cores, op by op; tracing needs only shapes)."""
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return str(jax.make_jaxpr(env.step)(s, jax.ShapeDtypeStruct((env.action_size,), jnp.float32)))


def test_mjx_solver_options_are_reverse_differentiable():
    for env in (TurningAnt(backend="mjx"), MultiPusher(backend="mjx")):
        opt = env.sys.opt
        assert int(opt.iterations) == 1 and int(opt.ls_iterations) == 4 and int(opt.solver) == 2  # Newton
    assert int(MultiPusher(backend="generalized").sys.opt.iterations) == 20  # the XML's own setting


@pytest.mark.parametrize("cls, backend", [  # generalized-MultiPusher in the default suite; the rest -m slow only, for its time (session 44)
    pytest.param(TurningAnt, "generalized", marks=pytest.mark.slow), (MultiPusher, "generalized"),
    pytest.param(TurningAnt, "positional", marks=pytest.mark.slow),
    pytest.param(MultiPusher, "positional", marks=pytest.mark.slow)])
def test_non_mjx_backends_pass_brax_model_check_on_this_mujoco(cls, backend):
    """brax's non-MJX pipelines run ``mjcf.validate_model`` at every init; unpatched it reads
    ``MjModel.geom_solmix``, which MuJoCo 4.1 removed (mipriv/envs/brax_compat.py)."""
    from brax.io import mjcf

    env = cls(backend=backend)
    mjcf.validate_model(env.sys.mj_model)  # raised AttributeError on MuJoCo 4.1 before the shim
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))  # the pipeline's own init, which calls the check
    assert np.all(np.isfinite(np.asarray(state.obs)))


def test_brax_model_check_shim_rejects_series_solmix():
    import mujoco
    from brax.io import mjcf

    from mipriv.envs.brax_compat import install_validate_model_shim

    if not hasattr(mujoco, "mjtSolMix"):
        pytest.skip("this MuJoCo has per-geom solmix (before 4.1): brax's own check applies")
    install_validate_model_shim()
    xml = ('<mujoco><option solmix="{}"/><worldbody><geom type="plane" size="1 1 .1"/><body pos="0 0 1">'
           '<joint type="hinge"/><geom type="sphere" size=".1"/></body></worldbody></mujoco>')
    mjcf.validate_model(mujoco.MjModel.from_xml_string(xml.format("average")))
    with pytest.raises(NotImplementedError, match="solmix"):
        mjcf.validate_model(mujoco.MjModel.from_xml_string(xml.format("series")))


def test_multi_pusher_arm_is_brax_pushers_with_a_shallow_body_tree():
    """Same arm kinematics as Brax's pusher.xml (fingertip and wrist-roll capsules at random joint
    angles, MuJoCo C forward kinematics), with a body tree of depth 5 instead of 10: the deep chain
    compiles into a pathologically slow MJX program (5 env steps/s on 2 CPU cores)."""
    import os

    import brax
    import mujoco

    from mipriv.envs.robotics import ASSETS

    ours = mujoco.MjModel.from_xml_path(str(ASSETS / "multi_pusher.xml"))
    ref = mujoco.MjModel.from_xml_path(os.path.join(os.path.dirname(brax.__file__), "envs", "assets", "pusher.xml"))

    def depth(m):
        d = [0] * m.nbody
        for b in range(1, m.nbody):
            d[b] = d[m.body_parentid[b]] + 1
        return max(d)

    assert depth(ours) <= 5 < depth(ref)
    name = lambda m, kind, i: mujoco.mj_id2name(m, kind, i)
    arm = [name(ref, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(7)]
    assert [name(ours, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(7)] == arm
    np.testing.assert_allclose(ours.body_mass.sum() - ours.body_mass[ours.body("object2").id], ref.body_mass.sum(), rtol=1e-6)
    rng = np.random.default_rng(0)
    d_ours, d_ref = mujoco.MjData(ours), mujoco.MjData(ref)
    for _ in range(5):
        q = rng.uniform(ref.jnt_range[:7, 0], ref.jnt_range[:7, 1])
        d_ours.qpos[:7], d_ref.qpos[:7] = q, q
        mujoco.mj_kinematics(ours, d_ours)
        mujoco.mj_kinematics(ref, d_ref)
        for geom in ("tip_arml", "tip_armr", "r_wrist_roll1", "r_wrist_roll2", "r_wrist_roll3", "fa", "ua", "sl"):
            np.testing.assert_allclose(d_ours.geom(geom).xpos, d_ref.geom(geom).xpos, atol=1e-6)
            np.testing.assert_allclose(d_ours.geom(geom).xmat, d_ref.geom(geom).xmat, atol=1e-6)


@pytest.mark.slow  # out of the default suite for its time (session 44); the barrier's values stay in it (test_rotation_barrier_leaves_quat_mul...)
def test_rotation_barrier_is_on_for_mjx_on_cpu_and_only_while_the_physics_is_traced():
    """mipriv/envs/mjx_compat.py: MJX's quat_mul passes an optimization barrier inside the envs' physics
    (XLA:CPU otherwise recomputes the arm's rotation chain), and nowhere else."""
    from mujoco.mjx._src import math as mjx_math

    from mipriv.envs import mjx_compat

    assert jax.default_backend() == "cpu" and mjx_compat.default_rotation_barrier()
    assert MultiPusher(backend="mjx").rotation_barrier and TurningAnt(backend="mjx").rotation_barrier
    assert not MultiPusher(backend="mjx", rotation_barrier=False).rotation_barrier
    assert not MultiPusher(backend="generalized").rotation_barrier  # brax's own math: not MJX's
    original = mjx_math.quat_mul

    assert "optimization_barrier" in _step_jaxpr(MultiPusher(backend="mjx"))
    assert "optimization_barrier" not in _step_jaxpr(MultiPusher(backend="mjx", rotation_barrier=False))
    assert mjx_math.quat_mul is original  # restored after tracing
    with mjx_compat.rotation_barrier():
        with mjx_compat.rotation_barrier():  # nested: one barrier, not two
            patched = mjx_math.quat_mul
        assert mjx_math.quat_mul is patched
    assert mjx_math.quat_mul is original


def test_rotation_barrier_leaves_quat_mul_and_the_pusher_kinematics_unchanged():
    """The barrier is the identity: patched quat_mul gives the original's values and gradients, and
    MJX forward kinematics of the multi-pusher model (the rotation chain it guards) agree with and
    without it. (The 5-step rollout comparison below is the end-to-end check, in -m slow.)"""
    import mujoco
    from mujoco import mjx
    from mujoco.mjx._src import math as mjx_math

    from mipriv.envs import mjx_compat
    from mipriv.envs.robotics import ASSETS

    q = jax.random.normal(jax.random.PRNGKey(0), (2, 16, 4))
    loss = lambda f: lambda u, v: jnp.sum(jnp.sin(3.0 * f(u, v)))
    original = mjx_math.quat_mul
    with mjx_compat.rotation_barrier():
        patched = mjx_math.quat_mul
        assert patched is not original
        got = jax.jit(jax.vmap(patched))(q[0], q[1]), jax.jit(jax.grad(loss(jax.vmap(patched)), (0, 1)))(q[0], q[1])
    want = jax.jit(jax.vmap(original))(q[0], q[1]), jax.jit(jax.grad(loss(jax.vmap(original)), (0, 1)))(q[0], q[1])
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):  # (fusion order: float rounding)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)

    model = mjx.put_model(mujoco.MjModel.from_xml_path(str(ASSETS / "multi_pusher.xml")))
    qpos = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (model.nq,))

    forward = lambda qp: mjx.kinematics(model, mjx.make_data(model).replace(qpos=qp))

    def kinematics(barrier):
        with mjx_compat.rotation_barrier(barrier):  # active while jit traces (a fresh lambda: no cache hit)
            d = jax.jit(lambda qp: forward(qp))(qpos)
        return np.asarray(d.xpos), np.asarray(d.xquat)

    with mjx_compat.rotation_barrier():  # the chain does pass through the patched quat_mul
        assert "optimization_barrier" in str(jax.make_jaxpr(forward)(qpos))
    (p1, r1), (p0, r0) = kinematics(True), kinematics(False)
    assert np.abs(r0[1:] - r0[1:2]).max() > 1e-2  # the bodies are rotated, not the identity chain
    np.testing.assert_allclose(p1, p0, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(r1, r0, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_rotation_barrier_leaves_the_pusher_physics_unchanged():
    """The barrier is the identity: 5 steps of 2 multi-pusher envs agree with and without it."""
    with_barrier = _rollout_obs(MultiPusher(backend="mjx", rotation_barrier=True))
    without = _rollout_obs(MultiPusher(backend="mjx", rotation_barrier=False))
    assert np.all(np.isfinite(with_barrier)) and np.abs(with_barrier[-1] - with_barrier[0]).max() > 1e-3
    np.testing.assert_allclose(with_barrier, without, rtol=1e-4, atol=1e-5)


@pytest.mark.slow  # out of the default suite for its time (session 44): env.inline_cholesky (the fallback where the LAPACK slicing cannot be installed) is checked in -m slow only
def test_inline_cholesky_matches_jax_scipy_values_triangles_and_gradients():
    """mipriv/envs/mjx_compat.py's cho_factor / cho_solve (no LAPACK custom call) against jax.scipy.linalg:
    the factor reads the same triangle (junk in the other one is ignored), solves with vector and matrix
    right-hand sides agree, and so do gradients through an SPD matrix built from parameters."""
    import jax.scipy.linalg as jsl

    from mipriv.envs import mjx_compat as mc

    rng = np.random.default_rng(0)
    for n in (1, 4, 13):
        m = jnp.asarray(rng.normal(size=(n, n)), jnp.float32)
        spd = lambda m: m @ m.T + n * jnp.eye(n)
        junk = jnp.asarray(rng.normal(size=(n, n)), jnp.float32)
        b = jnp.asarray(rng.normal(size=(n,)), jnp.float32)
        bm = jnp.asarray(rng.normal(size=(n, 3)), jnp.float32)
        for lower in ((False, True) if n < 13 else (False,)):  # n = 13 (the pusher's): MJX's upper triangle
            @jax.jit  # one program per (n, lower): eager, the unrolled n = 13 factor runs op by op for ~40 s
            def both(a, m, b, bm):
                out = {}
                for name, lib in (("ours", mc), ("ref", jsl)):
                    c = lib.cho_factor(a, lower=lower)[0]
                    f = lambda m, b: jnp.sum(jnp.sin(lib.cho_solve(lib.cho_factor(spd(m), lower=lower), b)))
                    out[name] = (c, lib.cho_solve((c, lower), b), lib.cho_solve((c, lower), bm),
                                 jax.grad(f, argnums=(0, 1))(m, b))
                return out

            a = spd(m) + (jnp.triu(junk, 1) if lower else jnp.tril(junk, -1))  # junk where it is not read
            out = both(a, m, b, bm)
            (c, x, xm, g), (c_ref, x_ref, xm_ref, g_ref) = out["ours"], out["ref"]
            np.testing.assert_allclose(c, c_ref, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(x, x_ref, rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(xm, xm_ref, rtol=1e-4, atol=1e-5)
            for gi, gi_ref in zip(g, g_ref):
                np.testing.assert_allclose(gi, gi_ref, rtol=1e-4, atol=1e-5 * float(np.abs(gi_ref).max()))
    batched = jax.jit(jax.vmap(lambda a: mc.cho_factor(a, lower=True)[0]))(jnp.stack([spd(m), 2.0 * spd(m)]))
    np.testing.assert_allclose(batched[1], np.sqrt(2.0) * batched[0], rtol=1e-5)


@pytest.mark.slow
def test_inline_cholesky_replaces_lapack_in_the_physics_only_while_traced():
    """env.inline_cholesky (the pure-JAX cure of the jaxlib 0.10 LAPACK deadlock): on, the envs' MJX
    physics traces with no cholesky / triangular_solve primitive; off, it has them; jax.scipy.linalg is
    restored after tracing; 5 steps of 2 pusher envs agree either way (to the rounding of the contact
    solve)."""
    import jax.scipy.linalg as jsl

    from mipriv.envs import mjx_compat

    original = jsl.cho_factor, jsl.cho_solve
    assert mjx_compat.default_inline_cholesky() == (mjx_compat.lapack_can_deadlock()
                                                    and not mjx_compat._SLICING["installed"])
    assert MultiPusher(backend="mjx", inline_cholesky=True).inline_cholesky
    assert not MultiPusher(backend="generalized", inline_cholesky=True).inline_cholesky  # brax's own solver

    on = _step_jaxpr(MultiPusher(backend="mjx", inline_cholesky=True))
    off = _step_jaxpr(MultiPusher(backend="mjx", inline_cholesky=False))
    assert "cholesky" not in on and "triangular_solve" not in on
    assert "cholesky" in off and "triangular_solve" in off
    assert (jsl.cho_factor, jsl.cho_solve) == original

    inline = _rollout_obs(MultiPusher(backend="mjx", inline_cholesky=True))
    lapack = _rollout_obs(MultiPusher(backend="mjx", inline_cholesky=False))
    assert np.all(np.isfinite(inline)) and np.abs(inline[-1] - inline[0]).max() > 1e-3
    np.testing.assert_allclose(inline, lapack, rtol=1e-3, atol=2e-3)


def test_sliced_lapack_lowering_gives_the_unsliced_results_and_gradients():
    """mjx_compat.install_lapack_slicing (installed by importing mipriv.envs.robotics under jaxlib < 0.11):
    a batch of Cholesky factor / solve calls large enough to fan out over XLA:CPU's pool (and deadlock)
    is lowered as a loop over inline-sized slices; results and gradients are those of calls on slices
    small enough to run unsliced (the same kernel per matrix), short last slice included."""
    import jax.scipy.linalg as jsl

    from mipriv.envs import mjx_compat

    if not mjx_compat._SLICING["installed"]:
        pytest.skip("sliced lowering not installed (jaxlib >= 0.11 or other jax internals)")
    per = mjx_compat.per_slice(13 ** 3 // 3)
    n = 3 * per + 7  # not a multiple of the slice
    rng = np.random.default_rng(0)
    m = rng.normal(size=(n, 13, 13))
    a = jnp.asarray(m @ np.swapaxes(m, -1, -2) + 13 * np.eye(13), jnp.float32)
    b = jnp.asarray(rng.normal(size=(n, 13)), jnp.float32)
    solve = jax.vmap(lambda a, b: jsl.cho_solve(jsl.cho_factor(a), b))
    grad = jax.vmap(jax.grad(lambda a, b: jnp.sum(jnp.sin(jsl.cho_solve(jsl.cho_factor(a), b))), argnums=(0, 1)))
    assert "while" in jax.jit(solve).lower(a, b).as_text()  # sliced
    small = per // 2
    assert "while" not in jax.jit(solve).lower(a[:small], b[:small]).as_text()  # runs inline: untouched
    x = jax.jit(solve)(a, b)
    x_ref = jnp.concatenate([jax.jit(solve)(a[i:i + small], b[i:i + small]) for i in range(0, n, small)])
    np.testing.assert_array_equal(x, x_ref)
    ga, gb = jax.jit(grad)(a, b)
    parts = [jax.jit(grad)(a[i:i + small], b[i:i + small]) for i in range(0, n, small)]
    np.testing.assert_allclose(ga, jnp.concatenate([p[0] for p in parts]), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(gb, jnp.concatenate([p[1] for p in parts]), rtol=1e-6, atol=1e-7)
    exact = np.linalg.solve(np.asarray(a, np.float64), np.asarray(b, np.float64)[..., None])[..., 0]
    np.testing.assert_allclose(x, exact, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_a_512_env_pusher_program_completes_on_cpu():
    """The stall's regression check: 100 steps of 512 vmapped MJX multi-pusher envs in one XLA program
    (what stopped with every thread idle under jaxlib 0.10's LAPACK kernels, session 9: after ~10 s of
    compute) finish, in a child process with a time limit, with the default cure (the sliced lowering)."""
    import subprocess
    import sys

    code = (
        "import jax, jax.numpy as jnp\n"
        "from mipriv.envs.robotics import MultiPusher\n"
        "env = MultiPusher(backend='mjx'); n = 512\n"
        "def run(key):\n"
        "    s = jax.vmap(env.reset)(jax.random.split(key, n))\n"
        "    acts = jax.random.uniform(key, (100, n, env.action_size), minval=-1, maxval=1)\n"
        "    return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), s, acts)[0].obs\n"
        "obs = jax.jit(run)(jax.random.PRNGKey(0)); print('finite', bool(jnp.all(jnp.isfinite(obs))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and "finite True" in out.stdout, out.stderr[-2000:]


@pytest.mark.slow
def test_turning_ant_gradients_and_reward_axis():
    env = TurningAnt(backend="mjx")
    s0, actions, total, r, metrics, obs, g = _grads_both_u(env)
    assert np.all(np.isfinite(g)) and np.all(np.abs(g).sum(axis=(1, 2)) > 0)
    np.testing.assert_array_equal(obs[:, :, -1], [[0.0] * K, [1.0] * K])  # u is the last observation entry
    ctrl = 0.5 * np.sum(np.asarray(actions) ** 2, -1)
    for u in (0, 1):  # same physics, the rewarded axis follows u
        vel = metrics["x_velocity"][u] if u == 1 else metrics["y_velocity"][u]
        np.testing.assert_allclose(r[u], vel + 1.0 - ctrl, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(metrics["x_velocity"][0], metrics["x_velocity"][1], rtol=1e-5, atol=1e-5)
    assert EpisodeEnv(env, 100).obs_size == 28


def test_ball_layouts_draw_brax_pusher_positions_on_shared_or_split_sides():
    """ball_position: Brax's Pusher region ([-0.3, 0) x [-0.2, 0.2], at least 0.17 from the goal) over
    both sides (shared) or one side of the second offset (split); the split pusher's reset puts ball 0
    below and ball 1 above it in every episode."""
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    for side in (0, -1, 1):
        pos = np.asarray(jax.vmap(lambda k: ball_position(k, side))(keys))
        assert np.all(np.linalg.norm(pos, axis=1) >= 0.17 - 1e-6) and np.all(pos[:, 0] < 0), side
        assert pos[:, 0].min() < -0.29 and np.abs(pos[:, 1]).max() > 0.19, side
        assert {0: (pos[:, 1] < 0).mean() > 0.4 and (pos[:, 1] > 0).mean() > 0.4,
                -1: np.all(pos[:, 1] <= 0), 1: np.all(pos[:, 1] >= 0)}[side], side
    with pytest.raises(UserError, match="env.ball_layout must be one of"):
        MultiPusher(backend="mjx", ball_layout="left")
    assert MultiPusher(backend="mjx")._sides == (0, 0)  # the default: shared
    env = MultiPusher(backend="mjx", ball_layout="split")
    drawn = jax.jit(jax.vmap(env.reset))(keys[:32])
    q = np.asarray(drawn.pipeline_state.q)  # 7 arm joints, ball 0 (slide y, x), ball 1 (y, x), goal
    assert np.all(q[:, 8] < 0) and np.all(q[:, 10] > 0), q[:, 7:11]
    # given balls (replaying start states): those positions, the same u as the same key draws
    balls = jnp.asarray(q[::-1, 7:11])
    given = jax.jit(jax.vmap(lambda k, b: env.reset(k, balls=b)))(keys[:32], balls)
    np.testing.assert_allclose(np.asarray(given.pipeline_state.q[:, 7:11]), np.asarray(balls), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(given.info["u"]), np.asarray(drawn.info["u"]))
    np.testing.assert_allclose(np.asarray(given.obs[:, -10:-4]), np.asarray(drawn.obs[::-1, -10:-4]), atol=1e-5)


@pytest.mark.slow
def test_multi_pusher_gradients_and_active_ball():
    env = MultiPusher(backend="mjx")
    assert env.sys.opt.iterations == 1 and env.sys.opt.ls_iterations == 4  # reverse-differentiable solver
    s0, actions, total, r, metrics, obs, g = _grads_both_u(env)
    assert np.all(np.isfinite(g)) and np.all(np.abs(g).sum(axis=(1, 2)) > 0)
    np.testing.assert_array_equal(obs[:, :, -1], [[0.0] * K, [1.0] * K])
    # obs: q[:7], qd[:7], fingertip, ball 0, ball 1, goal (xyz each), u
    ball0, ball1, goal = np.asarray(s0.obs[17:20]), np.asarray(s0.obs[20:23]), np.asarray(s0.obs[23:26])
    assert np.linalg.norm(ball0[:2] - ball1[:2]) > 1e-3  # two balls, drawn independently
    np.testing.assert_allclose(metrics["reward_dist"][0, 0], -np.linalg.norm(ball0 - goal), rtol=1e-4)
    np.testing.assert_allclose(metrics["reward_dist"][1, 0], -np.linalg.norm(ball1 - goal), rtol=1e-4)
    assert env.rotation_barrier  # on CPU: the gradient through the fusion barrier is the plain one
    *_, g_plain = _grads_both_u(MultiPusher(backend="mjx", rotation_barrier=False))
    np.testing.assert_allclose(g, g_plain, rtol=1e-4, atol=1e-6 * np.abs(g_plain).max())


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["generalized", "positional"])
def test_other_backends_differentiate(backend):
    for cls in (TurningAnt, MultiPusher):
        *_, g = _grads_both_u(cls(backend=backend))
        assert np.all(np.isfinite(g))


def test_observe_u_false_hides_u_from_the_observation_only():
    """env.observe_u=false (the u-blind reference): the observation's u entry is 0 at reset, after a
    step and after an auto-reset, while u is still drawn per episode (and redrawn) in info["u"]; the
    rest of the observation is the sighted env's, and the default env still shows u."""
    env = EpisodeEnv(TurningAnt(backend="mjx", observe_u=False), horizon=2)
    n, steps = 16, 3

    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, n))
        acts = jnp.zeros((steps, n, env.action_size))
        s, (obs, u) = jax.lax.scan(lambda s, a: (lambda m: (m[0], (m[0].env.obs, m[1]["u"])))(jax.vmap(env.step)(s, a)),
                                   s, acts)
        return s.env.obs, obs, u, s.env.info["u"]

    first, obs, u, u_last = (np.asarray(x) for x in jax.jit(run)(jax.random.PRNGKey(0)))
    assert np.all(first[:, -1] == 0) and np.all(obs[..., -1] == 0)
    assert 0 < u.mean() < 1 and np.any(u[0] != u_last)  # u drawn per env and redrawn at the auto-reset (t = 2)
    sighted = TurningAnt(backend="mjx")
    s0 = jax.jit(sighted.reset)(jax.random.PRNGKey(3))
    blind0 = jax.jit(env.env.reset)(jax.random.PRNGKey(3))
    np.testing.assert_array_equal(np.asarray(s0.obs[:-1]), np.asarray(blind0.obs[:-1]))
    assert float(s0.obs[-1]) == float(s0.info["u"]) and float(blind0.obs[-1]) == 0.0
    assert int(blind0.info["u"]) == int(s0.info["u"])
    from mipriv.config import RoboticsEnvConfig
    from mipriv.envs.robotics import make_robotics_env
    assert make_robotics_env(RoboticsEnvConfig(kind="pusher", observe_u=False)).env.observe_u is False
    assert make_robotics_env(RoboticsEnvConfig(kind="pusher")).env.observe_u is True
