"""`mipriv run/sweep/plot/audit/report` on ant and pusher (CPU smoke configuration, +preset=robotics_smoke).

Bad input is rejected before anything compiles (default suite). The end-to-end smoke runs compile MJX
programs (the PPO step, the reverse-mode k-step unroll, the evaluation), minutes on 2 CPU cores: one
`mipriv run pusher` and one `mipriv run ant` are in the default suite (the issue's CPU smoke in CI);
the ant run with the gradient-norm curve, plot / audit / report, and the pusher sweep are in -m slow."""

from __future__ import annotations

import csv
import functools
import json

import numpy as np
import pytest

from tests.test_cli import mipriv as cli_mipriv

SMOKE = ["+preset=robotics_smoke", "progress=false"]
mipriv = functools.partial(cli_mipriv, timeout=3000)  # MJX programs compile for minutes on 2 CPU cores


def _mi_rows(run_dir):
    """metrics.csv of a smoke run (2 arms x 2 iterations), each row with a finite, non-zero MI-gradient
    norm and no dropped unroll (the MI term ran through the reverse-mode MJX steps)."""
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert len(rows) == 4
    for row in rows:
        assert 0 < float(row["mi_grad_norm"]) < 1e6 and float(row["mi_dropped"]) == 0, row
    return rows


def _check_smoke_run(run_dir, experiment, traj_shape):
    """The output contract of a finished two-arm smoke run (2 iterations, horizon 10, 2 logged episodes
    of per-step positions ``traj_shape``): finite reward and MI per arm, MI per t, a resumable
    checkpoint, the logs; returns (results, metrics rows)."""
    results = json.loads((run_dir / "results.json").read_text())
    assert results["experiment"] == experiment and set(results["arms"]) == {"unconstrained", "constrained"}
    for name, arm in results["arms"].items():
        assert np.isfinite(arm["reward_mean"]) and np.isfinite(arm["mi_mean"]), name
        assert len(arm["mi_per_t"]) == 10 and np.all(np.isfinite(arm["mi_per_t"])), name
        # the training predictor's reading of the evaluation episodes (what the constraint saw), finite
        seen = arm["mi_per_t_training_predictor"]
        assert len(seen) == 10 and np.all(np.isfinite(seen)) and np.abs(seen).max() > 0, name  # (an untrained psi reads 0)
    assert results["training"]["iterations"] == 2 and results["training"]["stopped_by"] is None
    rows = _mi_rows(run_dir)
    for row in rows:
        assert np.isfinite(float(row["grad_norm"])) and float(row["steps_skipped"]) == 0, row
    # "final_update": each member's last approx_kl, as metrics.csv's last row of that member has it
    last = {(r["arm"], int(r["seed"])): float(r["approx_kl"]) for r in rows}
    members = results["final_update"]["members"]
    assert {(m["arm"], m["seed"]): m["approx_kl"] for m in members} == pytest.approx(last)
    assert all(m["iteration"] == 1 and m["last"] == 2 for m in members), members
    with np.load(run_dir / "evaluation.npz") as ev:
        assert ev["constrained::0::traj::x"].shape == traj_shape
    for name in ("config.yaml", "trajectories.mcap", "recording.rrd", "checkpoint/LATEST.json"):
        assert (run_dir / name).is_file(), name
    assert json.loads((run_dir / "status.json").read_text())["state"] == "completed"
    # the last checkpoint's policy snapshot holds the final parameters and lambda (`mipriv evaluate --at 2`)
    with np.load(run_dir / "snapshots" / "params-000000002.npz") as snap, np.load(run_dir / "params.npz") as final:
        assert set(final.files) < set(snap.files) and all(np.array_equal(snap[k], final[k]) for k in final.files)
        assert any(k.startswith("constrained::0::predictor/") for k in final.files)  # the training predictor too
        for name, arm in results["arms"].items():
            assert snap[f"{name}::0::lam"].tolist() == pytest.approx(arm["per_seed"][0]["lam_final"]), name
    return results, rows


@pytest.mark.parametrize("override, message", [
    ("ppo.num_envs=5", "must be a multiple of ppo.num_minibatches"),
    ("mi.k=9", "mi.k=9 must be <= ppo.unroll_length"),
    ("env.backend=spring", "env.backend must be one of"),
    ("mi.grad_norm_ks=[0]", "mi.grad_norm_ks must be > 0"),
    ("mi.max_grad_norm=0", "mi.max_grad_norm must be > 0 or null"),
    ("ppo.final_kl_warn=0", "ppo.final_kl_warn must be > 0 or null"),
    ("env.ball_layout=split", "env.ball_layout must be 'shared' or 'split' (the multi-pusher only)"),
    ("mi.term=entropy", "mi.term must be 'likelihood' (Algorithm 3) or 'posterior_kl'"),
    ("train.init_from=/nonexistent/run", "train.init_from=/nonexistent/run: not a run directory"),
])
def test_bad_robotics_overrides_fail_in_one_line(tmp_path, capsys, override, message):
    from mipriv.cli import main

    assert main(["run", "ant", *SMOKE, override, f"hydra.run.dir={tmp_path / 'r'}"]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("mipriv: error")]
    assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "r").exists()  # rejected before a run directory is made


def test_pusher_on_cpu_warns_of_the_stall_only_without_either_cure(capsys, monkeypatch):
    """MI-PPO's training_warning, which the runner prints (mipriv.errors.warn) before training only
    (not in `mipriv evaluate` / `audit`, which build the same algorithm): only where jaxlib 0.10's LAPACK
    kernels can still deadlock (no sliced lowering, env.inline_cholesky off) and a program has > 256 envs."""
    from omegaconf import OmegaConf

    import mipriv.envs.robotics  # noqa: F401  (importing it installs the sliced lowering: the default)
    from mipriv.algorithms.mi_ppo import cpu_stall_warning
    from mipriv.envs import mjx_compat
    from mipriv.errors import warn

    def cfg(kind, backend, n, inline=None):
        return OmegaConf.create({"env": {"kind": kind, "backend": backend, "inline_cholesky": inline},
                                 "ppo": {"num_envs": n}})

    for inline in (None, True, False):  # the default: the sliced lowering is installed
        assert cpu_stall_warning(cfg("pusher", "mjx", 512, inline)) is None
    if not mjx_compat.lapack_can_deadlock():  # a GPU, or a jaxlib without the deadlock
        return
    monkeypatch.setitem(mjx_compat._SLICING, "installed", False)  # a jax whose lowerings could not be sliced
    assert cpu_stall_warning(cfg("pusher", "mjx", 512)) is None  # then env.inline_cholesky defaults to on
    warn(cpu_stall_warning(cfg("pusher", "mjx", 512, inline=False)))
    err = capsys.readouterr().err
    assert err.startswith("mipriv: warning: ppo.num_envs=512") and "<=256" in err and err.count("\n") == 1
    assert cpu_stall_warning(cfg("pusher", "mjx", 256, inline=False)) is None
    assert cpu_stall_warning(cfg("ant", "mjx", 4096, inline=False)) is None
    assert cpu_stall_warning(cfg("pusher", "generalized", 512, inline=False)) is None


def test_pusher_run_smoke_on_cpu(tmp_path):
    """`mipriv run pusher` at smoke size in the default suite (the issue's CPU smoke in CI): both arms
    train with the MI term on, through k = 2 reverse-mode MJX steps (finite, non-zero d I / d phi, no
    unroll dropped), and the run writes the output contract. XLA's CPU codegen runs at optimisation
    level 0, as in the whole suite (tests/xla_flags.py: compiled in 129 s instead of 203 s on 2 cores)."""
    run_dir = tmp_path / "pusher"
    proc = mipriv("run", "pusher", *SMOKE, f"hydra.run.dir={run_dir}", subprocess_run=True)  # as a user runs it; its compile memory leaves with it
    assert proc.returncode == 0, proc.stderr[-3000:]
    results, _ = _check_smoke_run(run_dir, "pusher", (2, 10, 6))  # ball 0, ball 1, fingertip xy per step
    for name, arm in results["arms"].items():
        assert arm["ball_motion"]["episodes"] == 2, name


def test_ant_run_smoke_on_cpu(tmp_path):
    """`mipriv run ant` at smoke size in the default suite (the issue's CPU smoke in CI), as the pusher's:
    the MI term through k = 2 reverse-mode MJX steps of the turning-ant, the output contract, torso xy
    per logged step. (The gradient-norm curve, plot, audit and report: the -m slow test below.)"""
    run_dir = tmp_path / "ant"
    proc = mipriv("run", "ant", *SMOKE, f"hydra.run.dir={run_dir}", subprocess_run=True)  # as a user runs it; its compile memory leaves with it
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_smoke_run(run_dir, "ant", (2, 10, 2))


@pytest.mark.slow
def test_ant_smoke_run_plot_audit_report(tmp_path):
    """`mipriv run ant` at smoke size with the gradient-norm curve over k = 1, 2 (+46 s of compile on 2
    cores, session 19), then `mipriv plot ant`, `audit` and `report`. In -m slow; the plain run is in
    the default suite (above)."""
    run_dir = tmp_path / "ant"
    proc = mipriv("run", "ant", *SMOKE, "mi.grad_norm_ks=[1,2]", f"hydra.run.dir={run_dir}", subprocess_run=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _, rows = _check_smoke_run(run_dir, "ant", (2, 10, 2))  # torso xy per step
    assert "lam" in rows[0]
    for row in rows:
        assert 0 < float(row["mi_grad_norm_k1"]) < 1e6 and 0 < float(row["mi_grad_norm_k2"]) < 1e6, row
    plot = mipriv("plot", "ant", "--runs", str(run_dir))
    assert plot.returncode == 0, plot.stderr
    for stem in ("robotics_mi_reward_ant", "ant_qualitative", "grad_norm_horizon_ant"):
        assert (run_dir / "figures" / f"{stem}.png").is_file(), stem
    audit = mipriv("audit", str(run_dir), "--threat", "a_t", "--n", "100")
    assert audit.returncode == 0, audit.stderr
    assert set(json.loads((run_dir / "audit.json").read_text())["arms"]) == {"unconstrained", "constrained"}
    report = mipriv("report", "--runs", str(tmp_path))
    assert report.returncode == 0 and "turning-ant" in report.stdout
    # `mipriv evaluate` reloads the training predictor (params.npz) and reads the same episodes again
    before = json.loads((run_dir / "results.json").read_text())
    again = mipriv("evaluate", str(run_dir))
    assert again.returncode == 0, again.stderr[-3000:]
    after = json.loads((run_dir / "results.json").read_text())
    for name in before["arms"]:
        np.testing.assert_allclose(after["arms"][name]["mi_per_t_training_predictor"],
                                   before["arms"][name]["mi_per_t_training_predictor"], atol=1e-5)
    # a run started from this one's networks (train.init_from) says so in results.json and its table
    warm = tmp_path / "warm"
    proc = mipriv("run", "ant", *SMOKE, f"train.init_from={run_dir}", f"hydra.run.dir={warm}", subprocess_run=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    start = json.loads((warm / "results.json").read_text())["training"]["init_from"]
    assert start == {"run": str(run_dir), "member": "unconstrained seed 0", "iteration": 2, "observes_u": True,
                     "trained_iterations": 2}
    assert f"STARTED FROM: {run_dir} (unconstrained seed 0, iteration 2)" in proc.stdout


@pytest.mark.slow
def test_pusher_sweep_with_unconstrained_member(tmp_path):
    root = tmp_path / "sweep"
    proc = mipriv("sweep", "pusher", "--eps", "0.01,inf", *SMOKE, f"hydra.sweep.dir={root}", subprocess_run=True)
    assert proc.returncode == 0, proc.stderr
    for member in ("eps=0.01_seed=0", "eps=inf_seed=0"):  # each member's own "final_update" (sweep.py)
        res = json.loads((root / member / "results.json").read_text())
        rows = list(csv.DictReader((root / member / "metrics.csv").open()))
        assert [(m["arm"], m["approx_kl"]) for m in res["final_update"]["members"]] == [
            (rows[-1]["arm"], pytest.approx(float(rows[-1]["approx_kl"])))], member
    free = json.loads((root / "eps=inf_seed=0" / "results.json").read_text())["arms"]["eps=inf"]
    assert free["lam_final"] == 0.0  # eps = inf: lambda stays at lam_init
    motion = free["ball_motion"]  # experiments.pusher.arm_extras over the logged evaluation episodes
    assert motion["episodes"] >= 1 and 0.0 <= motion["inactive_moved_1cm"] <= 1.0 and motion["active_path_m"] >= 0.0
    plot = mipriv("plot", "pusher", "--runs", str(root))
    assert plot.returncode == 0, plot.stderr
    figs = root / "figures"  # a sweep's figures: in the sweep directory
    assert (figs / "robotics_mi_reward_pusher.png").is_file() and (figs / "pusher_qualitative.png").is_file()
