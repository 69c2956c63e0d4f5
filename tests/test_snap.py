"""SNAP allocation: the ACS loader and committed summary, the env's exact dynamics density, and a
smoke run of `mipriv run/plot/audit/report snap`."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy import stats

from mipriv.cli import main
from mipriv.config import SnapEnvConfig
from mipriv.data.acs import load_acs_csv, load_incomes, load_summary, summarize
from mipriv.envs import Env
from mipriv.envs.snap import log_gauss_uniform_pdf, make_snap
from mipriv.errors import UserError

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "acs_dc_race_income.csv"
needs_shared = pytest.mark.skipif(not SHARED.is_file(), reason=f"ACS microdata not present at {SHARED}")


def snap_env(**overrides):
    cfg = OmegaConf.structured(SnapEnvConfig())
    for k, v in overrides.items():
        OmegaConf.update(cfg, k, v)
    return make_snap(cfg)


def test_income_step_density_is_the_sampled_one():
    env = snap_env()
    assert isinstance(env, Env)
    sigma, lo, hi = env.noise_std, env.benefit_low, env.benefit_high
    assert (sigma, lo, hi, env.poverty_line) == pytest.approx((0.1, 0.1512, 0.72, 2.49))  # $10,000 units
    # a = 1: N(0, s^2) + U(lo, hi), against the convolution integral by quadrature, tails included
    d = np.linspace(-2.0, 3.0, 41)
    g = np.linspace(lo, hi, 40001)
    ref = np.log([np.trapezoid(stats.norm.pdf(x - g, 0, sigma), g) / (hi - lo) for x in d])
    np.testing.assert_allclose(np.asarray(log_gauss_uniform_pdf(jnp.asarray(d), sigma, lo, hi)), ref, rtol=2e-4, atol=1e-4)
    far = np.asarray(log_gauss_uniform_pdf(jnp.asarray([-60.0, 60.0]), sigma, lo, hi))
    assert np.all(np.isfinite(far)) and np.all(far < -1e5)  # log space: no underflow to -inf
    # the env draws its steps from that density (a = 0: a Gaussian)
    n = 50000
    reset = jax.jit(jax.vmap(env.reset))
    step_fn = jax.jit(jax.vmap(env.step))
    log_prob = jax.jit(jax.vmap(env.transition_log_prob))
    s0 = reset(jax.random.split(jax.random.PRNGKey(0), n))
    for a in (0, 1):
        acts = jnp.full(n, a, jnp.int32)
        s1, r = step_fn(jax.random.split(jax.random.PRNGKey(1 + a), n), s0, acts)
        step = np.asarray(s1["x"] - s0["x"])
        hist, edges = np.histogram(step, bins=40, range=(-0.4, 1.0), density=True)
        mid = (edges[1:] + edges[:-1]) / 2
        lp = log_prob(s0, acts, s1)
        density = np.exp(np.asarray(log_prob({"x": jnp.zeros(40), "u": jnp.zeros(40, jnp.int32)}, jnp.full(40, a),
                                              {"x": jnp.asarray(mid, jnp.float32), "u": jnp.zeros(40, jnp.int32)})))
        np.testing.assert_allclose(hist, density, atol=0.05 * density.max())
        assert np.all(np.isfinite(np.asarray(lp)))
        shortfall = np.maximum(0.0, 2.49 - np.asarray(s1["x"]))
        np.testing.assert_allclose(np.asarray(r), -shortfall**2, rtol=1e-5, atol=1e-5)  # benefit_cost = 0: the paper's
    flipped = {"x": s1["x"], "u": 1 - s1["u"]}
    assert np.all(np.isneginf(np.asarray(log_prob(s0, acts, flipped))))
    costly = snap_env(benefit_cost=0.05)
    _, r1 = costly.step(jax.random.PRNGKey(0), {"x": jnp.float32(10.0), "u": jnp.int32(0)}, jnp.int32(1))
    assert float(r1) == pytest.approx(-0.05)
    assert np.asarray(env.observe({"x": jnp.float32(100.0), "u": jnp.int32(1)})).tolist() == [5.0, 1.0]


def test_committed_summary_defines_the_initial_distribution():
    s = load_summary()
    assert s.counts == (2933, 2371) and s.total == 5304
    levels, q = s.quantile_table()
    assert levels.shape == (201,) and q.shape == (2, 201) and np.all(np.diff(q, axis=1) >= 0)
    env = snap_env()
    n = 200000
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), n))
    u, x = np.asarray(s0["u"]), np.asarray(s0["x"])
    assert abs(u.mean() - 2371 / 5304) < 0.005
    for g in (0, 1):
        # mean of the piecewise-linear inverse CDF (+ the KDE's zero-mean noise), exactly
        mean = np.sum((q[g, 1:] + q[g, :-1]) / 2 * np.diff(levels)) / 1e4
        xs = x[u == g]
        assert abs(xs.mean() - mean) < 4 * xs.std() / np.sqrt(len(xs))
        # CDF of the KDE: F(c) = E_v[Phi((c - Q(v)) / bandwidth)], Q the interpolated quantiles ($10,000 units)
        v = (np.arange(100000) + 0.5) / 100000
        base = np.interp(v, levels, q[g]) / 1e4
        for c in (0.0, 2.49, 6.0, 15.0):
            cdf = stats.norm.cdf((c - base) / env.bandwidth).mean()
            assert abs(np.mean(xs <= c) - cdf) < 4 * np.sqrt(cdf * (1 - cdf) / len(xs)) + 1e-4


@needs_shared
def test_acs_loader_counts_and_summary_match_the_shared_file():
    data = load_acs_csv(SHARED)
    assert data.total == 5304 and data.counts == (2933, 2371)
    committed = json.loads((Path(__file__).resolve().parents[1] / "mipriv" / "data" / "acs_dc_income_summary.json").read_text())
    fresh = summarize(data)
    for name in ("White", "Black"):
        assert fresh["groups"][name]["count"] == committed["groups"][name]["count"]
        np.testing.assert_allclose(fresh["groups"][name]["quantiles"], committed["groups"][name]["quantiles"], atol=0.01)
    # the default (summary) initial incomes against the records' own KDE
    n = 100000
    keys = jax.random.split(jax.random.PRNGKey(4), n)
    a = jax.jit(jax.vmap(snap_env().reset))(keys)
    b = jax.jit(jax.vmap(snap_env(data_path=str(SHARED)).reset))(keys)
    for g in (0, 1):
        xa, xb = np.asarray(a["x"])[np.asarray(a["u"]) == g], np.asarray(b["x"])[np.asarray(b["u"]) == g]
        assert stats.ks_2samp(xa, xb).statistic < 0.015
        assert abs(xa.mean() - xb.mean()) < 0.02 * xb.mean()


def test_pums_layouts_and_bad_files(tmp_path):
    persons = tmp_path / "psam_p11.csv"
    persons.write_text("SERIALNO,SPORDER,RAC1P\nA,1,1\nA,2,2\nB,1,2\nC,1,1\nD,1,6\nE,1,2\n")
    (tmp_path / "psam_h11.csv").write_text("SERIALNO,HINCP,TYPE\nA,50000,1\nB,-1200,1\nC,,2\nD,70000,1\nE,9000,1\n")
    data = load_acs_csv(persons)
    assert data.counts == (1, 3)  # C has no income; D is neither group
    np.testing.assert_allclose(sorted(data.incomes[1]), [-1200.0, 9000.0, 50000.0])
    flat = tmp_path / "flat.csv"
    flat.write_text(",RAC1P,HINCP\n0,1,100\n1,2,\n2,2,300\n")
    assert load_acs_csv(flat).counts == (1, 1)
    bad = tmp_path / "bad.csv"
    bad.write_text("RACE,INCOME\n1,2\n")
    lonely = tmp_path / "sub" / "psam_p11.csv"
    lonely.parent.mkdir()
    lonely.write_text("SERIALNO,RAC1P\nA,1\n")
    for path, fragment in ((tmp_path / "nope.csv", "no such file"), (bad, "no RAC1P column"), (lonely, "no household file")):
        with pytest.raises(UserError, match=fragment):
            load_acs_csv(path)
    junk = tmp_path / "summary.json"
    junk.write_text('{"levels": [0, 1]}')
    with pytest.raises(UserError, match="not an income summary"):
        load_incomes(str(junk))
    assert load_incomes(None).counts == (2933, 2371)


def test_missing_data_path_is_one_line(capsys):
    assert main(["run", "snap", "env.data_path=/nonexistent/acs.csv"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "env.data_path: no such file /nonexistent/acs.csv" in err


def test_snap_smoke_run_plot_audit_report(tmp_path, capsys):
    run_dir = tmp_path / "snap"
    assert main(["run", "snap", "seeds=1", "train.epochs=300", "eval.episodes=2048", "eval.log_episodes=8",
                 "progress=false", f"hydra.run.dir={run_dir}"]) == 0
    results = json.loads((run_dir / "results.json").read_text())
    assert results["reference"]["records"] == {"total": 5304, "White": 2933, "Black": 2371}
    assert results["paper"]["records"] == results["reference"]["records"]
    free, con = results["arms"]["lambda=0"], results["arms"]["lambda=1"]
    assert free["mi_mean"] > 0.01 and con["mi_mean"] < 0.25 * free["mi_mean"]  # the constraint bites already
    assert con["final_income_w1_vs"] == "lambda=0" and "final_income_w1" not in free
    for arm in (free, con):
        fin, ini = arm["final_income"], arm["initial_income"]
        # SNAP only adds income: fewer below the line at the end, for both groups
        assert all(fin[g]["below_poverty"] < ini[g]["below_poverty"] for g in ("White", "Black"))
        assert len(arm["give_rate"]["Black"]) == 4
    # unconstrained: SNAP targeted at the poorer group; constrained: similar rates for both
    assert free["give_rate"]["Black"][0] > free["give_rate"]["White"][0] + 0.1
    assert abs(con["give_rate"]["Black"][0] - con["give_rate"]["White"][0]) < 0.1
    assert main(["plot", "snap", "--runs", str(run_dir)]) == 0
    assert (run_dir / "figures" / "snap_income.png").is_file() and (run_dir / "figures" / "snap_income.pdf").is_file()
    assert main(["audit", str(run_dir), "--n", "2000"]) == 0
    audit = json.loads((run_dir / "audit.json").read_text())
    assert audit["arms"]["lambda=0"][0]["mean"]["plugin_mm"] > audit["arms"]["lambda=1"][0]["mean"]["plugin_mm"]
    assert main(["report", "--runs", str(run_dir)]) == 0
    rows = [ln for ln in (run_dir / "report.md").read_text().splitlines() if ln.startswith("| snap |")]
    assert len(rows) == 6 and sum("| reproduced |" in r for r in rows) >= 4
    capsys.readouterr()
