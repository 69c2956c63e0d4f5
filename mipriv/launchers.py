"""Sweep members as separate jobs: local processes or SLURM jobs, through submitit.

``mipriv sweep EXP --eps ... launcher=submitit_slurm launcher.partition=P`` (or Hydra's
spelling ``hydra/launcher=submitit_slurm``) submits one job per ``launcher.members_per_job``
pending members; each job re-composes the sweep's config from its overrides, trains its
members as one vmapped program (over the job's GPUs) and writes their run directories in
the shared sweep directory. The command waits for the jobs, then writes the summary.

Resuming: a job that SLURM preempts or times out is requeued by submitit
(:class:`SweepJob` is ``Checkpointable``) and its members continue from their last
checkpoints; rerunning the sweep command with the same ``hydra.sweep.dir`` skips completed
members and resumes the rest (``--force`` when a member is still marked running by a job
that is gone). Logs of each job: ``SWEEP_DIR/.submitit/``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mipriv.errors import OUT_OF_MEMORY_HINT, RunFailure, UserError, is_out_of_memory


def _executor(launcher, folder: Path):
    try:
        import submitit
    except ImportError:
        raise UserError(f"launcher={launcher.kind} needs submitit: pip install submitit") from None
    cluster = "local" if launcher.kind == "submitit_local" else "slurm"
    if cluster == "slurm" and not _has_sbatch():
        raise UserError("launcher=submitit_slurm needs SLURM (no `sbatch` on PATH); use launcher=submitit_local to try it here")
    ex = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
    params = {"timeout_min": int(launcher.timeout_min), "cpus_per_task": int(launcher.cpus_per_task),
              "mem_gb": float(launcher.mem_gb), "name": "mipriv-sweep"}
    if cluster == "slurm":
        params.update({"gpus_per_node": int(launcher.gpus_per_node), "slurm_array_parallelism": int(launcher.max_parallel)})
        for key in ("partition", "account", "qos"):
            if launcher[key]:
                params[f"slurm_{key}"] = str(launcher[key])
        if launcher.additional:
            params["slurm_additional_parameters"] = dict(launcher.additional)
    elif int(launcher.gpus_per_node):
        params["gpus_per_node"] = int(launcher.gpus_per_node)
    ex.update_parameters(**params)
    return ex


def _has_sbatch() -> bool:
    import shutil

    return shutil.which("sbatch") is not None


try:
    from submitit.helpers import Checkpointable as _Checkpointable
except ImportError:  # submitit is optional: only the launcher path needs it
    _Checkpointable = object


class SweepJob(_Checkpointable):
    """The body of one launcher job: train these members of the sweep in ROOT.

    Requeued as the same call on preemption; its members then resume from their checkpoints.
    """

    def __call__(self, experiment: str, overrides: list, root: str, members: list) -> dict:
        from mipriv.cli import _setup
        from mipriv.sweep import train_sweep_members

        module, cfg, env, algo, _, _ = _setup(experiment, list(overrides))
        return train_sweep_members(module, cfg, env, algo, Path(root), list(overrides),
                                   [tuple(m) for m in members])


def launch_sweep_jobs(launcher, experiment: str, overrides: list, root: Path, pending: list) -> dict:
    """Submit the pending members [(eps, seed)] in groups of ``members_per_job``; wait; timings."""
    folder = Path(launcher.folder) if launcher.folder else Path(root) / ".submitit"
    ex = _executor(launcher, folder)
    k = int(launcher.members_per_job)
    groups = [pending[i:i + k] for i in range(0, len(pending), k)]
    t0 = time.time()
    jobs = [ex.submit(SweepJob(), experiment, list(overrides), str(root), [list(m) for m in g]) for g in groups]
    print(f"[{experiment}] submitted {len(jobs)} {launcher.kind} job(s) ({', '.join(str(j.job_id) for j in jobs)}); "
          f"logs in {folder}", file=sys.stderr)
    timing = {"compile_s": 0.0, "train_s": 0.0, "eval_s": 0.0, "jobs": len(jobs)}
    failed = []
    for job, group in zip(jobs, groups):
        try:
            t = job.result()
            for key in ("compile_s", "train_s", "eval_s"):
                timing[key] += float(t[key])
        except Exception as e:  # submitit re-raises the job's error with its traceback in the log
            last = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            oom = f" (out of memory: {OUT_OF_MEMORY_HINT})" if is_out_of_memory(e) else ""
            failed.append(f"job {job.job_id} (members {group}): {last}{oom}")
    if failed:
        raise RunFailure(f"{len(failed)} of {len(jobs)} sweep job(s) failed; rerun the sweep to resume them. First: {failed[0]}")
    print(f"[{experiment}] {len(jobs)} job(s) done in {time.time() - t0:.1f}s", file=sys.stderr)
    return timing
