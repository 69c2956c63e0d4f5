"""Members spread over several local devices (issue 8), on CPU with fake devices:
XLA_FLAGS=--xla_force_host_platform_device_count=4 makes the host look like 4 devices."""

import csv
import os

import pytest

from tests.test_cli import mipriv
from tests.xla_flags import fake_devices

FAKE4 = fake_devices(4, os.environ)  # with the session's level-0 flags (tests/conftest.py)
SMALL = ["seeds=3", "train.epochs=10", "train.log_every=10", "eval.episodes=256", "progress=false"]


def _losses(run_dir):
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))
    return {(r["arm"], r["seed"], r["iteration"]): float(r["loss_policy"]) for r in rows}


@pytest.mark.slow  # out of the default suite for its time (session 44): sharding members over several devices is checked here only; the device-count errors stay in it
def test_members_on_four_devices_match_one_device(tmp_path):
    """6 members (padded to 8) over 4 devices: the same per-member losses as on one device, up
    to floating-point reduction order, and the padding copies are never reported."""
    one, four = tmp_path / "one", tmp_path / "four"
    p1 = mipriv("run", "vpn", *SMALL, "devices=1", f"hydra.run.dir={one}", env_extra=FAKE4)
    p4 = mipriv("run", "vpn", *SMALL, "devices=0", f"hydra.run.dir={four}", env_extra=FAKE4)
    assert p1.returncode == 0 and p4.returncode == 0, p1.stderr + p4.stderr
    assert "on 4 devices" in p4.stderr and "on 4 devices" not in p1.stderr
    l1, l4 = _losses(one), _losses(four)
    assert set(l1) == set(l4) and len(l1) == 6 * 10  # 2 arms x 3 seeds x 10 iterations, no padding rows
    for key, v in l1.items():
        assert abs(v - l4[key]) <= 1e-4 * max(1.0, abs(v)), key


def test_too_many_devices_is_a_clear_error(tmp_path):
    proc = mipriv("run", "vpn", *SMALL, "devices=9", f"hydra.run.dir={tmp_path / 'x'}", env_extra=FAKE4)
    assert proc.returncode == 2
    assert "devices=9: this machine has 4 local device(s)" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow  # opt-in option; out of the default suite to keep it near 15 min on 2 cores (session 42)
def test_sweep_members_as_launcher_jobs_and_resume(tmp_path):
    """launcher=submitit_local: members grouped into jobs; a rerun skips completed members and, with
    --force, resumes a member still marked running by a job that is gone."""
    import json

    root = tmp_path / "sweep"
    args = ["vpn", "--eps", "0,0.5", "--seeds", "1", "train.epochs=20", "train.log_every=10", "eval.episodes=256",
            "progress=false", f"hydra.sweep.dir={root}"]
    proc = mipriv("sweep", *args, "hydra/launcher=submitit_local", "launcher.members_per_job=2")
    assert proc.returncode == 0, proc.stderr
    assert "submitted 1 submitit_local job(s)" in proc.stderr and "(1 launcher job(s))" in proc.stdout
    member = root / "eps=0.5_seed=0"
    first = json.loads((member / "results.json").read_text())["arms"]["eps=0.5"]
    # a job killed on another node: results missing, status still 'running' there
    (member / "results.json").unlink()
    status = json.loads((member / "status.json").read_text())
    (member / "status.json").write_text(json.dumps({**status, "state": "running", "host": "gone-node"}))
    again = mipriv("sweep", *args, "launcher=submitit_local")
    assert again.returncode == 2 and "still running" in again.stderr and "--force" in again.stderr
    forced = mipriv("sweep", *args, "launcher=submitit_local", "--force")
    assert forced.returncode == 0, forced.stderr
    assert "resuming 1 member(s), 1 already completed" in forced.stderr
    resumed = json.loads((member / "results.json").read_text())["arms"]["eps=0.5"]
    # resumed from its final checkpoint, evaluated alone (it shared a vmapped program before): equal up
    # to the float differences of another batch shape
    assert abs(resumed["reward_mean"] - first["reward_mean"]) < 1e-4 and abs(resumed["mi_mean"] - first["mi_mean"]) < 1e-4


def test_slurm_launcher_without_slurm_is_a_clear_error(tmp_path):
    proc = mipriv("sweep", "vpn", "--eps", "0", "--seeds", "1", "train.epochs=10", "train.log_every=10",
                  "launcher=submitit_slurm", f"hydra.sweep.dir={tmp_path / 's'}")
    assert proc.returncode == 2 and "needs SLURM" in proc.stderr and "Traceback" not in proc.stderr


def test_data_parallel_needs_an_env_batch(tmp_path):
    proc = mipriv("run", "vpn", *SMALL, "parallel=data", f"hydra.run.dir={tmp_path / 'x'}", env_extra=FAKE4)
    assert proc.returncode == 2 and "parallel=data: ScorePG has no environment batch" in proc.stderr
