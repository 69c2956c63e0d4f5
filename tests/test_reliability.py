"""Checkpoints, --resume, killed runs, the failure path, concurrent runs, and bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from mipriv.checkpoint import CHECKPOINT_DIR, MARKER, checkpoint_iteration
from mipriv.cli import main
from mipriv.loggers import read_mcap, read_metric_rows, read_rrd
from mipriv.runner import run_state
from tests.test_cli import mipriv

RUN = ["train.epochs=2000", "train.log_every=100", "checkpoint_every=300", "seeds=1", "eval.episodes=1024",
       "eval.log_episodes=2", "progress=false"]


# ``python -m mipriv`` whose Python raises KeyboardInterrupt on SIGINT whatever it inherited: a test runner
# started as a background job of a non-interactive shell has SIGINT ignored, every process it starts
# inherits that, and Python installs its handler only over the default action, so the interrupt test's
# Ctrl-C was lost (session 43's CI run). (Not preexec_fn: unsafe in a parent with threads, as JAX's.)
_MIPRIV_MAIN = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
                "runpy.run_module('mipriv', run_name='__main__', alter_sys=True)")


def _popen(*args, cwd=None):
    """``python -m mipriv ARGS`` in the background, interruptible by SIGINT (see _MIPRIV_MAIN)."""
    return subprocess.Popen([sys.executable, "-c", _MIPRIV_MAIN, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def _wait_until(proc, ready, what, timeout=300, poll=0.02):
    """Poll ``ready()`` until it returns a truthy value (returned), failing if proc exits first or
    ``timeout`` seconds pass (``what``: the awaited event, for the message)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        value = ready()
        if value:
            return value
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(poll)
    raise AssertionError(f"{what}: not within {timeout} s")


def _kill_after_checkpoint(proc, run_dirs, minimum=300, timeout=300):
    """SIGKILL proc as soon as every dir in run_dirs has a checkpoint at >= minimum."""
    def checkpointed():
        its = [checkpoint_iteration(d) if (d / CHECKPOINT_DIR / MARKER).exists() else None for d in run_dirs]
        return its if all(i is not None and i >= minimum for i in its) else None

    its = _wait_until(proc, checkpointed, "no checkpoint appeared", timeout)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return its


def _logged_iteration(run_dir, minimum):
    """The iteration in run_dir's status.json once it is >= minimum, else None (also while the file
    is missing or half-written)."""
    try:
        it = json.loads((run_dir / "status.json").read_text()).get("iteration", 0)
    except (OSError, json.JSONDecodeError):
        return None
    return it if it >= minimum else None


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    proc = mipriv("run", "vpn", *RUN, f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    return run_dir


@pytest.mark.xdist_group("uninterrupted_vpn_run")  # one worker computes the module fixture
def test_sigkilled_run_resumes_to_identical_results(uninterrupted, tmp_path):
    run_dir = tmp_path / "killed"
    proc = _popen("run", "vpn", *RUN, f"hydra.run.dir={run_dir}")
    (it,) = _kill_after_checkpoint(proc, [run_dir])
    assert it < 2000
    # recognisably unfinished, and its logs are readable as they are
    assert json.loads((run_dir / "status.json").read_text())["state"] == "running"
    assert run_state(run_dir) == "interrupted"
    assert not (run_dir / "results.json").exists()
    logged = read_mcap(run_dir / "trajectories.mcap")["/train/metrics"]
    assert len(logged) >= 2 * it  # two arms, at least everything up to the checkpoint
    assert read_rrd(run_dir / "recording.rrd")["/train/return/lambda_1/seed0"] >= it
    # plot skips it
    assert main(["plot", "vpn", "--runs", str(run_dir)]) == 2

    resumed = mipriv("run", "--resume", str(run_dir))
    assert resumed.returncode == 0, resumed.stderr
    assert f"from the checkpoint at iteration {it}" in resumed.stderr
    assert (run_dir / "results.json").read_text() == (uninterrupted / "results.json").read_text()
    assert (run_dir / "metrics.csv").read_text() == (uninterrupted / "metrics.csv").read_text()
    assert read_mcap(run_dir / "trajectories.mcap") == read_mcap(uninterrupted / "trajectories.mcap")
    assert read_rrd(run_dir / "recording.rrd") == read_rrd(uninterrupted / "recording.rrd")
    assert run_state(run_dir) == "completed"
    # resuming a completed run is a no-op
    again = mipriv("run", "--resume", str(run_dir))
    assert again.returncode == 0 and "already completed" in again.stderr


@pytest.mark.xdist_group("uninterrupted_vpn_run")  # one worker computes the module fixture
def test_interrupted_run_checkpoints_its_last_logged_chunk_and_resumes_to_identical_results(uninterrupted, tmp_path):
    """SIGINT (SIGTERM is handled alike) before any regular checkpoint is due: the run checkpoints the
    last chunk whose metrics it logged, so it loses only the chunk in progress, and resumes to the
    uninterrupted result."""
    run_dir = tmp_path / "interrupted"
    args = [a if not a.startswith("checkpoint_every=") else "checkpoint_every=5000" for a in RUN]  # none due
    proc = _popen("run", "vpn", *args, f"hydra.run.dir={run_dir}")
    try:
        seen = _wait_until(proc, lambda: _logged_iteration(run_dir, 100), "no logged chunk", poll=0.01)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    it = checkpoint_iteration(run_dir)
    assert it is not None and seen <= it < 2000, (it, seen, err)
    assert f"interrupted: checkpointed at iteration {it}" in err
    assert run_state(run_dir) == "interrupted"
    assert json.loads((run_dir / "status.json").read_text())["iteration"] == it  # what the checkpoint holds
    resumed = mipriv("run", "--resume", str(run_dir))
    assert resumed.returncode == 0, resumed.stderr
    assert f"from the checkpoint at iteration {it}" in resumed.stderr
    assert (run_dir / "results.json").read_text() == (uninterrupted / "results.json").read_text()
    assert (run_dir / "metrics.csv").read_text() == (uninterrupted / "metrics.csv").read_text()


def test_killed_sweep_resumes_and_then_skips_finished_members(tmp_path):
    args = ["sweep", "vpn", "--eps", "0,1.4", "--seeds", "1", "train.epochs=1200", "checkpoint_every=200",
            "eval.episodes=512", "progress=false"]
    ref = tmp_path / "ref"
    assert mipriv(*args, f"hydra.sweep.dir={ref}").returncode == 0
    root = tmp_path / "sweep"
    proc = _popen(*args, f"hydra.sweep.dir={root}")
    members = [root / "eps=0_seed=0", root / "eps=1.4_seed=0"]
    _kill_after_checkpoint(proc, members, minimum=200)
    assert all(run_state(m) == "interrupted" for m in members)
    resumed = mipriv(*args, f"hydra.sweep.dir={root}")
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming 2 member(s)" in resumed.stderr
    # same members in the program as the uninterrupted sweep: bit-identical results
    # (a member's floats may differ in the last bits when vmapped beside other members)
    def results(path):
        res = json.loads(path.read_text())
        res["sweep"].pop("root")
        return res

    for m in members:
        assert results(m / "results.json") == results(ref / m.name / "results.json")
    assert (root / "summary.csv").read_text() == (ref / "summary.csv").read_text()
    before = {m: (m / "results.json").stat().st_mtime_ns for m in members}
    again = mipriv(*args, "train.time_limit_s=999", f"hydra.sweep.dir={root}")  # run control: the same sweep
    assert again.returncode == 0 and "resuming 0 member(s), 2 already completed" in again.stderr
    assert all((m / "results.json").stat().st_mtime_ns == before[m] for m in members)
    assert (root / "summary.csv").read_text() == (ref / "summary.csv").read_text()
    # a different grid into the same directory is refused
    other = mipriv("sweep", "vpn", "--eps", "0.5", "--seeds", "1", f"hydra.sweep.dir={root}")
    assert other.returncode == 2 and "holds a different sweep" in other.stderr
    other = mipriv(*args, "train.lr=0.5", f"hydra.sweep.dir={root}")  # so is a different training override
    assert other.returncode == 2 and "holds a different sweep" in other.stderr


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "nan"
    proc = mipriv("run", "vpn", "train.epochs=1000", "train.log_every=50", "checkpoint_every=100", "seeds=1",
                  "debug.nan_at_iteration=250", "progress=false", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 2  # the run-directory line and the one error line
    err = proc.stderr.splitlines()[-1]
    assert err.startswith("mipriv: error: run failed: non-finite loss_policy at iteration 250")
    assert "Traceback" not in proc.stderr
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "failed" and "iteration 250" in status["message"]
    assert not (run_dir / "results.json").exists()
    assert checkpoint_iteration(run_dir) == 200
    with np.load(next((run_dir / CHECKPOINT_DIR).glob("state-*.npz")), allow_pickle=False) as data:
        assert all(np.all(np.isfinite(data[k])) for k in data.files if data[k].dtype.kind == "f")
    # everything logged before the failure is there
    rows = read_metric_rows(run_dir / "metrics.csv")
    assert max(r["iteration"] for r in rows) >= 249


def test_concurrent_runs_share_nothing(tmp_path):
    small = ["train.epochs=200", "seeds=1", "eval.episodes=256", "progress=false"]
    procs = [_popen("run", "vpn", *small, f"seed={i}", cwd=tmp_path) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    runs = sorted((tmp_path / "outputs" / "vpn").iterdir())
    assert len(runs) == 2
    seeds = set()
    for run in runs:
        assert run_state(run) == "completed"
        res = json.loads((run / "results.json").read_text())
        seeds.add(res["arms"]["lambda=0"]["seeds"][0])
        assert len(read_metric_rows(run / "metrics.csv")) == 2 * 200
    assert seeds == {0, 1}


def _corrupt_checkpoint(tmp_path) -> Path:
    run_dir = tmp_path / "corrupt"
    proc = mipriv("run", "vpn", "train.epochs=200", "checkpoint_every=100", "seeds=1", "progress=false",
                  f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0
    status = json.loads((run_dir / "status.json").read_text())
    status["state"] = "failed"
    (run_dir / "status.json").write_text(json.dumps(status))
    npz = next((run_dir / CHECKPOINT_DIR).glob("state-*.npz"))
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(data)
    return run_dir


def test_bad_inputs(tmp_path, capsys):
    """At least 15 bad inputs, each one line on stderr, non-zero, no traceback."""
    corrupt = _corrupt_checkpoint(tmp_path)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["run"], "needs an experiment name"),
        (["run", "nope"], "unknown experiment"),
        (["run", "vpn", "parallel=both"], "parallel must be"),
        (["run", "vpn", "train.epoch=5"], "Key 'epoch' not in 'TrainConfig'"),
        (["run", "vpn", "train.batch_size=many"], "could not be converted"),
        (["run", "vpn", "train.epochs=-3"], "train.epochs must be > 0"),
        (["run", "vpn", "checkpoint_every=0"], "checkpoint_every must be > 0"),
        (["run", "vpn", "arms.constrained.eps=[-1]"], "must be >= 0"),
        (["run", "vpn", "arms.unconstrained.lam=[1,1]"], "has 2 entries"),
        (["run", "vpn", "env.n_mirrors=1"], "n_mirrors must be >= 2"),
        (["run", "vpn", "estimator.leave_one_out=true", "estimator.pseudocount=0"], "needs estimator.pseudocount"),
        (["run", "vpn", "'seed=[1'"], "invalid override"),
        (["sweep", "ant", "train.init_from=/tmp/keep/ant-blind/eps=inf_seed=0"],
         "a value with '=' in it must be quoted: train.init_from='/tmp/keep/ant-blind/eps=inf_seed=0'"),
        (["run", "vpn", f"hydra.run.dir={a_file}"], "exists and is not a directory"),
        (["run", "vpn", f"hydra.run.dir={a_file}/sub"], "cannot write to run directory"),
        (["run", "--resume", str(tmp_path / "missing")], "not a run directory"),
        (["run", "--resume", str(corrupt)], "corrupted"),
        (["run", "--resume", str(corrupt), "seed=2"], "takes no overrides"),
        (["run", "dpql-compare", "--resume", str(corrupt)], "is a 'vpn' run"),
        (["run", "vpn", "--epochs", "300"], "--epochs goes with --resume"),
        (["run", "--resume", str(corrupt), "--epochs", "0"], "--epochs must be > 0"),
        (["run", "--resume", str(corrupt), "--epochs", "150"], "must be more than the 200 iterations"),
        (["sweep", "vpn", "--eps", "x"], "comma-separated"),
        (["sweep", "vpn", "--seeds", "-2"], "--seeds must be > 0"),
        (["plot", "vpn", "--runs", str(tmp_path / "none")], "does not exist"),
        (["plot", "vpn", "--runs", str(tmp_path)], "no completed vpn run"),
    ]
    for argv, fragment in cases:
        code = main(argv)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.startswith("mipriv: error")]
        assert code != 0, argv
        assert len(lines) == 1 and fragment in lines[0], (argv, err)
        assert "Traceback" not in err, argv


def test_time_limited_run_resumes_and_extends_to_the_uninterrupted_result(tmp_path, capsys):
    """train.time_limit_s: each invocation stops after its first chunk past the limit, writes
    results marked partial, and --resume continues it; --resume --epochs then trains the completed
    run on (200 -> 300 iterations) to exactly the uninterrupted 300-iteration run."""
    args = ["train.log_every=100", "checkpoint_every=1000", "seeds=1", "eval.episodes=512",
            "eval.log_episodes=2", "progress=false", "train.entropy_schedule=inv_log"]  # linear spans train.epochs
    ref = tmp_path / "ref"
    assert mipriv("run", "vpn", "train.epochs=300", *args, f"hydra.run.dir={ref}").returncode == 0
    run_dir = tmp_path / "limited"
    first = mipriv("run", "vpn", "train.epochs=200", *args, "train.time_limit_s=1e-9", f"hydra.run.dir={run_dir}")
    assert first.returncode == 0, first.stderr
    assert "PARTIAL: trained 100 of 200 iterations" in first.stdout
    results = json.loads((run_dir / "results.json").read_text())
    assert results["training"] == {"iterations": 100, "epochs": 200, "stopped_by": "train.time_limit_s"}
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "completed" and status["time_limited"] and status["iteration"] == 100
    assert checkpoint_iteration(run_dir) == 100
    resumed = mipriv("run", "--resume", str(run_dir))
    assert resumed.returncode == 0, resumed.stderr
    assert "from the checkpoint at iteration 100" in resumed.stderr
    at_200 = json.loads((run_dir / "results.json").read_text())
    assert at_200["training"] == {"iterations": 200, "epochs": 200, "stopped_by": None}
    assert "time_limited" not in json.loads((run_dir / "status.json").read_text())
    assert "already completed" in mipriv("run", "--resume", str(run_dir)).stderr
    assert main(["run", "--resume", str(run_dir), "--epochs", "200"]) == 2  # nothing more to train
    assert "must be more than the 200 iterations" in capsys.readouterr().err

    extended = mipriv("run", "--resume", str(run_dir), "--epochs", "300")
    assert extended.returncode == 0, extended.stderr
    assert "train.epochs 200 -> 300" in extended.stderr and "from the checkpoint at iteration 200" in extended.stderr
    assert "mipriv: warning" not in extended.stderr  # (with the linear entropy schedule it warns)
    assert json.loads((run_dir / "results.it200.json").read_text()) == at_200  # the earlier result, kept
    assert (run_dir / "results.json").read_text() == (ref / "results.json").read_text()
    assert (run_dir / "metrics.csv").read_text() == (ref / "metrics.csv").read_text()
    assert "train.epochs=300" in (run_dir / "overrides.yaml").read_text()
    assert "already completed" in mipriv("run", "--resume", str(run_dir)).stderr  # its config says 300 now
    # a run written before a setting existed resumes with this version's default for it, and says so
    saved = OmegaConf.load(run_dir / "config.yaml")
    del saved.train["time_limit_s"], saved["checkpoint_every"]
    OmegaConf.save(saved, run_dir / "config.yaml")
    assert main(["run", "--resume", str(run_dir)]) == 0
    err = capsys.readouterr().err
    assert "mipriv: warning: " in err and "predates 2 setting(s)" in err, err
    assert "checkpoint_every=" in err and "train.time_limit_s=0.0" in err and "already completed" in err


def test_structure_mismatch_names_the_differing_leaves(tmp_path):
    """A checkpoint of another state layout is refused in one line that says which leaves differ."""
    from mipriv.checkpoint import load_checkpoint, save_checkpoint
    from mipriv.errors import UserError

    save_checkpoint(tmp_path, {"params": np.zeros(2), "pid": np.zeros(3), **{f"x{i}": np.ones(1) for i in range(5)}}, 7)
    template = {"params": np.zeros(2), "lam": np.zeros(1), **{f"x{i}": np.ones(1) for i in range(5)}}
    with pytest.raises(UserError) as err:
        load_checkpoint(tmp_path, template)
    msg = str(err.value)
    assert "\n" not in msg
    assert "only in the checkpoint: ['pid']; only in this run: ['lam']" in msg
    many = {f"y{i}": np.ones(1) for i in range(5)}
    with pytest.raises(UserError, match=r"only in this run: \['y0'\], \['y1'\], \['y2'\] \(\+2 more\)"):
        load_checkpoint(tmp_path, {"params": np.zeros(2), "pid": np.zeros(3), **{f"x{i}": np.ones(1) for i in range(5)}, **many})
    restored, it, _ = load_checkpoint(tmp_path, {"params": np.ones(2), "pid": np.ones(3), **{f"x{i}": np.ones(1) for i in range(5)}})
    assert it == 7 and np.all(restored["pid"] == 0)


def test_one_checkpoint_leaf_loads_by_path_and_is_checksum_verified(tmp_path):
    """load_checkpoint_leaf: the array stored under a leaf path, None for a path not stored, and a
    one-line UserError for a checkpoint whose file no longer matches its marker's checksum."""
    import numpy as np

    from mipriv.checkpoint import load_checkpoint_leaf, save_checkpoint
    from mipriv.errors import UserError

    state = {"a": np.arange(3.0), "b": {"c": np.ones((2, 2), np.int32)}}
    path = save_checkpoint(tmp_path, state, 7)
    np.testing.assert_array_equal(load_checkpoint_leaf(tmp_path, "['b']['c']"), state["b"]["c"])
    assert load_checkpoint_leaf(tmp_path, "['missing']") is None
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(UserError, match="checksum mismatch"):
        load_checkpoint_leaf(tmp_path, "['a']")
    with pytest.raises(UserError, match="no readable checkpoint"):
        load_checkpoint_leaf(tmp_path / "nowhere", "['a']")


def test_metric_rows_read_from_the_gzip_a_kept_run_record_holds_and_a_torn_line_ends_them(tmp_path):
    """read_metric_rows: metrics.csv's rows (empty cells dropped, a torn last line ends them); where
    only metrics.csv.gz is there (benchmarks/ keeps records so), the same rows from it; csv first."""
    import gzip

    text = "arm,seed,iteration,return,lam\na,0,0,1.5,\na,0,1,2.5,0.1\na,0,2,oops"
    gz = tmp_path / "metrics.csv.gz"
    with gzip.open(gz, "wt") as f:
        f.write(text)
    expected = [{"arm": "a", "seed": 0, "iteration": 0, "return": 1.5},
                {"arm": "a", "seed": 0, "iteration": 1, "return": 2.5, "lam": 0.1}]
    assert read_metric_rows(tmp_path / "metrics.csv") == expected
    (tmp_path / "metrics.csv").write_text("arm,seed,iteration,return\nb,1,0,3.0\n")
    assert read_metric_rows(tmp_path / "metrics.csv") == [{"arm": "b", "seed": 1, "iteration": 0, "return": 3.0}]
    assert read_metric_rows(tmp_path / "none.csv") == []
    whole = gz.read_bytes()
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "metrics.csv.gz").write_bytes(whole[: len(whole) - 12])  # its end (CRC, size) cut off
    assert read_metric_rows(tmp_path / "cut" / "metrics.csv")[:1] == expected[:1]
