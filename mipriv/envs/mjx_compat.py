"""Keeps MJX fast and live on XLA:CPU: a fusion barrier after every quaternion product of its
kinematics, and no batched LAPACK call that deadlocks jaxlib 0.10's thread pool.

**Rotation barrier.**

MJX's forward kinematics (``mujoco.mjx._src.smooth.kinematics``) composes each body's orientation
from its parent's with ``math.quat_mul`` and one ``axis_angle_to_quat`` (a sine and a cosine) per
hinge. XLA:CPU (jax 0.10) fuses the whole chain into one loop body and, since every output entry of
a quaternion product reads all four entries of its inputs, recomputes each parent's product (and
its sines) once per consumer: the work grows about 4x per hinge along a chain. On the multi-pusher's
arm (7 hinges in a chain) the vmapped kinematics of 64 envs take ~35 ms, against ~0.8 ms for the
ant's (two hinges per leg). ``jax.lax.optimization_barrier`` on each product's result makes XLA
compute it once and read it: measured on the 2-core CPU (jax 0.10.2, mujoco-mjx 4.1;
``benchmarks/cpu_runs/2026-12-16_cpu_rotation_barrier.json``), multi-pusher env stepping goes from
340 to 7,249 env steps/s at 64 envs and a k = 10 reverse-mode rollout of 16 envs from 0.82 s to
0.17 s, to the same values (the barrier is the identity, with the identity as derivative); the ant
is no slower. The GPU's fusion heuristics do not show the blow-up (the pusher stepped at
~1M env steps/s on an H100/H200), so by default the barrier is used only when JAX's default backend
is the CPU (``env.rotation_barrier``).

**Inline Cholesky.** MJX factors the mass matrix and the Newton solver's Hessian with
``jax.scipy.linalg.cho_factor`` / ``cho_solve``; vmapped, these become one batched LAPACK custom call
(``lapack_spotrf_ffi``, ``lapack_strsm_ffi``). jaxlib 0.10's CPU LAPACK kernels split a large batch
into chunks on XLA's intra-op thread pool and block that pool's worker until the chunks are done
(``jax::ParallelBatchMap``); when every worker of the pool (2 on a 2-core machine) is inside such a
kernel, nobody runs the chunks and the program deadlocks with every thread idle. That was the "CPU
stall" of multi-pusher programs of >= 512 envs (gdb, session 17: both ``tf_XLAEigen`` workers in
``BlockingCounter::Wait <- ParallelBatchMap <- CholeskyFactorization <- lapack_spotrf_ffi``; the
same stack is reported for other jax 0.10 programs; jaxlib 0.11 runs the batch inline). The
kernels fan out only when ``batch x cost >= 200,000``, cost n^3 / 3 for ``potrf`` (read from jaxlib
0.10.2's ``_lapack.so``: 273 matrices of 13 x 13, 218 of 14 x 14). Two cures:

* :func:`install_lapack_slicing` (the default; installed when :mod:`mipriv.envs.robotics` is imported
  under jaxlib < 0.11): XLA:CPU lowers ``cholesky`` / ``triangular_solve`` calls whose batch would fan
  out as a ``lax.map`` over slices small enough to run inline: the same LAPACK kernel on the same
  matrices, no deadlock; derivatives untouched (only the lowering changes).
* :func:`inline_cholesky` (``env.inline_cholesky=true``; the default only where the slicing cannot be
  installed): while the physics is traced, MJX gets :func:`cho_factor` / :func:`cho_solve` below: the
  column-by-column Cholesky-Banachiewicz factorisation and forward / backward substitution, unrolled
  over the static matrix size (13 pusher, 14 ant), no custom call at all. Same values to float
  rounding, gradients by autodiff; slower on 2 CPU cores (env steps 0.8x, a k = 10 reverse-mode
  rollout 3x, compile 1.5x; benchmarks/RESULTS.md session 17).

The barrier and the inline Cholesky are installed only while an env's physics is traced
(:func:`rotation_barrier`, :func:`inline_cholesky`), so other MJX or ``jax.scipy`` users in the same
process are not affected; the slicing is process-wide (lowering happens at compile time) and changes
no result.
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Optional

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from mujoco.mjx._src import math as mjx_math


def default_rotation_barrier() -> bool:
    """On where XLA:CPU compiles the physics (JAX's default backend is the CPU)."""
    return jax.default_backend() == "cpu"


def resolve_rotation_barrier(setting: Optional[bool]) -> bool:
    """``env.rotation_barrier``: True / False as given, None (the default) for :func:`default_rotation_barrier`."""
    return default_rotation_barrier() if setting is None else bool(setting)


@contextlib.contextmanager
def rotation_barrier(enabled: bool = True) -> Iterator[None]:
    """While tracing inside this block, MJX's ``math.quat_mul`` results pass an optimization barrier."""
    if not enabled or getattr(mjx_math.quat_mul, "_mipriv_barrier", False):
        yield  # off, or already inside a barrier block
        return
    original = mjx_math.quat_mul

    def quat_mul(u: jax.Array, v: jax.Array) -> jax.Array:
        return jax.lax.optimization_barrier(original(u, v))

    quat_mul._mipriv_barrier = True
    mjx_math.quat_mul = quat_mul
    try:
        yield
    finally:
        mjx_math.quat_mul = original


# ----------------------------------------------------------------------------- inline Cholesky
def _jaxlib_version() -> tuple:
    import jaxlib

    return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])


def lapack_can_deadlock() -> bool:
    """jaxlib's batched LAPACK kernels can deadlock XLA:CPU's pool here: CPU backend, jaxlib < 0.11."""
    return jax.default_backend() == "cpu" and _jaxlib_version() < (0, 11)


def default_inline_cholesky() -> bool:
    """On where the LAPACK kernels can deadlock and :func:`install_lapack_slicing` is not installed."""
    return lapack_can_deadlock() and not _SLICING["installed"]


def resolve_inline_cholesky(setting: Optional[bool]) -> bool:
    """``env.inline_cholesky``: True / False as given, None (the default) for :func:`default_inline_cholesky`."""
    return default_inline_cholesky() if setting is None else bool(setting)


def lapack_stall_possible(inline_setting: Optional[bool]) -> bool:
    """MJX physics can still deadlock here: the kernels can (:func:`lapack_can_deadlock`), the slicing is
    not installed, and ``env.inline_cholesky`` (``inline_setting``) resolves to off."""
    return default_inline_cholesky() and not resolve_inline_cholesky(inline_setting)


def cholesky_lower(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor L (A = L L^T) of the symmetric positive-definite ``a [..., n, n]``.

    Cholesky-Banachiewicz, one column per (unrolled) step: L[j, j] = sqrt(A[j, j] - sum_k L[j, k]^2),
    L[i, j] = (A[i, j] - sum_k L[i, k] L[j, k]) / L[j, j] for i > j. Not positive-definite: NaNs, as
    jax's own ``cholesky``. As jax's (LAPACK's potrf and its JVP rule): the value reads A's lower
    triangle, the derivative is that of the symmetrised (A + A^T) / 2."""
    n = a.shape[-1]
    sym = 0.5 * (a + jnp.swapaxes(a, -1, -2))
    from_lower = jnp.tril(a) + jnp.swapaxes(jnp.tril(a, -1), -1, -2)
    a = sym + jax.lax.stop_gradient(from_lower - sym)
    rows = jnp.arange(n)
    lower = jnp.zeros_like(a)
    for j in range(n):
        # v_i = A[i, j] - sum_{k<j} L[i, k] L[j, k] (columns >= j of L are still zero)
        v = a[..., :, j] - jnp.einsum("...ik,...k->...i", lower, lower[..., j, :])
        d = jnp.sqrt(v[..., j])
        col = jnp.where(rows > j, v / d[..., None], jnp.where(rows == j, d[..., None], 0.0))
        lower = lower.at[..., :, j].set(col)
    return lower


def solve_lower(lower: jax.Array, b: jax.Array, transpose: bool = False) -> jax.Array:
    """x with L x = b (``transpose``: L^T x = b), ``lower [n, n]``, ``b [n]`` or ``[n, m]``: substitution."""
    n = lower.shape[-1]
    vec = b.ndim == 1
    b = b[:, None] if vec else b
    a = lower.T if transpose else lower  # upper triangular when transposed: solve bottom-up
    order = range(n - 1, -1, -1) if transpose else range(n)
    x = jnp.zeros_like(b)
    for i in order:
        x = x.at[i].set((b[i] - a[i] @ x) / a[i, i])  # x's unsolved rows are still zero
    return x[:, 0] if vec else x


def cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_factor`` without LAPACK: ``(c, lower)``, c = L (lower) or L^T (upper)."""
    del overwrite_a, check_finite
    a = jnp.asarray(a)
    if lower:
        return cholesky_lower(a), lower
    # upper: A = U^T U reads A's upper triangle, as jax's (the lower factor of A^T, transposed)
    return jnp.swapaxes(cholesky_lower(jnp.swapaxes(a, -1, -2)), -1, -2), lower


def cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_solve`` without LAPACK: x with A x = b for A = L L^T from :func:`cho_factor`."""
    del overwrite_b, check_finite
    c, lower = c_and_lower
    c, b = jnp.asarray(c), jnp.asarray(b)
    if c.ndim != 2 or b.shape[0] != c.shape[0]:
        raise ValueError(f"cho_solve: factor {c.shape} and right-hand side {b.shape} do not match")
    factor = c if lower else c.T
    return solve_lower(factor, solve_lower(factor, b), transpose=True)


@contextlib.contextmanager
def inline_cholesky(enabled: bool = True) -> Iterator[None]:
    """While tracing inside this block, ``jax.scipy.linalg.cho_factor`` / ``cho_solve`` (what MJX calls)
    are :func:`cho_factor` / :func:`cho_solve` above: no LAPACK custom call in the physics."""
    if not enabled or jsl.cho_factor is cho_factor:
        yield  # off, or already inside an inline block
        return
    originals = jsl.cho_factor, jsl.cho_solve
    jsl.cho_factor, jsl.cho_solve = cho_factor, cho_solve
    try:
        yield
    finally:
        jsl.cho_factor, jsl.cho_solve = originals


# ----------------------------------------------------------------------------- sliced LAPACK lowering
FANOUT_WORK = 200_000  # jaxlib 0.10's kernels split a batch when batch x per-matrix cost >= this
_SLICING = {"installed": False}


def per_slice(cost: int) -> int:
    """Matrices per LAPACK call that run inline (a factor 2 of margin on jaxlib's cost model)."""
    return max(1, (FANOUT_WORK - 1) // max(1, 2 * cost))


def _sliced_rule(prim, original, cost, pads):
    """A CPU lowering of ``prim``: ``original`` (the LAPACK call) for a batch that runs inline, else a
    ``lax.map`` over inline-sized slices of the flattened batch; ``pads`` give each operand's filler
    (identity / zeros) for a short last slice."""
    import math

    from jax.interpreters import mlir

    def rule(ctx, *args, **params):
        avals = ctx.avals_in
        batch_shape = avals[0].shape[:-2]
        batch = math.prod(batch_shape)
        per = per_slice(cost(*avals))
        if batch <= per or any(a.shape[:-2] != batch_shape for a in avals):
            return original(ctx, *args, **params)
        count = -(-batch // per)
        size = -(-batch // count)

        def impl(*xs, **_):
            flat = [x.reshape((batch,) + x.shape[-2:]) for x in xs]
            if count * size > batch:
                flat = [jnp.concatenate([f, jnp.broadcast_to(pad(f), (count * size - batch,) + f.shape[1:])])
                        for f, pad in zip(flat, pads)]
            slices = [f.reshape((count, size) + f.shape[1:]) for f in flat]
            out = jax.lax.map(lambda xs: prim.bind(*xs, **params), slices)
            return out.reshape((count * size,) + out.shape[2:])[:batch].reshape(batch_shape + out.shape[2:])

        return mlir.lower_fun(impl, multiple_results=False)(ctx, *args, **params)

    return rule


def install_lapack_slicing() -> bool:
    """Under jaxlib < 0.11, re-register XLA:CPU's lowerings of ``cholesky`` and ``triangular_solve`` (what
    ``cho_factor`` / ``cho_solve`` and their derivatives use) so that no LAPACK call fans out over the
    intra-op pool (module doc). Process-wide and result-neutral. Returns whether it is installed; a jax
    without the expected lowerings is left alone (``env.inline_cholesky`` then defaults to on)."""
    if _SLICING["installed"]:
        return True
    if _jaxlib_version() >= (0, 11):
        return False
    try:
        from jax._src.lax import linalg as lax_linalg
        from jax.interpreters import mlir

        chol, trsm = lax_linalg._cholesky_cpu_lowering, lax_linalg._triangular_solve_cpu_lower
        cholesky_p, triangular_solve_p = lax_linalg.cholesky_p, lax_linalg.triangular_solve_p
    except (ImportError, AttributeError):
        return False
    eye = lambda f: jnp.eye(f.shape[-1], dtype=f.dtype)
    zeros = lambda f: jnp.zeros(f.shape[1:], f.dtype)
    mlir.register_lowering(cholesky_p, _sliced_rule(cholesky_p, chol, lambda a: a.shape[-1] ** 3 // 3, [eye]),
                           platform="cpu")
    mlir.register_lowering(triangular_solve_p, _sliced_rule(
        triangular_solve_p, trsm, lambda a, b: a.shape[-1] * b.shape[-2] * b.shape[-1], [eye, zeros]),
        platform="cpu")
    _SLICING["installed"] = True
    return True
