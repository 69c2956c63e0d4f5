"""Customer service: the environment's model, and per-timestep multipliers controlling I(a_t;u)."""

import json

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.envs import Env
from mipriv.envs.customer import CustomerEnv
from tests.test_cli import mipriv


def test_customer_env_samples_its_own_density():
    env = CustomerEnv(alpha=0.3)
    assert isinstance(env, Env)
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 20000))
    u = np.asarray(s0["u"])
    x = np.asarray(s0["x"])
    assert abs(u.mean() - 0.5) < 0.02
    assert abs(x[u == 1].mean() - 2.0) < 0.03 and abs(x[u == 0].std() - 0.5) < 0.02
    a = jnp.ones(20000, jnp.int32)
    s1, r = jax.vmap(env.step)(jax.random.split(jax.random.PRNGKey(1), 20000), s0, a)
    step = np.asarray(s1["x"]) - x
    np.testing.assert_allclose(step[u == 1].mean(), 1.3, atol=0.02)  # 2a-1 + alpha u
    np.testing.assert_allclose(step.std(), np.sqrt(0.25 + 0.3**2 * 0.25), atol=0.02)
    np.testing.assert_allclose(np.asarray(r), -np.abs(np.asarray(s1["x"])))
    # the density the estimator uses is the one sampled from
    lp = jax.vmap(env.transition_log_prob)(s0, a, s1)
    ref = -0.5 * ((step - 1.0 - 0.3 * u) / 0.5) ** 2 - np.log(0.5 * np.sqrt(2 * np.pi))
    np.testing.assert_allclose(np.asarray(lp), ref, rtol=1e-4, atol=1e-4)
    flipped = {"x": s1["x"], "u": 1 - s1["u"]}
    assert np.all(np.isneginf(np.asarray(jax.vmap(env.transition_log_prob)(s0, a, flipped))))


def test_per_timestep_lambdas_control_the_mi(tmp_path):
    run_dir = tmp_path / "customer"
    proc = mipriv("run", "customer", "seeds=1", "eval.episodes=8192", "model_free.enabled=false", "progress=false",
                  f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    arms = json.loads((run_dir / "results.json").read_text())["arms"]
    free, first, later = (arms[k]["mi_per_t"] for k in ("lambda=(0,...,0)", "lambda=(10,0,...,0)", "lambda=(0,10,...,10)"))
    assert free[0] > 0.1  # unconstrained: u shows in the first actions
    assert first[0] < 0.02 and first[1] > 0.2  # hidden at t=1, exposed once the constraint lifts
    assert later[0] > 0.2 and max(later[1:]) < 0.02  # exposed at t=1 only
    assert all(a["source"] == "sampled" for a in arms.values())
    plot = mipriv("plot", "customer", "--runs", str(run_dir))
    assert plot.returncode == 0 and (run_dir / "figures" / "customer_timesteps.pdf").is_file()
    # u-shielded (alpha = 0): I(tau_a, tau_x; u) >= I(x_1; u) ~ 0.62 for every policy, however
    # well its actions hide u (the appendix lemma: the model-free bound is loose here)
    audit = mipriv("audit", str(run_dir), "--threat", "tau_a,tau_x", "--n", "4000")
    assert audit.returncode == 0, audit.stderr
    report = json.loads((run_dir / "audit.json").read_text())
    for entries in report["arms"].values():
        m = entries[0]["mean"]
        assert 0.55 < m["knn"] < 0.72 and 0.5 < m["classifier_bound"] <= m["knn"] + 0.05
        assert m["adversary_accuracy"] > 0.95


def test_customer_budget_sweep_runs(tmp_path):
    root = tmp_path / "sweep"
    proc = mipriv("sweep", "customer", "--eps", "0.05", "--seeds", "2", "train.epochs=200", "eval.episodes=512",
                  "progress=false", f"hydra.sweep.dir={root}")
    assert proc.returncode == 0, proc.stderr
    assert len(list(root.glob("eps=0.05_seed=*/results.json"))) == 2
