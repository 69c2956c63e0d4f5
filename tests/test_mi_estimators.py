"""The audit's MI estimators recover known values on synthetic data."""

import numpy as np
import pytest

from mipriv.mi_estimators import (
    bootstrap_ci,
    classifier_mi_bound,
    entropy_plugin,
    fold_ci,
    knn_mi_discrete,
    ksg_mi,
    plugin_mi_mm,
    plugin_mi_mm_ids,
)
from mipriv.mi_estimators import _symbols

RNG = np.random.default_rng(0)


def test_independent_discrete_is_zero_with_an_interval_covering_zero():
    a = RNG.integers(0, 5, 8000)
    u = RNG.integers(0, 4, 8000)
    est = plugin_mi_mm(a, u)
    lo, hi = bootstrap_ci(plugin_mi_mm, a, u, n_boot=200)
    assert abs(est) < 0.003 and lo <= 0.0 <= hi


def test_deterministic_function_gives_the_entropy():
    a = RNG.integers(0, 8, 20000)
    u = a % 4
    assert plugin_mi_mm(a, u) == pytest.approx(entropy_plugin(u), abs=0.005)
    assert entropy_plugin(u) == pytest.approx(np.log(4), abs=0.01)
    # sequences as symbols
    seq = RNG.integers(0, 3, (20000, 2))
    assert plugin_mi_mm(seq, seq[:, 0] * 3 + seq[:, 1]) == pytest.approx(np.log(9), abs=0.02)


def test_coded_resamples_give_the_rows_plugin_value():
    """The audit's bootstrap codes rows once (``_symbols``) and resamples the ids: each replicate's
    plug-in MI is the one of the resampled rows themselves, also where a resample misses x or u symbols."""
    x = RNG.integers(0, 3, (600, 3))  # 27 row symbols
    u = (x[:, 0] + RNG.integers(0, 2, 600)) % 3
    u[:4] = 3  # a rare u symbol
    xs, us = _symbols(x), _symbols(u)
    dropped_x = dropped_u = 0
    for seed in range(20):
        idx = np.random.default_rng(seed).integers(0, 600, 40)  # small: symbols drop out
        dropped_x += len(np.unique(xs[idx])) < 27
        dropped_u += len(np.unique(us[idx])) < 4
        assert plugin_mi_mm_ids(xs[idx], us[idx]) == pytest.approx(plugin_mi_mm(x[idx], u[idx]), abs=1e-12)
    assert dropped_x > 0 and dropped_u > 0  # both cases were exercised
    lo, hi = bootstrap_ci(plugin_mi_mm_ids, xs, us, n_boot=50)
    assert (lo, hi) == pytest.approx(bootstrap_ci(plugin_mi_mm, x, u, n_boot=50), abs=1e-12)


@pytest.mark.parametrize("rho", [0.0, 0.6, 0.9])
def test_ksg_on_jointly_gaussian(rho):
    n = 4000
    x = RNG.normal(size=n)
    y = rho * x + np.sqrt(1 - rho**2) * RNG.normal(size=n)
    truth = -0.5 * np.log(1 - rho**2)
    assert ksg_mi(x, y) == pytest.approx(truth, abs=0.04)


def _mixture(n, mu):
    u = RNG.integers(0, 2, n)
    x = RNG.normal(size=n) + np.where(u == 1, mu, -mu)
    # I(X;U) = H(U) - E[H(U|X)] by quadrature
    grid = np.linspace(-12, 12, 20001)
    p0 = np.exp(-0.5 * (grid + mu) ** 2) / np.sqrt(2 * np.pi)
    p1 = np.exp(-0.5 * (grid - mu) ** 2) / np.sqrt(2 * np.pi)
    px = 0.5 * (p0 + p1)
    post = np.clip(p1 / (p0 + p1), 1e-12, 1 - 1e-12)
    h = -(post * np.log(post) + (1 - post) * np.log(1 - post))
    truth = np.log(2) - np.trapezoid(px * h, grid)
    return x, u, truth


def test_ross_knn_on_a_gaussian_mixture():
    x, u, truth = _mixture(6000, 1.0)
    assert knn_mi_discrete(x, u) == pytest.approx(truth, abs=0.03)
    lo, hi = fold_ci(knn_mi_discrete, x, u)
    assert lo - 0.02 <= truth <= hi + 0.02 and hi - lo < 0.1


def test_classifier_bound_is_a_tight_lower_bound_and_an_adversary():
    x, u, truth = _mixture(8000, 1.0)
    res = classifier_mi_bound(x[:, None], u, steps=400)
    assert truth - 0.05 < res["mi"] < truth + 0.03
    assert res["accuracy"] > 0.8 > res["base_rate"] + 0.2
    x, u, _ = _mixture(8000, 0.0)  # independent: bound ~0, adversary at the base rate
    res = classifier_mi_bound(x[:, None], u, steps=400)
    assert abs(res["mi"]) < 0.02 and abs(res["accuracy"] - 0.5) < 0.03
