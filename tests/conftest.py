"""Test-session settings: one persistent JAX compilation cache for the whole session.

Many tests run ``mipriv`` (in the worker, or as a ``python -m mipriv`` subprocess: tests/test_cli.py's
``mipriv``) on the same programs (a VPN run, its resumed continuation, a sweep and its reference);
with a shared on-disk cache each program is
compiled once per session (a small VPN run: 13.7 s cold vs 5.4 s warm on the 2-core CI machine).
The cache lives in a fresh temporary directory, removed at the end, so nothing leaks between
sessions and results are unaffected (a cached executable is the same compiled program).

XLA:CPU compiles at codegen optimisation level 0 here (tests/xla_flags.py): most tests are
compile-bound (on 2 cores, session 21: three test files 287 s instead of 353 s back to back; the
default suite 774 s, against 1,040-1,060 s at the default level in session 20)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile

_CACHE = None
REAL_STDERR_FD = None  # this process's stderr outside pytest's capture (tests/test_cli.py's watchdog)


def pytest_configure(config):
    """XLA level 0 (unless the caller's XLA_FLAGS choose a level); make (or, in an xdist worker or
    under a caller's JAX_COMPILATION_CACHE_DIR, join) the cache; keep a copy of the real stderr."""
    global _CACHE, REAL_STDERR_FD
    capture = config.pluginmanager.getplugin("capturemanager")  # None under -p no:capture: fd 2 is real
    with capture.global_and_fixture_disabled() if capture is not None else contextlib.nullcontext():
        REAL_STDERR_FD = os.dup(2)
    from tests.xla_flags import with_level0

    os.environ["XLA_FLAGS"] = with_level0(os.environ.get("XLA_FLAGS", ""))  # before any JAX backend starts
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        _CACHE = tempfile.mkdtemp(prefix="mipriv-test-jaxcache-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # subprocesses and xdist workers inherit it
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


# The longest tests of the default suite, collected first (session 42, on 2 cores in the suite: 396 /
# 227 / 134 s): xdist hands work out in collection order (under --dist loadgroup it sends multi-test
# groups ahead of single tests by default), so collected late they ran alone at the end while the
# other worker idled.
LONGEST_FIRST = (
    "tests/test_robotics_cli.py::test_pusher_run_smoke_on_cpu",
    "tests/test_robotics_cli.py::test_ant_run_smoke_on_cpu",
    "tests/test_reproduction.py::test_default_vpn_run_reproduces_the_paper",
)


def pytest_collection_modifyitems(config, items):
    """Move LONGEST_FIRST to the front, in that order (the rest keep theirs)."""
    rank = {nodeid: i for i, nodeid in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid, len(rank)))  # stable


def pytest_unconfigure(config):
    if _CACHE is not None:  # only the process that made it
        shutil.rmtree(_CACHE, ignore_errors=True)
