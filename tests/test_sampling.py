import jax
import jax.numpy as jnp
import numpy as np

from mipriv.sampling import inverse_cdf_sample


def test_inverse_cdf_never_picks_zero_probability_cells():
    probs = jnp.array([[0.0, 0.0, 1.0, 0.0], [0.3, 0.0, 0.7, 0.0], [1e-8, 0.5, 0.5 - 1e-8, 0.0]])
    extremes = jnp.array([0.0, 1.0 - 2.0**-24, 0.5])
    for u in extremes:
        k = inverse_cdf_sample(probs, jnp.full((3,), u))
        assert np.all(np.asarray(probs)[np.arange(3), np.asarray(k)] > 0), (u, k)


def test_inverse_cdf_matches_the_distribution():
    probs = jnp.array([0.1, 0.2, 0.0, 0.7])
    u = jax.random.uniform(jax.random.PRNGKey(0), (200_000,))
    k = inverse_cdf_sample(jnp.broadcast_to(probs, (200_000, 4)), u)
    freq = np.bincount(np.asarray(k), minlength=4) / 200_000
    np.testing.assert_allclose(freq, probs, atol=4e-3)
    assert freq[2] == 0
