"""XLA:CPU codegen at optimisation level 0 for the test session (set in tests/conftest.py).

The suite is compile-bound: level 0 compiles the same programs (same results) faster, e.g. the toy
MI-PPO tests in 58-86 s instead of 94-132 s, but runs them slower; an execution-bound test takes the
default level back with :func:`default_level` (measured on 2 cores, benchmarks/RESULTS.md, session 21)."""

from __future__ import annotations

LEVEL0 = "--xla_backend_optimization_level=0"


def with_level0(flags: str) -> str:
    """``flags`` plus level 0, unless they already choose a level."""
    return flags if "xla_backend_optimization_level" in flags else f"{flags} {LEVEL0}".strip()


def default_level(environ) -> dict:
    """``env_extra`` for a subprocess at XLA's default codegen level (the session's flags without level 0)."""
    return {"XLA_FLAGS": " ".join(f for f in environ.get("XLA_FLAGS", "").split() if f != LEVEL0)}


def fake_devices(n: int, environ) -> dict:
    """``env_extra`` for a subprocess on ``n`` fake CPU devices, keeping the session's XLA flags (level 0)."""
    flags = " ".join(f for f in environ.get("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f)
    return {"XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={n}".strip(), "JAX_PLATFORMS": "cpu"}
