"""Keeps MJX fast on XLA:CPU: a fusion barrier after every quaternion product of its kinematics.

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

The barrier is installed only while an env's physics is traced (:func:`rotation_barrier`), so other
MJX users in the same process are not affected.
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Optional

import jax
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
