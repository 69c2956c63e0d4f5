"""PID Lagrangian (Algorithm 4): a hand-worked example, lambda >= 0, jit and vmap over budgets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mipriv.lagrange import init_pid, pid_hold, pid_update


def test_matches_algorithm_4_on_a_hand_worked_example():
    # eps = 0.1, paper gains (1, 0.1, 0.001). Worked by hand:
    #   I      delta   d=max(0,I-I_prev)  sigma=max(0,sigma+delta)  lambda=max(0, delta + 0.1 sigma + 0.001 d)
    #   0.5    0.4     0.4 (I_prev=eps)   0.4                       0.4 + 0.04 + 0.0004   = 0.4404
    #   0.3    0.2     0                  0.6                       0.2 + 0.06            = 0.26
    #   0.6    0.5     0.3                1.1                       0.5 + 0.11 + 0.0003   = 0.6103
    #   0.05  -0.05    0                  1.05                     -0.05 + 0.105          = 0.055
    #   0.0   -0.1     0                  0.95                     -0.1 + 0.095 < 0 -> 0
    #   0.0   -0.1     0                  0.85                     -0.1 + 0.085 < 0 -> 0
    #   2.0    1.9     2.0                2.75                      1.9 + 0.275 + 0.002   = 2.177
    state = init_pid(0.0)
    expected = [(0.5, 0.4, 0.4404), (0.3, 0.6, 0.26), (0.6, 1.1, 0.6103), (0.05, 1.05, 0.055),
                (0.0, 0.95, 0.0), (0.0, 0.85, 0.0), (2.0, 2.75, 2.177)]
    for mi, sigma, lam in expected:
        state = pid_update(state, mi, 0.1)
        np.testing.assert_allclose(state.integral, sigma, atol=1e-6)
        np.testing.assert_allclose(state.lam, lam, atol=1e-6)
        np.testing.assert_allclose(state.prev_error, mi - 0.1, atol=1e-6)


def test_gains_enter_as_in_algorithm_4():
    # one step from sigma = 0.3, delta_prev = -0.2 with I = 0.5, eps = 0.2: delta = 0.3, d = 0.5, sigma = 0.6
    state = init_pid(0.0)._replace(integral=jnp.float32(0.3), prev_error=jnp.float32(-0.2))
    new = pid_update(state, 0.5, 0.2, kp=2.0, ki=0.5, kd=3.0)
    np.testing.assert_allclose(new.lam, 2.0 * 0.3 + 0.5 * 0.6 + 3.0 * 0.5, atol=1e-6)
    # the integral is clipped at 0 and a negative sum gives lambda = 0
    new = pid_update(init_pid(5.0), 0.0, 1.0, kp=2.0, ki=0.5, kd=3.0)
    assert float(new.integral) == 0.0 and float(new.lam) == 0.0


def test_lambda_and_integral_never_negative():
    key = jax.random.PRNGKey(0)
    state = init_pid(jnp.full(64, 0.5))
    eps = jnp.linspace(0.0, 1.0, 64)
    step = jax.jit(pid_update)
    for i in range(50):
        key, sub = jax.random.split(key)
        mi = jax.random.uniform(sub, (64,), minval=-0.5, maxval=1.5)  # estimates can be negative
        state = step(state, mi, eps)
        assert np.all(np.asarray(state.lam) >= 0.0) and np.all(np.asarray(state.integral) >= 0.0)
    assert np.any(np.asarray(state.lam) > 0.0) and np.any(np.asarray(state.lam) == 0.0)
    assert float(init_pid(-1.0).lam) == 0.0
    # an infinite budget (the unconstrained sweep member) keeps lambda at exactly 0, never NaN
    s = init_pid(0.0)
    for mi in (0.5, 0.7, 0.1):
        s = pid_update(s, mi, jnp.inf)
        assert float(s.lam) == 0.0 and float(s.integral) == 0.0


def test_vmaps_over_budgets_and_matches_the_loop():
    eps = jnp.array([0.001, 0.01, 0.1, 0.3])
    mis = jnp.array([0.5, 0.2, 0.05, 0.4, 0.0])

    def run(e):
        def body(s, mi):
            s = pid_update(s, mi, e)
            return s, s.lam
        return jax.lax.scan(body, init_pid(0.0), mis)[1]

    lams = jax.jit(jax.vmap(run))(eps)
    assert lams.shape == (4, 5)
    for row, e in zip(np.asarray(lams), np.asarray(eps)):
        s = init_pid(0.0)
        for j, mi in enumerate(np.asarray(mis)):
            s = pid_update(s, mi, e)
            np.testing.assert_allclose(row[j], s.lam, atol=1e-6)
    # a tighter budget never gets a smaller multiplier on the same MI sequence
    assert np.all(np.diff(np.asarray(lams), axis=0) <= 1e-6)


def test_hold_repeats_the_last_measurement():
    """pid_hold (mi.hold_pid) is Algorithm 4's update with the previous I repeated: the derivative
    term vanishes, the integral adds delta_prev again (clipped at 0 when it is negative)."""
    eps = 0.05
    for measurements in ([0.3, 0.1], [0.3, 0.0], [0.01]):
        pid = init_pid(0.0)
        for m in measurements:
            pid = pid_update(pid, m, eps)
        for _ in range(5):
            held, want = pid_hold(pid), pid_update(pid, measurements[-1], eps)
            for a, b in zip(held, want):
                np.testing.assert_allclose(float(a), float(b), rtol=1e-6, atol=1e-7)
            pid = held
    # worked: I = 0.3 then held twice at eps 0.05: sigma = 0.25 x 3, lambda = 0.25 + 0.1 x 0.75
    pid = pid_hold(pid_hold(pid_update(init_pid(0.0), 0.3, eps)))
    np.testing.assert_allclose([float(pid.integral), float(pid.lam)], [0.75, 0.325], rtol=1e-6)


def test_a_starting_lambda_lives_in_the_integral_so_it_outlasts_the_first_update():
    """init_pid(lam0, ki): Algorithm 4 recomputes lambda from the integral at every update, so a starting
    multiplier (lagrange.lam_init) held in ``lam`` alone is gone after one update at I = eps; with the
    integral at lam0 / ki it stays lam0 there, and moves with the error from there on."""
    assert float(pid_update(init_pid(10.0), 0.01, 0.01).lam) == 0.0  # the integral at 0: lambda lost
    state = init_pid(10.0, ki=0.1)
    assert float(state.integral) == pytest.approx(100.0) and float(state.lam) == 10.0
    for _ in range(3):
        state = pid_update(state, 0.01, 0.01, ki=0.1)
    assert float(state.lam) == pytest.approx(10.0, rel=1e-6)
    above = pid_update(state, 0.51, 0.01, ki=0.1)
    assert float(above.lam) == pytest.approx(0.5 + 0.1 * 100.5 + 0.001 * 0.5, rel=1e-5)
    assert float(init_pid(0.0, ki=0.1).integral) == 0.0 and float(init_pid(3.0, ki=0.0).integral) == 0.0
