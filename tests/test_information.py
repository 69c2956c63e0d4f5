"""Discrete MI estimates and the tabular discriminator against brute force."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.estimators.discriminators import tabular_log_ratio
from mipriv.information import mi_from_joint, plugin_mi


def test_mi_of_known_tables():
    assert float(mi_from_joint(jnp.ones((3, 4)) / 12)) == pytest.approx(0.0, abs=1e-6)
    assert float(mi_from_joint(jnp.eye(4) / 4)) == pytest.approx(np.log(4), rel=1e-6)
    p = jnp.array([[0.4, 0.1], [0.1, 0.4]])
    ref = sum(float(p[i, j]) * np.log(float(p[i, j]) / 0.25) for i in range(2) for j in range(2))
    assert float(mi_from_joint(p)) == pytest.approx(ref, rel=1e-6)


def test_miller_madow_reduces_the_bias_of_independent_samples():
    key = jax.random.PRNGKey(0)
    ka, ku = jax.random.split(key)
    a = jax.random.randint(ka, (200, 300), 0, 5)
    u = jax.random.randint(ku, (200, 300), 0, 4)
    plain = jax.vmap(lambda x, y: plugin_mi(x, y, 5, 4))(a, u)
    mm = jax.vmap(lambda x, y: plugin_mi(x, y, 5, 4, miller_madow=True))(a, u)
    assert float(plain.mean()) == pytest.approx(12 / 600, rel=0.25)  # (A-1)(U-1)/(2N)
    assert abs(float(mm.mean())) < 0.2 * float(plain.mean())


@pytest.mark.parametrize("alpha,loo", [(0.0, False), (1.0, False), (0.5, True)])
def test_tabular_log_ratio_matches_brute_force(alpha, loo):
    rng = np.random.default_rng(0)
    B, T, A, U = 12, 3, 3, 2
    a = rng.integers(0, A, (B, T))
    u = rng.integers(0, U, (B, T))
    got = np.asarray(tabular_log_ratio(jnp.asarray(a), jnp.asarray(u), A, U, alpha, leave_one_out=loo))
    for b, t in itertools.product(range(B), range(T)):
        others = [i for i in range(B) if not (loo and i == b)]
        c = np.full((A, U), alpha)
        for i in others:
            c[a[i, t], u[i, t]] += 1
        p = c / c.sum()
        ref = np.log(p[a[b, t], u[b, t]] / p[a[b, t]].sum()) - np.log(p[:, u[b, t]].sum())
        assert got[b, t] == pytest.approx(ref, rel=1e-5, abs=1e-6)
