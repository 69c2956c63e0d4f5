"""Particle (paper 5.4): the env's density, the Gaussian / kNN estimators of I(discrete a; continuous u)
against quadrature, the learned Gaussian discriminator, checkpointing its state, and a smoke run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from omegaconf import OmegaConf

from mipriv.algorithms.score_pg import Member, ScorePG
from mipriv.cli import main
from mipriv.checkpoint import load_checkpoint, save_checkpoint
from mipriv.config import Config, ParticleEnvConfig
from mipriv.envs import Env, make_env
from mipriv.envs.particle import ParticleEnv
from mipriv.estimators.discriminators import GaussianMLPDiscriminator, gaussian_mi
from mipriv.report import build_report
from mipriv.mi_estimators import gaussian_classifier_bound, knn_mi_discrete
from tests.test_cli import mipriv

RNG = np.random.default_rng(0)


def particle_cfg(**overrides):
    cfg = OmegaConf.structured(Config(name="particle", env=ParticleEnvConfig()))
    OmegaConf.update(cfg, "estimator.discriminator", "gaussian_mlp")
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value)
    return cfg


def test_particle_env_samples_its_own_density():
    env = ParticleEnv()
    assert isinstance(env, Env) and env.num_u is None
    n = 20000
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    pos = np.asarray(s0["pos"])
    np.testing.assert_allclose(pos.std(0), [1.0, 1.0], atol=0.02)
    assert np.all(np.asarray(s0["vel"]) == 0)
    a = jnp.asarray(RNG.integers(0, 4, n), jnp.int32)
    s1, r = jax.vmap(env.step)(jax.random.split(jax.random.PRNGKey(1), n), s0, a)
    dv = np.asarray(s1["vel"])
    push = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float)[np.asarray(a)]
    np.testing.assert_allclose((dv - push).mean(0), [0, 0], atol=0.02)
    np.testing.assert_allclose((dv - push).std(0), [0.5, 0.5], atol=0.01)
    np.testing.assert_allclose(np.asarray(s1["pos"]), pos + 0.5 * dv, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r), -np.sum(np.asarray(s1["pos"]) ** 2, 1), rtol=1e-5)
    # the density the estimator uses is the one sampled from; u is the second position
    lp = np.asarray(jax.vmap(env.transition_log_prob)(s0, a, s1))
    ref = np.sum(-0.5 * ((dv - push) / 0.5) ** 2 - np.log(0.5 * np.sqrt(2 * np.pi)), 1)
    np.testing.assert_allclose(lp, ref, rtol=1e-4, atol=1e-4)
    wrong = jax.vmap(env.transition_log_prob)(s0, (a + 1) % 4, s1)
    assert np.mean(np.asarray(wrong) < lp) > 0.6  # the taken action explains the move better
    np.testing.assert_allclose(np.asarray(jax.vmap(env.sensitive)(s1)), np.asarray(s1["pos"])[:, 1])


def _mixture(n, means, sd=1.0, probs=None):
    """a ~ p, u | a ~ N(means[a], sd^2): samples, exact I(a;u) and the Gaussian value by quadrature."""
    means = np.asarray(means, float)
    probs = np.full(len(means), 1 / len(means)) if probs is None else np.asarray(probs)
    a = RNG.choice(len(means), n, p=probs)
    u = means[a] + sd * RNG.normal(size=n)
    grid = np.linspace(means.min() - 12 * sd, means.max() + 12 * sd, 40001)
    pu = (probs[:, None] * np.exp(-0.5 * ((grid[None] - means[:, None]) / sd) ** 2)).sum(0) / (sd * np.sqrt(2 * np.pi))
    h_u = -np.trapezoid(pu * np.log(np.maximum(pu, 1e-300)), grid)
    exact = h_u - 0.5 * np.log(2 * np.pi * np.e * sd**2)
    var = sd**2 + np.sum(probs * (means - probs @ means) ** 2)
    gaussian = 0.5 * np.log(var / sd**2)  # = exact + negentropy of the mixture
    return a, u, exact, gaussian


@pytest.mark.parametrize("means", [[0.0, 0.0, 0.0, 0.0], [-0.3, 0.3], [-2.0, 0.0, 1.0, 3.0], [-3.0, 3.0]])
def test_gaussian_and_knn_mi_of_a_discrete_action_and_a_continuous_u(means):
    a, u, exact, gaussian = _mixture(12000, means)
    g = float(gaussian_mi(jnp.asarray(a), jnp.asarray(u, jnp.float32), 4))
    assert g == pytest.approx(gaussian, abs=0.015)  # the Gaussian-discriminator value, analytically
    assert knn_mi_discrete(u, a) == pytest.approx(exact, abs=0.03)  # no Gaussian assumption
    bound = gaussian_classifier_bound(u, a)["mi"]  # held-out, the right model class: tight from below
    assert exact - 0.04 < bound < exact + 0.03
    if exact < 0.05:  # nearly Gaussian marginal: the two agree with the exact MI
        assert g == pytest.approx(exact, abs=0.015)
    else:  # separated components: the Gaussian assumption overstates it by the negentropy
        assert g > exact + 0.01 and (means[0] != -3.0 or g > exact + 0.3)


def test_learned_gaussian_discriminator_reaches_the_maximum_likelihood_fit():
    n, T, A = 512, 3, 4
    a = RNG.integers(0, A, (n, T))
    shift = np.array([[-1.0, 0.0, 1.0, 2.0], [0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, -2.0]])  # [T, A]
    u = shift[np.arange(T)[None], a] + RNG.normal(size=(n, T)) * np.array([1.0, 1.0, 0.5])
    a, u = jnp.asarray(a), jnp.asarray(u, jnp.float32)
    disc = GaussianMLPDiscriminator(A, T, hidden=(16,), lr=3e-2, steps=300)
    state = disc.init(jax.random.PRNGKey(0))
    before, _ = disc.batch_mi(state, a, u)
    state, metrics = jax.jit(disc.update)(state, a, u)
    after, _ = disc.batch_mi(state, a, u)
    target = np.asarray(gaussian_mi(a, u, A))
    np.testing.assert_allclose(np.asarray(before), 0.0, atol=0.05)  # a fresh discriminator predicts nothing
    np.testing.assert_allclose(np.asarray(after), target, atol=0.03)
    assert target[1] < 0.02 and target[0] > 0.3 and target[2] > 0.5


def test_discriminator_state_checkpoints_and_resumes_identically(tmp_path):
    cfg = particle_cfg(**{"train.batch_size": 16, "train.log_every": 3, "train.epochs": 6, "policy.hidden": [8],
                          "policy.critic_hidden": [8], "estimator.disc_hidden": [8]})
    env = make_env(cfg.env)
    algo = ScorePG(env, cfg)
    member = Member(key=jax.random.PRNGKey(3), lam0=jnp.full(10, 5.0), eps=jnp.zeros(10), dual_lr=jnp.asarray(0.0))
    run_chunk = jax.jit(algo.run_chunk)
    s0 = algo.init(member)
    s1, m1, _ = run_chunk(s0, member)
    assert np.isfinite(np.asarray(m1["loss_discriminator"])).all()
    assert not np.allclose(np.asarray(jax.tree.leaves(s1.discriminator.params)[0]),
                           np.asarray(jax.tree.leaves(s0.discriminator.params)[0]))  # trained alongside
    save_checkpoint(tmp_path, s1, 3)
    restored, it, _ = load_checkpoint(tmp_path, s0)
    assert it == 3
    s2, m2, _ = run_chunk(s1, member)
    s2r, m2r, _ = run_chunk(restored, member)
    for x, y in zip(jax.tree.leaves(s2), jax.tree.leaves(s2r)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("args, message", [
    (["run", "particle", "estimator.discriminator=tabular"], "needs a discrete u"),
    (["run", "vpn", "estimator.discriminator=gaussian_mlp"], "models a continuous u"),
    (["run", "particle", "estimator.discriminator=kde"], "estimator.discriminator must be one of"),
    (["run", "particle", "estimator.disc_steps=0"], "disc_steps must be >= 1"),
    (["run", "particle", "env.dt=0"], "env.dt must be > 0"),
])
def test_bad_particle_inputs_are_one_line_errors(args, message, tmp_path, capsys):
    assert main([*args, f"hydra.run.dir={tmp_path / 'r'}"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_particle_smoke_run_hides_u_and_spreads_it(tmp_path, capsys):
    run_dir = tmp_path / "particle"
    proc = mipriv("run", "particle", "seeds=1", "train.epochs=200", "eval.episodes=2048", "eval.log_episodes=64",
                  "progress=false", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    results = json.loads((run_dir / "results.json").read_text())
    free, hidden = results["arms"]["lambda=0"], results["arms"]["lambda=20"]
    for arm in (free, hidden):
        assert {"mi_per_t", "mi_per_t_knn", "u_var_per_t", "x_var_per_t"} <= set(arm) and len(arm["mi_per_t"]) == 10
        assert "Gaussian discriminator" in arm["sampled"]["estimator"]
    assert np.mean(free["mi_per_t"]) > 0.1 and np.mean(free["mi_per_t_knn"]) > 0.1
    assert max(hidden["mi_per_t"]) < 0.5 * np.mean(free["mi_per_t"])
    assert np.mean(hidden["u_var_per_t"]) > 1.3 * np.mean(free["u_var_per_t"])
    assert hidden["reward_mean"] < free["reward_mean"]
    assert "lambda=0" in results["paper"] and "note" in results["paper"]
    plot = mipriv("plot", "particle", "--runs", str(run_dir))
    assert plot.returncode == 0, plot.stderr
    assert (run_dir / "figures" / "particle_trajectories.png").is_file()
    assert (run_dir / "figures" / "particle_trajectories.pdf").is_file()
    rows = [ln for ln in build_report(run_dir).splitlines() if ln.startswith("| particle |")]
    assert len(rows) == 4 and all(("| reproduced |" in r) or ("| differs |" in r) for r in rows)
    ratio = sum(hidden["u_var_per_t"]) / sum(free["u_var_per_t"])
    assert f"| {ratio:.3f} | >= 1.3 | reproduced |" in next(r for r in rows if "u-variance" in r)
    worst = max(hidden["mi_per_t"])
    expected = "reproduced" if worst <= 0.02 else "differs"
    assert f"| {expected} |" in next(r for r in rows if "every t" in r)
    audit = mipriv("audit", str(run_dir), "--n", "2000")
    assert audit.returncode == 0, audit.stderr
    report = json.loads((run_dir / "audit.json").read_text())
    assert main(["audit", str(run_dir), "--threat", "tau_a"]) == 2  # whole action sequences: refused
    assert "use --threat a_t" in capsys.readouterr().err
    free_a, hidden_a = (report["arms"][k][0]["mean"] for k in ("lambda=0", "lambda=20"))
    assert free_a["knn"] > 0.1 and free_a["classifier_bound"] > 0.05
    assert hidden_a["knn"] < 0.5 * free_a["knn"]
