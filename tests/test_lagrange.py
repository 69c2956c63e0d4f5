import jax.numpy as jnp
import numpy as np

from mipriv.lagrange import dual_ascent_update, init_lagrange


def test_dual_ascent_moves_lambda_towards_the_budget():
    state = init_lagrange(jnp.array([1.0, 1.0, 0.2]))
    mi = jnp.array([0.5, 0.1, 0.0])
    eps = jnp.array([0.1, 0.1, 0.3])
    new = dual_ascent_update(state, mi, eps, lr=0.5, lam_max=100.0, ema=0.0)
    # violated -> up by lr * (I - eps); met exactly -> unchanged; slack -> down, projected at 0
    np.testing.assert_allclose(new.lam, [1.2, 1.0, 0.05], atol=1e-6)
    new = dual_ascent_update(new, mi, eps, lr=0.5, lam_max=100.0, ema=0.0)
    np.testing.assert_allclose(new.lam, [1.4, 1.0, 0.0], atol=1e-6)


def test_lambda_is_never_negative_and_capped():
    state = init_lagrange(jnp.zeros(4))
    for _ in range(10):
        state = dual_ascent_update(state, jnp.zeros(4), jnp.ones(4), lr=3.0, lam_max=5.0)
    assert np.all(np.asarray(state.lam) == 0.0)
    for _ in range(10):
        state = dual_ascent_update(state, jnp.full(4, 10.0), jnp.zeros(4), lr=3.0, lam_max=5.0)
    assert np.all(np.asarray(state.lam) == 5.0)


def test_zero_step_size_keeps_fixed_multipliers():
    state = init_lagrange(jnp.array([10.0, 0.0, 0.0]))
    new = dual_ascent_update(state, jnp.ones(3), jnp.zeros(3), lr=0.0, lam_max=100.0)
    np.testing.assert_allclose(new.lam, [10.0, 0.0, 0.0])


def test_smoothed_estimate():
    state = init_lagrange(jnp.zeros(1))
    state = dual_ascent_update(state, jnp.array([1.0]), jnp.zeros(1), lr=0.0, lam_max=1.0, ema=0.9, first=True)
    np.testing.assert_allclose(state.mi_avg, [1.0])
    state = dual_ascent_update(state, jnp.array([0.0]), jnp.zeros(1), lr=0.0, lam_max=1.0, ema=0.9)
    np.testing.assert_allclose(state.mi_avg, [0.9])
