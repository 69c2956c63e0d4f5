"""End to end: `mipriv run/sweep/plot/list` as a user runs them, the files they write, bad input."""

from __future__ import annotations

import io
import json
import os
import site
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mipriv.cli import main
from mipriv.loggers import read_mcap, read_rrd

SMOKE = [
    "train.epochs=300",
    "train.log_every=100",
    "seeds=2",
    "eval.episodes=2048",
    "eval.log_episodes=4",
    "progress=false",
]


def mipriv(*args, cwd=None, env_extra=None, timeout=600, subprocess_run=False):
    """``mipriv ARGS`` as a user runs it: exit status, stdout and stderr as a CompletedProcess.

    In this process (``mipriv.cli.main``, what ``python -m mipriv`` runs) unless the call needs a
    process of its own: ``env_extra`` (XLA flags or a device count, which JAX reads once per process),
    a ``launcher`` override (importing submitit runs ``logging.config.dictConfig``, which closes every
    logging handler of the process, pytest's among them), or ``subprocess_run=True``. ``timeout``
    applies to both (in this process: the call's output and stacks on the real stderr, then the end of
    the worker: :func:`_arm_watchdog`). A subprocess's JAX start-up is ~3 s of CPU (~4-5 s under the
    suite's load), and the suite makes ~60 of these calls."""
    if env_extra or subprocess_run or any("launcher" in str(a) for a in args):
        env = dict(os.environ, **(env_extra or {}))
        return subprocess.run(
            [sys.executable, "-m", "mipriv", *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout
        )
    return _main_in_process([str(a) for a in args], cwd, timeout)


class _FdText(io.TextIOBase):
    """``sys.stdout`` / ``sys.stderr`` during an in-process call: each write goes straight to file
    descriptor ``fd``, wherever it points at the time. Never closed: code may keep the stream it found
    at import time (a ``logging.StreamHandler`` made during a call holds ``sys.stderr``), and after the
    call its writes go to wherever fd 2 points then (pytest's capture)."""

    encoding = "utf-8"

    def __init__(self, fd: int):
        super().__init__()
        self._fd = fd

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return False

    def fileno(self) -> int:
        return self._fd

    def write(self, text: str) -> int:
        data = text.encode("utf-8", errors="replace")
        while data:
            data = data[os.write(self._fd, data):]
        return len(text)


_FD_STREAMS = (_FdText(1), _FdText(2))


# Python's own warning filters in a fresh process of a release build (the `warnings` docs, "Default
# Warning Filter"); -W / PYTHONWARNINGS (sys.warnoptions) go on top, as the interpreter puts them.
_FRESH_PROCESS_FILTERS = (
    ("default", DeprecationWarning, "__main__"),
    ("ignore", DeprecationWarning, ""),
    ("ignore", PendingDeprecationWarning, ""),
    ("ignore", ImportWarning, ""),
    ("ignore", ResourceWarning, ""),
)


def _fresh_process_warnings() -> None:
    """Inside ``warnings.catch_warnings()``: the filters of a fresh ``python -m mipriv`` (not pytest's),
    with each warning written to ``sys.stderr`` as the interpreter writes it."""
    import warnings

    warnings.resetwarnings()
    for action, category, module in _FRESH_PROCESS_FILTERS:
        warnings.filterwarnings(action, category=category, module=module, append=True)
    warnings._processoptions(sys.warnoptions)  # what the interpreter does with -W / PYTHONWARNINGS
    warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: \
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def _arm_watchdog(timeout: float, argv: list[str], captured, real_stderr: int):
    """Past ``timeout`` s: write the call's output so far and every thread's stack to the worker's real
    stderr and end the worker (xdist reports it as crashed in that test), as a hung subprocess would
    have failed its test. A Python timer, so that the output can be written; ``faulthandler``'s C
    watchdog a minute later in case the timer never gets the GIL. Returns the timer (``cancel()``)."""
    import faulthandler
    import threading

    def fire():
        os.write(real_stderr, f"\n`mipriv {' '.join(argv)}` still running after {timeout:g} s in the test "
                              f"process (tests/test_cli.py's mipriv timeout); its output so far:\n".encode())
        for f in captured:
            size = os.fstat(f.fileno()).st_size
            os.write(real_stderr, os.pread(f.fileno(), min(size, 20_000), max(0, size - 20_000)))
        faulthandler.dump_traceback(file=real_stderr, all_threads=True)
        os._exit(1)

    timer = threading.Timer(timeout, fire)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(timeout + 60, exit=True, file=real_stderr)
    return timer


def _main_in_process(argv: list[str], cwd, timeout: float | None) -> subprocess.CompletedProcess:
    """``main(argv)`` with what a subprocess would isolate put back afterwards: the working directory
    and the SIGTERM handler (``main`` installs its own). Output is captured at file descriptors 1 and 2,
    with ``sys.stdout`` / ``sys.stderr`` writing to them unbuffered, so that what is written below
    Python (XLA, C++ logging) is in ``stdout`` / ``stderr`` too, in order, as from a subprocess; so are
    Python warnings (under a fresh process's filters, not pytest's) and WARNING log records (Python's
    last-resort handler in a process without logging set up). An exception escaping ``main``
    (``MIPRIV_DEBUG=1``) is a traceback on stderr and exit status 1, as from ``python -m mipriv``; a
    ``KeyboardInterrupt`` outside ``main`` is raised after the call's output has been written out. A call
    that runs past ``timeout`` ends the worker with its output and stacks on the real stderr
    (:func:`_arm_watchdog`)."""
    import ctypes
    import faulthandler
    import logging
    import signal
    import tempfile
    import traceback
    import warnings

    from tests import conftest

    sys.stdout.flush()
    sys.stderr.flush()
    saved_streams = (sys.stdout, sys.stderr)
    saved_term, saved_cwd = signal.getsignal(signal.SIGTERM), os.getcwd()
    log_handler = logging.StreamHandler(_FD_STREAMS[1])
    log_handler.setLevel(logging.WARNING)
    escaped, timer = None, None
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        saved_fds = (os.dup(1), os.dup(2))
        try:
            if timeout is not None:  # conftest's copy of the real stderr: fd 2 is pytest's capture here
                real_stderr = conftest.REAL_STDERR_FD if conftest.REAL_STDERR_FD is not None else saved_fds[1]
                timer = _arm_watchdog(timeout, argv, (out, err), real_stderr)
            os.dup2(out.fileno(), 1)
            os.dup2(err.fileno(), 2)
            sys.stdout, sys.stderr = _FD_STREAMS
            logging.getLogger().addHandler(log_handler)
            if cwd is not None:
                os.chdir(cwd)
            with warnings.catch_warnings():
                _fresh_process_warnings()
                try:
                    code = main(argv)
                except SystemExit as e:  # as the interpreter exits with it
                    if e.code is None or isinstance(e.code, int):
                        code = e.code or 0
                    else:  # a message: printed, status 1
                        print(e.code, file=sys.stderr)
                        code = 1
                except Exception:  # as the interpreter reports an uncaught exception
                    traceback.print_exc()
                    code = 1
        except BaseException as e:
            escaped = e
        finally:
            if timer is not None:
                timer.cancel()
                faulthandler.cancel_dump_traceback_later()
            try:
                ctypes.CDLL(None).fflush(None)  # C stdio buffers, into the capture files
            except (OSError, AttributeError):
                pass
            logging.getLogger().removeHandler(log_handler)
            sys.stdout, sys.stderr = saved_streams
            for fd, saved in zip((1, 2), saved_fds):
                os.dup2(saved, fd)
                os.close(saved)
            os.chdir(saved_cwd)
            if saved_term is not None:  # None: a handler not set from Python, which cannot be put back
                signal.signal(signal.SIGTERM, saved_term)
        out.seek(0)
        err.seek(0)
        stdout, stderr = (f.read().decode("utf-8", errors="replace") for f in (out, err))
    if escaped is not None:
        sys.stdout.write(stdout)
        sys.stderr.write(stderr)
        raise escaped
    return subprocess.CompletedProcess(["mipriv", *argv], code & 0xFF, stdout, stderr)


def test_in_process_calls_report_as_python_m_mipriv_would(monkeypatch, tmp_path):
    """The helper itself (what the CLI tests' exit codes and stderr rest on): an exception escaping
    ``main`` is a traceback and status 1; Python's default filters, not pytest's, decide which warnings
    show (a DeprecationWarning outside ``__main__`` does not); C-level output written below Python is
    captured; status is masked to 8 bits; the working directory comes back."""
    import ctypes
    import warnings

    def failing(argv):
        warnings.warn("deprecated here", DeprecationWarning)
        warnings.warn("shown to the user", UserWarning)
        print("to stdout")
        ctypes.CDLL(None).printf(b"from C")  # in C stdio's buffer (unless PYTHONUNBUFFERED)
        raise ValueError("boom")

    here = os.getcwd()
    monkeypatch.setattr(sys.modules[__name__], "main", failing)
    proc = mipriv("anything", cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stdout == "to stdout\nfrom C"
    assert "Traceback (most recent call last)" in proc.stderr and proc.stderr.rstrip().endswith("ValueError: boom")
    assert "UserWarning: shown to the user" in proc.stderr and "deprecated here" not in proc.stderr
    assert os.getcwd() == here
    monkeypatch.setattr(sys.modules[__name__], "main", lambda argv: 256 + 3)
    assert mipriv("anything").returncode == 3


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("runs") / "vpn-smoke"
    proc = mipriv("run", "vpn", *SMOKE, f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    return run_dir, proc


def test_run_writes_the_contracted_outputs(smoke_run):
    run_dir, proc = smoke_run
    for name in ("config.yaml", "overrides.yaml", "status.json", "results.json", "metrics.csv",
                 "trajectories.mcap", "recording.rrd", "params.npz", "evaluation.npz"):
        assert (run_dir / name).is_file(), name
    results = json.loads((run_dir / "results.json").read_text())
    assert results["experiment"] == "vpn"
    assert set(results["arms"]) == {"lambda=0", "lambda=1"}
    for arm in results["arms"].values():
        for key in ("reward_mean", "reward_std", "mi_mean", "mi_per_t"):
            assert key in arm
        assert len(arm["mi_per_t"]) == 10 and arm["source"] == "exact"
        assert len(arm["per_seed"]) == 2 and arm["seeds"] == [0, 1]
        assert 0.0 <= arm["mi_mean"] <= np.log(4) + 1e-4
        assert 0.0 <= arm["reward_mean"] <= 10.0 + 1e-4
        # exact and sampled figures agree (2048 evaluation episodes)
        assert abs(arm["reward_mean"] - arm["sampled"]["reward_mean"]) < 0.25
    assert results["paper"]["lambda=1"]["mi_mean"] == 0.0047
    assert json.loads((run_dir / "status.json").read_text())["state"] == "completed"
    # the closing table is printed, paper numbers beside ours
    assert "lambda=1" in proc.stdout and "0.0047" in proc.stdout


def test_metrics_csv_is_tidy(smoke_run):
    run_dir, _ = smoke_run
    df = pd.read_csv(run_dir / "metrics.csv")
    assert len(df) == 2 * 2 * 300  # arms x seeds x iterations
    assert {"arm", "seed", "iteration", "return", "mi_batch", "lam", "entropy", "exact_mi"} <= set(df.columns)
    exact_rows = df.dropna(subset=["exact_mi"])
    assert len(exact_rows) == 2 * 2 * 3  # one per chunk per member
    assert sorted(df[df.arm == "lambda=1"].lam.unique()) == [1.0]


def test_mcap_and_rrd_read_back(smoke_run):
    run_dir, _ = smoke_run
    msgs = read_mcap(run_dir / "trajectories.mcap")
    assert len(msgs["/train/metrics"]) == 2 * 2 * 300
    steps = msgs["/eval/step"]
    assert len(steps) == 2 * 2 * 4 * 10  # members x logged episodes x T
    assert {"t", "u", "x", "a", "r", "arm", "seed", "episode"} <= set(steps[0])
    # the indexed reader (as Foxglove uses it) sees the same messages
    from mcap.reader import make_reader

    with open(run_dir / "trajectories.mcap", "rb") as f:
        reader = make_reader(f)
        schemas = {s.encoding for s in reader.get_summary().schemas.values()}
        assert schemas == {"jsonschema"}
        assert sum(1 for _ in reader.iter_messages()) == len(msgs["/train/metrics"]) + len(steps)
    rows = read_rrd(run_dir / "recording.rrd")
    assert rows["/train/return/lambda_1/seed0"] == 300
    assert rows["/train/exact_mi/lambda_0/seed1"] == 3
    assert rows["/eval/lambda_0/seed0/a"] == 4 * 10


def test_same_seed_same_results(smoke_run, tmp_path):
    run_dir, _ = smoke_run
    again = tmp_path / "again"
    # in a process of its own: the same results from another process (hash seed, caches) too
    proc = mipriv("run", "vpn", *SMOKE, f"hydra.run.dir={again}", subprocess_run=True)
    assert proc.returncode == 0, proc.stderr
    assert (again / "results.json").read_text() == (run_dir / "results.json").read_text()


def test_plot_writes_png_and_pdf(smoke_run, tmp_path):
    run_dir, _ = smoke_run
    proc = mipriv("plot", "vpn", "--runs", str(run_dir))
    assert proc.returncode == 0, proc.stderr
    for ext in ("png", "pdf"):
        path = run_dir / "figures" / f"vpn_trajectories.{ext}"
        assert path.is_file() and path.stat().st_size > 5000


def test_sweep_is_one_program_with_a_directory_per_member(tmp_path, monkeypatch, capsys):
    import mipriv.sweep as sweep

    calls = []
    original = sweep.train_members

    def counting(algo, cfg, specs, name):
        calls.append(len(specs))
        return original(algo, cfg, specs, name)

    monkeypatch.setattr(sweep, "train_members", counting)
    root = tmp_path / "sweep"
    code = main(["sweep", "vpn", "--eps", "0,1.4", "--seeds", "2", "train.epochs=200", "eval.episodes=512",
                 "progress=false", f"hydra.sweep.dir={root}"])
    assert code == 0
    assert calls == [4]  # the whole grid in one call, i.e. one jit-compiled vmapped program
    members = sorted(p.name for p in root.iterdir() if p.is_dir())
    assert members == ["eps=0_seed=0", "eps=0_seed=1", "eps=1.4_seed=0", "eps=1.4_seed=1"]
    for m in members:
        res = json.loads((root / m / "results.json").read_text())
        (label,) = res["arms"]
        assert res["arms"][label]["eps"] == [float(m.split("_")[0][4:])] * 10
    summary = pd.read_csv(root / "summary.csv")
    assert len(summary) == 4 and {"eps", "seed", "reward", "mi_mean"} <= set(summary.columns)
    assert "| eps |" in capsys.readouterr().out
    assert main(["plot", "vpn", "--runs", str(root)]) == 0  # a sweep's figures go to SWEEP/figures
    assert (root / "figures" / "vpn_trajectories.png").is_file()
    assert not any((root / m / "figures").exists() for m in members)


def test_list_names_every_experiment(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("vpn", "dpql-compare", "mirl-compare", "particle", "customer", "snap", "pusher", "ant"):
        assert name in out


BAD_INPUTS = [
    (["run", "nope"], "unknown experiment"),
    (["run", "vpn", "train.epoch=5"], "Key 'epoch' not in 'TrainConfig'"),
    (["run", "vpn", "train.epochs=abc"], "could not be converted"),
    (["run", "vpn", "arms.constrained.eps=[-0.1]"], "must be >= 0"),
    (["run", "vpn", "arms.constrained.lam=[1,2,3]"], "has 3 entries"),
    (["run", "vpn", "seeds=-1"], "seeds must be > 0"),
    (["run", "vpn", "only=[bogus]"], "unknown arm"),
    (["sweep", "vpn", "--eps", "a,b"], "comma-separated"),
    (["sweep", "vpn", "--eps=-0.5"], "must be >= 0"),
    (["sweep", "vpn", "--seeds", "0"], "--seeds must be > 0"),
    (["run", "vpn", "--frobnicate"], "unrecognized arguments"),
    (["frobnicate"], "invalid choice"),
    (["plot", "vpn", "--runs", "/nonexistent/dir"], "does not exist"),
    (["audit", "/nonexistent/run"], "not a completed run"),
    (["audit", "/nonexistent/run", "--threat", "u_t"], "--threat must be one of"),
    (["audit", "/nonexistent/run", "--n", "5"], "--n must be >= 100"),
]


@pytest.mark.parametrize("argv,fragment", BAD_INPUTS)
def test_bad_input_is_one_line_and_nonzero(argv, fragment, capsys):
    code = main(argv)
    err = capsys.readouterr().err
    assert code != 0
    assert fragment in err
    assert err.count("\n") == 1 and err.startswith("mipriv: error: ")
    assert "Traceback" not in err


def test_existing_run_dir_is_not_overwritten(tmp_path):
    run_dir = tmp_path / "taken"
    run_dir.mkdir()
    (run_dir / "results.json").write_text("precious")
    proc = mipriv("run", "vpn", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "already exists and is not empty" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (run_dir / "results.json").read_text() == "precious"
    assert sorted(p.name for p in run_dir.iterdir()) == ["results.json"]


def test_configs_ship_in_the_wheel(tmp_path):
    """Build the wheel, install it alone in a fresh venv, and compose configs from pkg://mipriv.conf."""
    repo = Path(__file__).resolve().parents[1]
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheel_dir), str(repo)], check=True, capture_output=True, timeout=300)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    # the dependencies: this interpreter's site directories (as --system-site-packages would, but also
    # when the suite itself runs in a virtualenv, whose packages --system-site-packages would not see)
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True, timeout=60).stdout.strip()
    dirs = [*site.getsitepackages(), site.getusersitepackages()]
    Path(purelib, "_mipriv_test_deps.pth").write_text(f"import site; list(map(site.addsitedir, {dirs!r}))\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", *map(str, wheel_dir.glob("*.whl"))],
                   check=True, capture_output=True, timeout=300)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    code = ("import mipriv, sys; from mipriv.cli import compose_config; cfg, _, _ = compose_config('vpn', []); "
            "print(mipriv.__file__); print(cfg.env.n_mirrors); "
            "from mipriv.data.acs import load_summary; print(load_summary().total)")
    proc = subprocess.run([str(py), "-c", code], capture_output=True, text=True, cwd=outside, timeout=120)
    assert proc.returncode == 0, proc.stderr
    where, n, records = proc.stdout.split()
    assert str(venv) in where and n == "4" and records == "5304"  # the SNAP summary ships as package data
    bad = subprocess.run([str(py), "-m", "mipriv", "run", "vpn", "train.epoch=1"], capture_output=True, text=True,
                         cwd=outside, timeout=120)
    assert bad.returncode == 2 and "Key 'epoch' not in 'TrainConfig'" in bad.stderr


def test_report_and_every_figure_from_smoke_runs(smoke_run, tmp_path):
    run_dir, _ = smoke_run
    runs = run_dir.parent
    proc = mipriv("plot", "--runs", str(runs))
    assert proc.returncode == 0, proc.stderr
    index = (runs / "figures" / "index.md").read_text()
    assert "![vpn_trajectories](vpn_trajectories.png)" in index
    assert "**missing**: no completed snap run" in index and "mipriv run snap" in index
    assert (runs / "figures" / "vpn_trajectories.pdf").is_file()
    proc = mipriv("report", "--runs", str(runs))
    assert proc.returncode == 0, proc.stderr
    report = (runs / "report.md").read_text()
    assert report == proc.stdout
    rows = [ln for ln in report.splitlines() if ln.startswith("| vpn |")]
    assert len(rows) == 4 and all(("reproduced" in r) or ("differs" in r) for r in rows)
    # a 300-iteration smoke run has not converged: the report must not claim the unconstrained optimum
    free_reward = next(r for r in rows if "lambda=0: reward" in r)
    results = json.loads((run_dir / "results.json").read_text())
    expected = "reproduced" if abs(results["arms"]["lambda=0"]["reward_mean"] - 10) <= 0.05 else "differs"
    assert f"| {expected} |" in free_reward
    assert "| dpql-compare |" in report and "not run (`mipriv run dpql-compare`)" in report
    assert "| snap |" in report and "not run (`mipriv run snap`)" in report


def test_evaluate_rewrites_a_sweeps_results_keeping_what_it_replaced(tmp_path):
    """`mipriv evaluate` re-runs the evaluation of saved policies with the training's evaluation
    keys: with unchanged code the arms come out identical, the old numbers are kept beside them."""
    root = tmp_path / "sweep"
    assert mipriv("sweep", "vpn", "--eps", "0,1.4", "--seeds", "1", "train.epochs=200", "eval.episodes=256",
                  "progress=false", "snapshot_policies=false", f"hydra.sweep.dir={root}").returncode == 0
    member = root / "eps=1.4_seed=0"
    assert not (member / "snapshots").exists()  # snapshot_policies=false keeps none
    before = json.loads((member / "results.json").read_text())
    summary = (root / "summary.csv").read_text()
    done = mipriv("evaluate", str(root))
    assert done.returncode == 0, done.stderr
    after = json.loads((member / "results.json").read_text())
    previous = after.pop("reevaluation")["previous"]["eps=1.4"]
    assert after == before
    assert previous["mi_mean"] == before["arms"]["eps=1.4"]["mi_mean"]
    assert (root / "summary.csv").read_text() == summary
    bad = mipriv("evaluate", str(tmp_path / "nothing"))
    assert bad.returncode == 2 and "neither a completed run" in bad.stderr


def test_a_snapshots_run_dir_carries_its_training_predictor_and_lambda(tmp_path):
    """`mipriv evaluate --at` lays the snapshot out as a run (evaluate._snapshot_run_dir): its params.npz
    keeps the policy, critic and training predictor groups (MI-PPO's reading needs the predictor of
    that checkpoint), drops the multipliers into results.json, and cuts metrics.csv at the snapshot."""
    from mipriv.evaluate import _snapshot_run_dir
    from mipriv.runner import snapshot_path

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("arm,seed,iteration\nc,0,0\nc,0,1\nc,0,2\nc,0,3\n")
    (run / "status.json").write_text(json.dumps({"state": "completed", "iteration": 4}))
    (run / "results.json").write_text(json.dumps({"experiment": "pusher", "training": {"iterations": 4},
                                                  "arms": {"c": {"per_seed": [{"seed": 0, "lam_final": 9.0}]}}}))
    arrays = {"c::0::policy/w": np.ones(2), "c::0::critic/w": np.zeros(1), "c::0::predictor/params/w": np.full(3, 2.0),
              "c::0::lam": np.asarray(0.5)}
    path = snapshot_path(run, 2)
    path.parent.mkdir()
    np.savez(path, **arrays)
    block = _snapshot_run_dir(run, 2, tmp_path / "out")
    with np.load(tmp_path / "out" / "params.npz") as p:
        assert sorted(p.files) == ["c::0::critic/w", "c::0::policy/w", "c::0::predictor/params/w"]
        np.testing.assert_array_equal(p["c::0::predictor/params/w"], arrays["c::0::predictor/params/w"])
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["arms"]["c"]["per_seed"][0]["lam_final"] == 0.5 and block["iteration"] == 2
    assert (tmp_path / "out" / "metrics.csv").read_text().count("\n") == 3  # header + iterations 0, 1


@pytest.mark.slow  # out of the default suite for its time (session 42)
def test_evaluate_at_a_snapshot_evaluates_that_checkpoints_policy_apart_from_the_run(tmp_path, capsys):
    """Every checkpoint keeps the members' parameters and lambda (RUN/snapshots/); `mipriv evaluate
    RUN --at N` evaluates that policy into RUN/snapshots/at-N with metrics up to N, leaves RUN alone,
    and plots / reports do not take it for a run. At the last checkpoint it reproduces the run."""
    from mipriv.plots import completed_runs
    from mipriv.runner import snapshot_iterations

    root = tmp_path / "sweep"
    assert mipriv("sweep", "vpn", "--eps", "0.05", "--seeds", "1", "train.epochs=200", "train.log_every=50",
                  "checkpoint_every=100", "eval.episodes=256", "progress=false",
                  f"hydra.sweep.dir={root}").returncode == 0
    run = root / "eps=0.05_seed=0"
    assert snapshot_iterations(run) == [100, 200]
    before = (run / "results.json").read_text()
    source = json.loads(before)

    last = mipriv("evaluate", str(run), "--at", "200", "--out", str(tmp_path / "at200"))
    assert last.returncode == 0, last.stderr
    same = json.loads((tmp_path / "at200" / "results.json").read_text())
    for key in ("reward_mean", "mi_mean", "mi_per_t", "lam_final"):
        assert same["arms"]["eps=0.05"][key] == source["arms"]["eps=0.05"][key], key
    with np.load(run / "params.npz") as a, np.load(tmp_path / "at200" / "params.npz") as b:
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)

    early = mipriv("evaluate", str(run), "--at", "100")
    assert early.returncode == 0, early.stderr
    # the progress line names the snapshot, not the hidden folder it is built in
    assert "snapshot at iteration 100" in early.stderr and "/.at-100." not in early.stderr, early.stderr
    out = run / "snapshots" / "at-100"
    results = json.loads((out / "results.json").read_text())
    assert results["snapshot"]["iteration"] == 100 and results["snapshot"]["final_iteration"] == 200
    assert results["snapshot"]["final_policy"]["eps=0.05"]["reward_mean"] == source["arms"]["eps=0.05"]["reward_mean"]
    assert results["training"]["iterations"] == 100
    metrics = pd.read_csv(out / "metrics.csv")
    assert len(metrics) == 100 and metrics["iteration"].max() == 99
    with np.load(run / "params.npz") as a, np.load(out / "params.npz") as b:
        assert not all(np.array_equal(a[k], b[k]) for k in a.files)  # an earlier policy
    assert "SNAPSHOT: the policy of iteration 100" in early.stdout and "(final " in early.stdout
    assert (run / "results.json").read_text() == before
    assert run in completed_runs(root) and not any("snapshots" in str(r) for r in completed_runs(root))

    # a list: all in one program, each with the numbers it gets alone; with --out DIR, at DIR/at-I
    both = mipriv("evaluate", str(run), "--at", "100,200", "--out", str(tmp_path / "both"))
    assert both.returncode == 0, both.stderr
    assert "evaluating 2 saved policies" in both.stderr and "at iterations 100, 200" in both.stderr, both.stderr
    assert both.stderr.count("wrote the snapshot's evaluation to") == 2
    for i, alone in [(100, out), (200, tmp_path / "at200")]:
        listed = json.loads((tmp_path / "both" / f"at-{i}" / "results.json").read_text())
        single = json.loads((alone / "results.json").read_text())
        assert listed["snapshot"]["iteration"] == i and list(listed["arms"]) == list(single["arms"])
        a, b = listed["arms"]["eps=0.05"], single["arms"]["eps=0.05"]
        for x, y in [(a, b), (a["sampled"], b["sampled"])]:  # the same episodes, up to the batch's float rounding
            for key in ("reward_mean", "mi_mean", "mi_per_t", "lam_final"):
                assert (key in x) == (key in y), key
                np.testing.assert_allclose(x.get(key, 0.0), y.get(key, 0.0), rtol=1e-4, atol=1e-6, err_msg=key)
        assert {"reward_mean", "mi_mean", "mi_per_t"} <= set(a) & set(a["sampled"])
    table = both.stdout.rsplit("\niteration ", 1)[1].splitlines()  # the table of the snapshots, last
    assert [ln.split(" | ")[0].strip() for ln in table[1:]] == ["100", "200", "mean of 2", "200 (final)"], both.stdout
    rewards = [json.loads((tmp_path / "both" / f"at-{i}" / "results.json").read_text())["arms"]["eps=0.05"]["reward_mean"]
               for i in (100, 200)]
    assert table[3].split(" | ")[2].strip() == f"{np.mean(rewards):.2f} ± {np.std(rewards, ddof=1):.2f}", table

    # bad input: exit 2 with one error line (in-process: the same main() the subprocesses run; the
    # messages come before anything is compiled)
    def refused(*args, message):
        _refused(capsys, *args, message=message)

    refused(run, "--at", "150", message="it has: 100, 200")
    refused(run, "--out", "x", message="--out goes with --at")
    refused(root, "--at", "100", message="name a member directory")
    refused(out, "--at", "100", message="itself a snapshot")
    # --out: never another run's directory, nor where a sweep or run would take it for its own
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "status.json").write_text("{}")
    for where, message in [(tmp_path / "busy", "is not empty and is not an earlier evaluation"),
                           (root / "x", "inside the sweep directory"), (run / "x", "inside the run")]:
        refused(run, "--at", "100", "--out", where, message=message)
    assert (tmp_path / "busy" / "status.json").read_text() == "{}" and not (root / "x").exists()
    # an unreadable snapshot: one line, nothing half-made left behind
    snap = run / "snapshots" / "params-000000200.npz"
    good = snap.read_bytes()
    snap.write_bytes(b"junk")
    refused(run, "--at", "200", message="cannot be read")
    assert sorted(p.name for p in (run / "snapshots").iterdir() if p.is_dir()) == ["at-100"]
    snap.write_bytes(good)
    # an arm the snapshot holds no policy of (a baseline) is left out, not shown with final numbers;
    # the same --out again replaces the earlier evaluation
    source["arms"]["baseline"] = dict(source["arms"]["eps=0.05"])
    (run / "results.json").write_text(json.dumps(source))
    for _ in range(2):
        again = mipriv("evaluate", str(run), "--at", "100", "--out", str(tmp_path / "at100"))
        assert again.returncode == 0, again.stderr
    redo = json.loads((tmp_path / "at100" / "results.json").read_text())
    assert list(redo["arms"]) == ["eps=0.05"] and redo["snapshot"]["left_out"] == ["baseline"]
    assert redo["snapshot"]["episodes"] == 256 and redo["arms"]["eps=0.05"] == results["arms"]["eps=0.05"]
    assert redo["snapshot"]["final_episodes"] == 256 and redo["snapshot"]["source"] == str(run.resolve())
    # named by another relative path (from elsewhere), the run's own snapshots/at-100 is still its own
    other = mipriv("evaluate", os.path.relpath(run, root), "--at", "100", cwd=root)
    assert other.returncode == 0, other.stderr
    assert not [p for p in (run / "snapshots").iterdir() if p.name.startswith(".")]  # no temp dir left


def _refused(capsys, *args, message):
    """``mipriv evaluate ARGS`` exits 2 with one error line holding ``message``."""
    capsys.readouterr()
    code, err = main(["evaluate", *map(str, args)]), capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("mipriv: error:")]
    assert code == 2 and len(lines) == 1 and message in lines[0] and "Traceback" not in err, err


def test_evaluate_at_a_list_refuses_bad_input_before_making_anything(tmp_path, capsys):
    """`mipriv evaluate RUN --at I,J`: bad syntax, an iteration the run has no snapshot of, an unreadable
    snapshot or a bad --out DIR is one error line, and leaves no directory behind."""
    from mipriv.runner import snapshot_path

    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "metrics.csv").write_text("arm,seed,iteration\nc,0,0\nc,0,1\nc,0,2\nc,0,3\n")
    (run / "status.json").write_text(json.dumps({"state": "completed", "iteration": 4}))
    (run / "results.json").write_text(json.dumps({"experiment": "pusher", "training": {"iterations": 4},
                                                  "arms": {"c": {"per_seed": [{"seed": 0, "lam_final": 9.0}]}}}))
    (run / "config.yaml").write_text("eval:\n  episodes: 8\n")
    np.savez(snapshot_path(run, 2), **{"c::0::policy/w": np.ones(2), "c::0::lam": np.asarray(0.5)})
    snapshot_path(run, 4).write_bytes(b"junk")
    for at, message in [("2,,4", "--at has an empty item in '2,,4'"), ("2,x", "comma-separated list"),
                        ("2,2", "names iteration 2 more than once"), ("-1,2", "--at must be >= 0")]:
        _refused(capsys, run, f"--at={at}", message=message)
    _refused(capsys, run, "--at", "2,3,5", message="no policy snapshot at iterations 3, 5; it has: 2, 4")
    _refused(capsys, run, "--at", "2,4", message="params-000000004.npz cannot be read")
    _refused(capsys, run, "--at", "2,4", "--out", tmp_path / "new" / "deep", message="cannot be read")  # (not left behind)
    (tmp_path / "file").write_text("")
    for where, message in [(run, "inside the run"), (tmp_path / "file", "is a file")]:
        _refused(capsys, run, "--at", "2,4", "--out", where, message=message)
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["params-000000002.npz", "params-000000004.npz"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "run"]


def test_mcap_logger_needs_no_compression_library(tmp_path, monkeypatch):
    """The GPU image lacks `zstandard`: the unchunked MCAP writer must not ask for it."""
    import mcap.writer

    from mipriv.loggers import McapLogger

    # mcap.writer binds these at its import; None is what it holds when the packages are missing
    monkeypatch.setattr(mcap.writer, "zstandard", None)
    monkeypatch.setattr(mcap.writer, "lz4", None)
    logger = McapLogger(tmp_path / "t.mcap")
    logger.close()
    assert read_mcap(tmp_path / "t.mcap") == {}


def test_an_out_of_memory_error_says_what_to_shrink():
    """An unexpected exception is one line (its first); XLA's RESOURCE_EXHAUSTED (an evaluation of
    8,192 ant episodes on a 24 GB CPU machine, session 51) names the sizes to lower instead."""
    from mipriv.cli import internal_error_message

    oom = internal_error_message(RuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 28609025136 bytes.\nat ..."))
    assert oom.startswith("out of memory: RESOURCE_EXHAUSTED: Out of memory allocating 28609025136 bytes.")
    assert "\n" not in oom and "eval.episodes" in oom and "ppo.num_envs" in oom and "MIPRIV_DEBUG=1" in oom
    assert internal_error_message(MemoryError()).startswith("out of memory: MemoryError (fewer sweep members")
    other = internal_error_message(ValueError("boom\nsecond line"))
    assert other == "internal error: ValueError: boom (set MIPRIV_DEBUG=1 for the traceback)"
