"""Full-configuration checks, run on purpose: `python3 -m pytest -m slow` (about 9 minutes on 2 cores, particle and snap included)."""

import json

import pandas as pd
import pytest

from tests.test_cli import mipriv

pytestmark = pytest.mark.slow


def test_default_vpn_budget_sweep_is_monotone_and_meets_its_budgets(tmp_path):
    root = tmp_path / "sweep"
    proc = mipriv("sweep", "vpn", "progress=false", f"hydra.sweep.dir={root}")
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(root / "summary.csv")
    by_eps = df.groupby("eps").reward.mean()
    assert (by_eps.diff().dropna() >= -0.01).all()  # non-decreasing in the budget, up to float noise
    assert by_eps.loc[0.0] == pytest.approx(8.1, abs=0.02) and by_eps.loc[1.4] == pytest.approx(10.0, abs=0.02)
    assert (df.mi_max_t <= df.eps + 0.05).all()  # per-timestep budgets, up to dual-ascent slack


def test_full_comparisons(tmp_path):
    for experiment in ("dpql-compare", "mirl-compare"):
        run_dir = tmp_path / experiment
        proc = mipriv("run", experiment, "progress=false", f"hydra.run.dir={run_dir}")
        assert proc.returncode == 0, proc.stderr
        arms = json.loads((run_dir / "results.json").read_text())["arms"]
        ours = arms["ours_lambda=1"]
        assert ours["reward_mean"] == pytest.approx(8.1, abs=0.02) and ours["mi_mean"] < 0.01
        if experiment == "mirl-compare":
            mirl = arms["mirl_beta=0.1"]
            assert mirl["reward_mean"] == pytest.approx(6.3, abs=0.4) and mirl["mi_state_mean"] < 0.005
        else:  # DPQL: more noise, less MI and less reward (the paper's sigma=5 point is not reached)
            lo, hi = arms["dpql_sigma=0.1"], arms["dpql_sigma=5.0"]
            assert lo["mi_mean"] > hi["mi_mean"] and lo["reward_mean"] > hi["reward_mean"]
            assert ours["reward_mean"] > hi["reward_mean"] and ours["mi_mean"] <= hi["mi_mean"] + 0.01


def test_full_particle_reproduces_figure_2(tmp_path):
    """The paper configuration (about 3.5 min on 2 shared cores): constrained I(a_t;u_t) ~0 at every t
    under the Gaussian discriminator (and by kNN), with much higher u-variance and lower reward."""
    run_dir = tmp_path / "particle"
    proc = mipriv("run", "particle", "progress=false", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    arms = json.loads((run_dir / "results.json").read_text())["arms"]
    free, hidden = arms["lambda=0"], arms["lambda=20"]
    assert max(hidden["mi_per_t"]) <= 0.02 and max(hidden["mi_per_t_knn"]) <= 0.03
    assert min(free["mi_per_t"]) > 0.03 and free["mi_per_t"][0] > 0.3
    assert sum(hidden["u_var_per_t"]) >= 1.3 * sum(free["u_var_per_t"])
    assert hidden["reward_mean"] < free["reward_mean"]
    assert abs(sum(free["u_var_per_t"]) / sum(free["x_var_per_t"]) - 1) < 0.1  # unconstrained: x and u alike


def test_full_snap_run_meets_every_report_row(tmp_path):
    run_dir = tmp_path / "snap"
    proc = mipriv("run", "snap", "progress=false", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    arms = json.loads((run_dir / "results.json").read_text())["arms"]
    assert arms["lambda=0"]["mi_mean"] > 0.02 and arms["lambda=1"]["mi_mean"] < 0.002
    assert arms["lambda=1"]["reward_mean"] > arms["lambda=0"]["reward_mean"] - 0.1  # a small price for the constraint
    report = mipriv("report", "--runs", str(run_dir))
    rows = [ln for ln in report.stdout.splitlines() if ln.startswith("| snap |")]
    assert len(rows) == 6 and all("| reproduced |" in r for r in rows), "\n".join(rows)
