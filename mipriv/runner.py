"""Running a batch of policies (members) as one compiled, vmapped program, and its outputs.

``mipriv run`` trains every (arm, seed) of an experiment into one run directory;
``mipriv sweep`` trains every (budget, seed) into one directory each. Both go through
:func:`train_members`, which jits ``vmap(run_chunk)`` once and loops over chunks in Python
only to log, report progress and write outputs.

Run directory contents (see README "Outputs"):
  config.yaml          resolved config;   overrides.yaml  the command-line overrides
  status.json          running / completed / failed, with the last iteration
  results.json         {"experiment", "arms": {NAME: {...}}, "paper": {...}, "reference": {...}}
  metrics.csv          one row per (arm, seed, iteration)
  trajectories.mcap    /train/metrics and /eval/step (JSON schemas; opens in Foxglove)
  recording.rrd        the same as rerun time series (``rerun recording.rrd``)
  params.npz           final policy / critic (/ training predictor) parameters (flattened, no pickle)
  evaluation.npz       exact action distributions and evaluation rollouts, for the figures
  checkpoint/          the newest full-state checkpoint (mipriv.checkpoint)
  snapshots/           params-ITERATION.npz: policy / critic (/ predictor) parameters and lambda at every checkpoint
                       (snapshot_policies); at-ITERATION/: `mipriv evaluate RUN --at ITERATION`
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax.traverse_util import flatten_dict
from omegaconf import OmegaConf

from mipriv.algorithms.score_pg import Member
from mipriv.errors import RunFailure, UserError, warn
from mipriv.checkpoint import (checkpoint_iteration, checkpoint_leaf_paths, checkpoint_members, load_checkpoint,
                               load_checkpoint_member_part, save_checkpoint, write_npz_atomic)
from mipriv.loggers import McapLogger, MetricsCSV, RerunLogger, grad_cos_readings, metric_rows, read_metric_rows

RESULTS = "results.json"
INIT_FROM = "init_from.json"  # train.init_from: the networks a run started from (mipriv.runner.warm_start)
# what an arm's policy and its "mi_mean" are, unless the algorithm says otherwise (METHOD / MI_QUANTITY)
DEFAULT_METHOD = "ours (model-based MI policy gradient)"
DEFAULT_MI_QUANTITY = "mean I(a_t;u_t)"
STATUS = "status.json"
SNAPSHOTS = "snapshots"


# --------------------------------------------------------------------------- files
def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def prepare_run_dir(path: Path, explicit: bool) -> Path:
    """Create a fresh run directory. An explicit one must be new or empty; an automatic
    (timestamped) one that exists already, e.g. made by a concurrent run in the same
    microsecond, gets a numeric suffix (mkdir is the atomic claim)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"run directory {path} exists and is not a directory")
    if explicit and path.exists() and any(path.iterdir()):
        raise UserError(f"run directory {path} already exists and is not empty; choose another, or --resume it")
    try:
        if explicit:
            path.mkdir(parents=True, exist_ok=True)
        else:
            base, n = path, 0
            while True:
                try:
                    path.mkdir(parents=True, exist_ok=False)
                    break
                except FileExistsError:
                    n += 1
                    path = base.parent / f"{base.name}-{n}"
        probe = path / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write to run directory {path}: {e.strerror or e}") from None
    return path


def time_limited(run_dir: Path) -> bool:
    """A completed run that stopped at train.time_limit_s before train.epochs (resumable)."""
    try:
        return bool(json.loads((Path(run_dir) / STATUS).read_text()).get("time_limited"))
    except (OSError, json.JSONDecodeError):
        return False


def run_state(run_dir: Path) -> str:
    """completed / failed / running / interrupted (a 'running' run whose process is gone) / unknown."""
    try:
        status = json.loads((Path(run_dir) / STATUS).read_text())
    except (OSError, json.JSONDecodeError):
        return "unknown"
    state = status.get("state", "unknown")
    if state == "running" and status.get("host") == socket.gethostname():
        try:
            os.kill(int(status.get("pid", -1)), 0)
        except (OSError, ValueError):
            return "interrupted"
    return state


class RunOutput:
    """The files of one run directory, opened for writing (or re-opened to resume)."""

    def __init__(self, run_dir: Path, cfg, overrides: list[str], horizon: int, experiment: str,
                 resume_iteration: int | None = None):
        self.dir = Path(run_dir)
        self.experiment = experiment
        self.epochs = int(cfg.train.epochs)
        self.resume_iteration = resume_iteration
        self.iteration = resume_iteration or 0
        self.started = time.time()
        if resume_iteration is None:
            OmegaConf.save(cfg, self.dir / "config.yaml", resolve=True)
            OmegaConf.save(OmegaConf.create(list(overrides)), self.dir / "overrides.yaml")
            kept = []
        else:  # metrics.csv is the source of truth: keep our policies' rows before the checkpoint
            ours = {arm.label or key for key, arm in cfg.arms.items()}
            kept = [r for r in read_metric_rows(self.dir / "metrics.csv")
                    if r["iteration"] < resume_iteration and r["arm"] in ours]
        self.status("running", resume_iteration or 0)
        self.metrics = MetricsCSV(self.dir / "metrics.csv", horizon)
        self.mcap = McapLogger(self.dir / "trajectories.mcap")
        self.rerun = RerunLogger(self.dir / "recording.rrd", run_name=f"{experiment}:{self.dir.name}")
        if kept:
            self.log_rows(kept)

    def status(self, state: str, iteration: int, message: str = "", time_limited: bool = False) -> None:
        self.iteration = int(iteration)
        write_json_atomic(
            self.dir / STATUS,
            {
                "state": state,
                "experiment": self.experiment,
                "iteration": int(iteration),
                "epochs": self.epochs,
                "started": self.started,
                "updated": time.time(),
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "message": message,
                **({"time_limited": True} if time_limited else {}),
            },
        )

    def log_rows(self, rows: list[dict]) -> None:
        self.metrics.write(rows)
        self.mcap.log_metrics(rows)
        self.rerun.log_metrics(rows)

    def close(self) -> None:
        for log in (self.metrics, self.mcap, self.rerun):
            log.close()


# ------------------------------------------------------------------------ members
@dataclass
class MemberSpec:
    label: str  # arm name in results.json
    seed: int
    lam: list  # float [T] initial / fixed multipliers
    eps: Optional[list]  # float [T] budgets, or None for fixed multipliers
    out: RunOutput
    result: dict = field(default_factory=dict)


def stack_members(specs: list[MemberSpec], dual_lr: float) -> Member:
    T = len(specs[0].lam)
    return Member(
        key=jnp.stack([jax.random.PRNGKey(s.seed) for s in specs]),
        lam0=jnp.asarray([s.lam for s in specs], jnp.float32),
        eps=jnp.asarray([s.eps if s.eps is not None else [0.0] * T for s in specs], jnp.float32),
        dual_lr=jnp.asarray([dual_lr if s.eps is not None else 0.0 for s in specs], jnp.float32),
    )


def _take(tree, i):
    return jax.tree.map(lambda x: np.asarray(x[i]), tree)


class Progress:
    """Periodic one-line progress report on stderr (iteration, return, MI, lambda per arm)."""

    def __init__(self, name: str, specs: list[MemberSpec], epochs: int, enabled: bool, every_s: float = 2.0):
        self.name, self.epochs, self.enabled, self.every_s = name, epochs, enabled, every_s
        self.labels = list(dict.fromkeys(s.label for s in specs))
        self.index = {lab: [i for i, s in enumerate(specs) if s.label == lab] for lab in self.labels}
        self.t0 = self.last = time.time()
        self.nonfinite = {"mi_dropped": 0.0, "steps_skipped": 0.0}  # MI-PPO's guards, summed over the run
        self.n = len(specs)  # rows past n are padding copies (place_members), not counted

    def nonfinite_note(self) -> str:
        d, k = self.nonfinite["mi_dropped"], self.nonfinite["steps_skipped"]
        return f"non-finite: {d:g} MI unrolls dropped, {k:g} gradient steps skipped" if d or k else ""

    def __call__(self, iteration: int, metrics: dict, force: bool = False) -> None:
        active = np.asarray(metrics.get("active", 1.0), np.float64)
        active = active[: self.n] if active.ndim else active
        for key in self.nonfinite:
            if key in metrics:
                self.nonfinite[key] += float(np.sum(np.asarray(metrics[key], np.float64)[: self.n] * active))
        now = time.time()
        if not self.enabled or (not force and now - self.last < self.every_s):
            return
        self.last = now
        parts = []
        for lab in self.labels[:6]:
            idx = self.index[lab]
            ret = float(np.mean(metrics["return"][idx, -1]))
            mi = float(np.mean(metrics["mi_batch"][idx, -1]))
            lam = float(np.mean(metrics["lam"][idx, -1]))
            parts.append(f"{lab}: R {ret:.2f} MI {mi:.3f} lam {lam:.2f}")
        if len(self.labels) > 6:
            parts.append(f"... {len(self.labels) - 6} more")
        note = self.nonfinite_note()
        if note:
            parts.append(note)
        pct = 100.0 * iteration / self.epochs
        print(f"[{self.name}] it {iteration}/{self.epochs} ({pct:3.0f}%) {now - self.t0:6.1f}s | " + " | ".join(parts), file=sys.stderr, flush=True)


FINITE_METRICS = ("loss_policy", "loss_critic", "grad_norm", "mi_batch", "return")


def check_finite(metrics: dict, specs: list[MemberSpec]) -> None:
    """Raise RunFailure naming the first non-finite quantity, its iteration and member."""
    active = np.asarray(metrics["active"], bool)  # [M, chunk]
    for name in FINITE_METRICS:
        v = np.asarray(metrics[name])
        bad = ~np.isfinite(v.reshape(v.shape[0], v.shape[1], -1)).all(-1) & active
        if bad.any():
            m, i = np.argwhere(bad)[0]
            it = int(metrics["iteration"][m, i])
            hint = " (every gradient step of that iteration was non-finite)" if name == "grad_norm" and "steps_skipped" in metrics else ""
            raise RunFailure(f"non-finite {name} at iteration {it} (arm {specs[m].label}, seed {specs[m].seed}){hint}")


def _gather(tree, idx):
    return jax.tree.map(lambda x: x[np.asarray(idx)], tree)


def _scatter(tree, idx, part):
    return jax.tree.map(lambda x, p: x.at[np.asarray(idx)].set(p), tree, part)


def env_fields(algo, keep_env: bool) -> tuple:
    """The state fields holding the environments' states (``algo.data_parallel_fields``, e.g. MI-PPO's
    ``env_state``) that a checkpoint leaves out when ``checkpoint_env`` is false; () otherwise."""
    return () if keep_env else tuple(getattr(algo, "data_parallel_fields", ()))


def checkpointed_part(state, fields: tuple):
    """What a checkpoint stores: ``state`` without ``fields`` (their leaves become None)."""
    return state.replace(**{f: None for f in fields}) if fields else state


def checkpoint_holds_env(run_dir, algo) -> bool | None:
    """Whether the run's checkpoint holds the environments' states (``checkpoint_env=true``); None
    when the algorithm has none, or there is no readable marker (load_checkpoint reports that)."""
    fields = env_fields(algo, False)
    paths = checkpoint_leaf_paths(run_dir) if fields else None
    if paths is None:
        return None
    return any(f".{f}" in p for p in paths for f in fields)


def check_checkpoint_env(run_dir, algo, skip: tuple) -> None:
    """A one-line error when the run's checkpoint was written with the other ``checkpoint_env``."""
    has_env = checkpoint_holds_env(run_dir, algo)
    if has_env is not None and has_env == bool(skip):
        raise UserError(f"{run_dir}'s checkpoint was written with checkpoint_env={str(has_env).lower()}; "
                        f"resume with checkpoint_env={str(has_env).lower()}")


def restored_state(fresh, part, fields: tuple):
    """A checkpoint's ``part`` completed with ``fields`` from ``fresh`` (the run's initial state):
    the environments restart from their first episodes, the learned state continues."""
    return part.replace(**{f: getattr(fresh, f) for f in fields}) if fields else part


def restore_checkpoint(run_dir, fresh, algo, keep_env: bool):
    """``run_dir``'s last checkpoint as a state shaped like ``fresh`` (the same members' initial
    state): the learned state from the checkpoint; the environments' states from ``fresh`` when the
    checkpoint holds none (``checkpoint_env=false``). Returns (state, iteration); a missing,
    corrupted or mismatched checkpoint raises UserError."""
    skip = env_fields(algo, keep_env)
    check_checkpoint_env(run_dir, algo, skip)
    skip += missing_late_fields(run_dir, algo)
    part, iteration, _ = load_checkpoint(run_dir, checkpointed_part(fresh, skip))
    return restored_state(fresh, part, skip), iteration


def restore_members(run_dir, algo, members, keep_env: bool):
    """:func:`restore_checkpoint` for offline tools (evaluation, training on from a checkpoint) onto a
    zero state shaped like ``algo.init`` of ``members`` (stacked), traced only: no env reset is run, so
    the env states are zeros unless ``keep_env`` restores them. Returns (state, iteration)."""
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(jax.vmap(algo.init), members))
    return restore_checkpoint(run_dir, template, algo, keep_env)


def restore_first_member(run_dir, cfg, algo, keep_env: bool):
    """The checkpointed state of ``run_dir``'s first member (its first arm's first seed), for offline
    tools: (state, member, arm label, iteration), without the member axis."""
    name, arm = next(iter(cfg.arms.items()))
    eps = arm["eps"] if arm.get("eps") is not None else None
    members = stack_members([MemberSpec("m0", int(cfg.seed), list(arm["lam"]), eps, None)], cfg.lagrange.dual_lr)
    state, iteration = restore_members(run_dir, algo, members, keep_env)
    first = lambda tree: jax.tree.map(lambda x: jnp.asarray(x[0]), tree)
    return first(state), first(members), arm.get("label") or name, int(iteration)


def init_source(cfg, algo):
    """``train.init_from``'s run directory and its config, checked (before anything is built or
    trained): UserError (one line) unless it is a checkpointed run of the same experiment and ``algo``
    can start from it."""
    src = Path(str(cfg.train.init_from))
    if not hasattr(algo, "warm_start"):
        raise UserError(f"train.init_from: {cfg.name} ({type(algo).__name__}) cannot start from another run's networks")
    if not (src / "config.yaml").is_file():
        raise UserError(f"train.init_from={src}: not a run directory (no config.yaml)")
    try:
        src_cfg = OmegaConf.load(src / "config.yaml")
    except Exception as e:
        raise UserError(f"train.init_from={src}: config.yaml cannot be read: {type(e).__name__}") from None
    if str(src_cfg.get("name")) != str(cfg.name):
        raise UserError(f"train.init_from={src} is a {src_cfg.get('name')!r} run, not {cfg.name!r}")
    if checkpoint_iteration(src) is None:
        raise UserError(f"train.init_from={src} has no complete checkpoint (run it with checkpoint_every > 0)")
    return src, src_cfg


def warm_start(state, cfg, algo):
    """``train.init_from=RUN``: ``state`` (the members' stacked initial state) with the fields that
    ``algo.warm_start_fields`` names (MI-PPO's policy and value networks) taken from the first member
    of RUN's checkpoint, through ``algo.warm_start`` (which adapts a u-blind source), for every member.
    Returns (state, {"run", "member", "iteration", "observes_u", "trained_iterations"}) for results.json
    ("trained_iterations": the source's checkpoint iteration plus those of the run it started from, if
    any, so that a chain of warm starts counts all); UserError (one line) for a source that is not a
    checkpointed run of the same experiment and network sizes."""
    src, src_cfg = init_source(cfg, algo)
    first = lambda tree: jax.tree.map(lambda x: x[0], tree)
    parts, iteration = {}, None
    for f in algo.warm_start_fields:
        parts[f], iteration, _ = load_checkpoint_member_part(src, first(getattr(state, f)), f".{f}", 0)
    observes_u = bool(src_cfg.get("env", {}).get("observe_u", True))
    started = algo.warm_start(parts, observes_u)
    n = np.asarray(state.iteration).shape[0]
    stacked = {f: jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n, *np.shape(x))), v) for f, v in started.items()}
    try:  # the source's own start (its init_from.json), if it had one
        before = json.loads((src / INIT_FROM).read_text())
    except (OSError, ValueError):
        before = {}
    info = {"run": str(src), "member": checkpoint_members(src)[0], "iteration": iteration, "observes_u": observes_u,
            "trained_iterations": int(iteration) + start_iterations(before)}
    return state.replace(**stacked), info


def start_iterations(init_from: dict | None) -> int:
    """The PPO iterations a warm start's record (``init_from.json`` / results.json ``training["init_from"]``,
    :func:`warm_start`) brought with it: its ``"trained_iterations"``, or for records from before session 56
    the source's checkpoint ``"iteration"`` alone; 0 for no record."""
    start = init_from or {}
    return int(start.get("trained_iterations", start.get("iteration")) or 0)


def missing_late_fields(run_dir, algo) -> tuple:
    """The state fields added to ``algo``'s state after some checkpoints were written
    (``algo.late_fields``, e.g. MI-PPO's held MI gradient) that ``run_dir``'s checkpoint lacks: a
    resume takes them from the fresh state (their initial values) instead of refusing the checkpoint."""
    fields = tuple(getattr(algo, "late_fields", ()))
    paths = checkpoint_leaf_paths(run_dir) if fields else None
    if paths is None:
        return ()
    return tuple(f for f in fields if not any(p.startswith(f".{f}") for p in paths))


def member_devices(requested: int) -> list:
    """The local devices the member axis is spread over: all of them for ``devices=0``."""
    available = jax.local_devices()
    if requested < 0 or requested > len(available):
        raise UserError(f"devices={requested}: this machine has {len(available)} local device(s) "
                        f"({available[0].platform}); use 0 (all) or 1..{len(available)}")
    return available[: requested or len(available)]


def place_members(members: Member, devices: list) -> tuple[Member, object]:
    """Pad the member axis to a multiple of len(devices) (repeating the last member; the
    copies train but are never reported) and lay it out across the devices, so that the
    jitted vmap runs each device's members on that device (members share nothing). One
    device: unchanged, no sharding."""
    if len(devices) <= 1:
        return members, None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    n = members.key.shape[0]
    pad = (-n) % len(devices)
    if pad:
        members = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]), members)
    sharding = NamedSharding(Mesh(np.array(devices), ("members",)), PartitionSpec("members"))
    return jax.device_put(members, sharding), sharding


def place_data_parallel(state, algo, devices: list):
    """Data parallelism: split the environment axis of the state fields named by
    ``algo.data_parallel_fields`` (e.g. MI-PPO's ``env_state``, leaves [members, num_envs, ...])
    over the devices and replicate everything else (parameters, optimiser, predictor and PID
    states). The jitted update then steps each device's environments on that device and XLA
    inserts the cross-device reductions (gradient means, minibatch gathers): the same result
    as one device up to floating-point reduction order."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    fields = tuple(getattr(algo, "data_parallel_fields", ()))
    if not fields:
        raise UserError(f"parallel=data: {type(algo).__name__} has no environment batch to split; use parallel=members")
    mesh = Mesh(np.array(devices), ("data",))
    replicated, split = NamedSharding(mesh, PartitionSpec()), NamedSharding(mesh, PartitionSpec(None, "data"))
    for field_name in fields:
        for x in jax.tree.leaves(getattr(state, field_name)):
            if x.ndim < 2 or x.shape[1] % len(devices):
                raise UserError(f"parallel=data: {field_name} has {x.shape[1] if x.ndim > 1 else 1} environments, "
                                f"not a multiple of {len(devices)} devices")
    shardings = jax.tree.map(lambda _: replicated, state)
    shardings = shardings.replace(**{f: jax.tree.map(lambda _: split, getattr(state, f)) for f in fields})
    return jax.device_put(state, shardings)


def evaluate_members(evaluate_one, sequential: bool):
    """The members' evaluation: vmapped, or (``sequential``: an algorithm that slices its evaluation
    episodes, ``MIPPO.eval_chunk``) one member after another under ``lax.map``, so that no single
    program steps more than one slice of envs (vmapping members multiplies it)."""
    if not sequential:
        return jax.vmap(evaluate_one)
    return lambda params, keys: jax.lax.map(lambda pk: evaluate_one(*pk), (params, keys))


def train_members(algo, cfg, specs: list[MemberSpec], name: str) -> dict:
    """Train all members as one vmapped program; log each chunk; checkpoint; evaluate.

    Members whose run directory is being resumed start from its checkpoint (the others from
    scratch); members that reach ``train.epochs`` idle while the rest finish. With several
    local devices (GPUs) the member axis is spread over them (``devices``; see
    :func:`place_members`), or with ``parallel=data`` each member's environments are
    (:func:`place_data_parallel`). Fills ``spec.result``; returns timings {"compile_s", "train_s",
    "eval_s", "devices"}.
    """
    devices = member_devices(int(cfg.devices))
    data_parallel = str(cfg.parallel) == "data" and len(devices) > 1
    members, sharding = place_members(stack_members(specs, cfg.lagrange.dual_lr), [] if data_parallel else devices)
    caution = getattr(algo, "training_warning", lambda: None)()  # e.g. MI-PPO's CPU stall warning
    if caution:
        warn(caution)
    init = jax.jit(jax.vmap(algo.init))
    run_chunk = jax.jit(jax.vmap(algo.run_chunk))
    progress = Progress(name, specs, algo.epochs, cfg.progress)
    outs = list(dict.fromkeys(s.out for s in specs))
    index = {id(out): [i for i, s in enumerate(specs) if s.out is out] for out in outs}
    every = max(1, -(-int(cfg.checkpoint_every) // algo.chunk)) * algo.chunk

    skip = env_fields(algo, bool(cfg.checkpoint_env))

    t0 = time.time()
    state = init(members)
    started_from = None
    if cfg.train.get("init_from") and any(out.resume_iteration is None for out in outs):
        state, started_from = warm_start(state, cfg, algo)  # (resumed members are restored below)
        blind = "" if started_from["observes_u"] else ", a u-blind policy"
        print(f"[{name}] train.init_from: policy and value of {started_from['run']}'s {started_from['member']} "
              f"at iteration {started_from['iteration']}{blind}", file=sys.stderr, flush=True)
        for out in outs:  # what a resume of this run reports (the source may be gone by then)
            write_json_atomic(out.dir / INIT_FROM, started_from)
    elif cfg.train.get("init_from"):
        recorded = outs[0].dir / INIT_FROM
        started_from = json.loads(recorded.read_text()) if recorded.is_file() else {"run": str(cfg.train.init_from)}
    for out in outs:
        if out.resume_iteration is not None:
            mine = _gather(state, index[id(out)])
            state = _scatter(state, index[id(out)], restore_checkpoint(out.dir, mine, algo, bool(cfg.checkpoint_env))[0])
    if sharding is not None:  # (a checkpoint restored on the host) back onto the devices
        state = jax.device_put(state, sharding)
    if data_parallel:
        state = place_data_parallel(state, algo, devices)
    first = np.asarray(state.iteration)  # per member; a resumed member starts at its checkpoint
    start = int(first.min())
    compiled = run_chunk.lower(state, members).compile()
    compile_s = time.time() - t0
    # the evaluation program compiles in a background thread while training runs (XLA releases
    # the GIL); on a GPU this hides minutes of compilation of the evaluation rollouts
    episodes, keep = int(cfg.eval.episodes), int(cfg.eval.log_episodes)
    evaluate = jax.jit(evaluate_members(lambda p, k: algo.evaluate(p, k, episodes, keep), getattr(algo, "eval_chunk", 0)))
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2**31 - 1))(members.key)
    pool = ThreadPoolExecutor(max_workers=1)
    eval_params = getattr(algo, "eval_params", lambda st: st.policy_params)  # e.g. MI-PPO's, with its predictor
    eval_compiled = pool.submit(lambda p0=eval_params(state): evaluate.lower(p0, eval_keys).compile())
    pool.shutdown(wait=False)
    t1 = progress.t0 = time.time()
    n_chunks = -(-(algo.epochs - start) // algo.chunk)
    limit = float(cfg.train.time_limit_s)
    stopped = False
    saved = {id(out): int(first[index[id(out)]].max()) for out in outs}  # each run directory's checkpointed iteration

    def checkpoint(st, force: bool = False) -> list[int]:
        """Checkpoint (and snapshot) each run directory whose iteration in ``st`` is not saved yet and
        is due: a multiple of checkpoint_every, the last iteration, or any with ``force``. Returns the
        iterations written. Writes each run directory's status.json iteration (running) too."""
        iterations, kept, written = np.asarray(st.iteration), None, []  # kept: the snapshots' arrays, fetched once
        for out in outs:
            done = int(iterations[index[id(out)]].max())
            if done > saved[id(out)] and (force or done % every == 0 or done >= algo.epochs):
                save_checkpoint(out.dir, _gather(checkpointed_part(st, skip), index[id(out)]), done, {"members": [
                    {"label": specs[i].label, "seed": specs[i].seed} for i in index[id(out)]]})
                saved[id(out)] = done
                written.append(done)
                if cfg.snapshot_policies:
                    if kept is None:  # not the env states
                        kept = jax.device_get((st.policy_params, st.critic_params, st.lagrange.lam,
                                               trained_predictor(eval_params(st))))
                    save_policy_snapshot(out.dir, [(specs[i], *_take(kept, i)) for i in index[id(out)]], done)
            out.status("running", done)
        return written

    logged = None  # the state of the last chunk whose metrics are logged (what an interrupt checkpoints)
    try:
        for c in range(n_chunks):
            state, metrics, summary = compiled(state, members)
            metrics = jax.device_get(metrics)
            summary = jax.device_get(summary)
            check_finite(metrics, specs)  # before anything is saved: the last checkpoint stays good
            for i, spec in enumerate(specs):
                rows = metric_rows(spec.label, spec.seed, _take(metrics, i), _take(summary, i) if summary else None)
                spec.out.log_rows(rows)
            logged = state
            iterations = np.asarray(state.iteration)
            stopped = bool(limit) and c < n_chunks - 1 and time.time() - t0 >= limit  # compile included
            checkpoint(state, force=stopped)
            progress(int(iterations.max()), metrics, force=c == n_chunks - 1 or stopped)
            if stopped:
                print(f"[{name}] train.time_limit_s={limit:g} reached after {int(iterations.min())} of {algo.epochs} "
                      "iterations: checkpointed; evaluating what was trained (resume to continue)", file=sys.stderr, flush=True)
                break
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep the chunks logged since the last checkpoint
        if logged is not None:
            try:
                for out in outs:  # a checkpoint the interrupt cut off after its marker: not written again
                    saved[id(out)] = max(saved[id(out)], checkpoint_iteration(out.dir) or 0)
                written = checkpoint(logged, force=True)  # also status.json's iteration (the CLI marks it interrupted)
            except Exception as e:  # the run stays interrupted (resumable from its last checkpoint)
                warn(f"interrupted, and checkpointing the last logged iterations failed: {type(e).__name__}: {e}")
            else:
                if written:
                    at = f"{min(written)}" if min(written) == max(written) else f"{min(written)}-{max(written)}"
                    print(f"[{name}] interrupted: checkpointed at iteration {at} (the chunk in progress is lost)",
                          file=sys.stderr, flush=True)
        raise
    jax.block_until_ready(state)
    train_s = time.time() - t1
    note = progress.nonfinite_note()
    if note:  # the guards kept training going; say so (per iteration: metrics.csv)
        warn(f"{note} (all members; per iteration in metrics.csv)")

    t2 = time.time()
    inputs = eval_params(state)
    evaluation = jax.device_get(eval_compiled.result()(inputs, eval_keys))
    eval_s = time.time() - t2
    final_lam = np.asarray(state.lagrange.lam)
    predictor = trained_predictor(inputs)
    for i, spec in enumerate(specs):
        ev = _take(evaluation, i)
        if hasattr(algo, "finish_evaluation"):  # host-side (NumPy) estimators, outside jit
            ev = algo.finish_evaluation(ev)
        spec.result = {
            "evaluation": ev,
            "method": getattr(algo, "METHOD", DEFAULT_METHOD),
            "mi_quantity": getattr(algo, "MI_QUANTITY", DEFAULT_MI_QUANTITY),
            "lam_final": final_lam[i].tolist(),
            "params": {
                "policy": _take(state.policy_params, i),
                "critic": _take(state.critic_params, i),
                **({"predictor": _take(predictor, i)} if predictor is not None else {}),
            },
        }
        spec.out.mcap.log_trajectories(spec.label, spec.seed, ev["trajectories"], algo.epochs)
        spec.out.rerun.log_trajectories(spec.label, spec.seed, ev["trajectories"])
    return {"compile_s": compile_s, "train_s": train_s, "eval_s": eval_s, "devices": len(devices),
            "iterations": int(np.min(np.asarray(state.iteration))), "epochs": int(algo.epochs), "time_limited": stopped,
            "init_from": started_from}


def training_block(timing: dict) -> dict:
    """results.json "training": how much of ``train.epochs`` the reported policies trained for."""
    block = {"iterations": timing["iterations"], "epochs": timing["epochs"],
             "stopped_by": "train.time_limit_s" if timing["time_limited"] else None}
    if timing.get("init_from"):  # train.init_from: the networks it started from
        block["init_from"] = timing["init_from"]
    return block


def final_update_block(metrics_path: Path, arms: dict, kl_warn: float | None, last: int = 10) -> dict | None:
    """results.json "final_update": how far each trained member's last PPO iteration moved its policy.

    Per (arm, seed) of ``metrics_path`` (a metrics.csv with ``approx_kl``, i.e. MI-PPO; None
    otherwise; one row per iteration, the last written where a resumed run repeats one): that
    iteration's approx_kl beside the median over training, and the training return over the last
    ``last`` iterations that logged one. "warnings": the members whose last approx_kl exceeds
    ``kl_warn`` (``ppo.final_kl_warn``) or is not finite, with their evaluated reward: the update
    that ends training can collapse the policy that is then evaluated and reported. Members of a
    constrained arm (finite ``eps``) with the MI term's reading ``mi_batch`` also get "constraint_tail"
    (:func:`constraint_tail`), and a warning where it says the PID had not reached the budget, and
    "entropy" (:func:`entropy_rise`), with a warning where the policy's entropy rose by more than
    :data:`ENTROPY_RISE_NATS` over training. Members that logged ``mi_grad_cos`` (``mi.grad_halves``) get
    "mi_grad_cos" (:func:`grad_cos_tail`).
    """
    by_member: dict = {}
    for row in read_metric_rows(metrics_path):
        if "approx_kl" in row:
            by_member.setdefault((row["arm"], row["seed"]), {})[row["iteration"]] = row
    if not by_member:
        return None
    finite = lambda x: float(x) if np.isfinite(x) else None  # (JSON has no NaN / inf)
    members, warnings = [], []
    for (label, seed), by_it in by_member.items():
        rows = [by_it[i] for i in sorted(by_it)]
        kl = rows[-1]["approx_kl"]
        tail = [r["return"] for r in rows if "return" in r][-last:]
        kls = [r["approx_kl"] for r in rows if np.isfinite(r["approx_kl"])]
        m = {"arm": label, "seed": seed, "iteration": rows[-1]["iteration"], "approx_kl": finite(kl),
             "approx_kl_median": float(np.median(kls)) if kls else None,
             "return_last": float(np.mean(tail)) if tail else None, "last": len(tail)}
        eps = _mean_or_nan(arms.get(label, {}).get("eps"))
        tail_mi = constraint_tail(rows, eps)
        if tail_mi is not None:
            m["constraint_tail"] = tail_mi
            if tail_mi["unmet"]:
                warnings.append(
                    f"{label} seed {seed}: the MI term's own reading averaged {tail_mi['mi_mean']:.4f} ± "
                    f"{tail_mi['mi_se']:.4f} nats over its last {tail_mi['iterations']} logged iterations, "
                    f"{tail_mi['mi_mean'] / tail_mi['eps']:.1f}x the budget eps={tail_mi['eps']:g}, and lambda was still "
                    f"rising ({tail_mi['lam_start']:.3g} -> {tail_mi['lam_end']:.3g}): the PID had not brought the "
                    f"constraint to its budget when training stopped (a longer run gives up more reward for it)")
        rise = entropy_rise(rows) if np.isfinite(eps) else None
        if rise is not None:
            m["entropy"] = rise
            if rise["last"] - rise["first"] > ENTROPY_RISE_NATS:
                warnings.append(
                    f"{label} seed {seed}: the policy's entropy rose from {rise['first']:.2f} to {rise['last']:.2f} "
                    f"nats over training (means over its first and last {rise['iterations']} iterations): it meets "
                    f"the budget partly with noisier actions, which costs reward (benchmarks/RESULTS.md, session 56)")
        cos = grad_cos_tail(rows)
        if cos is not None:
            m["mi_grad_cos"] = cos
        members.append(m)
        if kl_warn is not None and not kl <= kl_warn:  # NaN warns too
            evaluated = next((r.get("reward_sampled") for r in arms.get(label, {}).get("per_seed", [])
                              if r.get("seed") == seed), None)
            reward = "" if evaluated is None else f"; evaluated reward {evaluated:.2f}"
            ret = "" if m["return_last"] is None else f" against a training return of {m['return_last']:.2f} over its last {len(tail)} iterations"
            median = "nan" if m["approx_kl_median"] is None else f"{m['approx_kl_median']:.3g}"
            warnings.append(
                f"{label} seed {seed}: its last update moved the policy far (approx_kl {kl:.3g} at "
                f"metrics.csv iteration {m['iteration']}, median {median}){reward}{ret}: the "
                f"reported policy may have collapsed in that update (ppo.target_kl caps an iteration's change)")
    return {"members": members, "warnings": warnings, "kl_warn": kl_warn}


# Rise (nats) of a constrained member's policy entropy over training for a warning (entropy_rise). On the ant
# started from the blind policy (-6.2) 16 of the 18 runs at lambda >= 5 rose by 1.1-5.1, the runs at eps >= 0.1
# fell by 0.2-1.0 (benchmarks/RESULTS.md, session 56). A cold start begins near +7.4 and falls: no warning there
ENTROPY_RISE_NATS = 1.0


def entropy_rise(rows: list[dict], fraction: float = 0.1, min_iterations: int = 5) -> dict | None:
    """The policy's entropy (metrics ``entropy``: the pre-tanh Gaussian's, summed over action dimensions)
    averaged over the first and the last ``fraction`` of a member's iterations that logged it (metrics
    rows in order; at least ``min_iterations`` each): {"first", "last", "iterations"}; None for fewer than
    twice ``min_iterations`` such rows."""
    ent = [float(r["entropy"]) for r in rows if np.isfinite(r.get("entropy", np.nan))]
    n = max(min_iterations, int(len(ent) * fraction))
    if len(ent) < 2 * n:
        return None
    return {"first": float(np.mean(ent[:n])), "last": float(np.mean(ent[-n:])), "iterations": n}


def grad_cos_tail(rows: list[dict], fraction: float = 0.1, min_iterations: int = 5) -> dict | None:
    """``mi.grad_halves``' ``mi_grad_cos`` (the cosine between one unroll's two half-batch MI gradients: their
    signal against their sampling noise, 0 for pure noise) averaged over the last ``fraction`` of a member's
    readings (:func:`grad_cos_readings`; at least ``min_iterations``): {"mean", "iterations"}; None without it."""
    cos = grad_cos_readings(rows)
    n = max(min_iterations, int(len(cos) * fraction))
    if len(cos) < n:
        return None
    return {"mean": float(np.mean(cos[-n:])), "iterations": n}


def grad_cos_line(results: dict) -> str | None:
    """The results table's line for the members' ``final_update`` "mi_grad_cos" (:func:`grad_cos_tail`,
    ``mi.grad_halves``), or None where no member has one."""
    members = [m for m in (results.get("final_update") or {}).get("members", []) if m.get("mi_grad_cos")]
    if not members:
        return None
    parts = ", ".join(f"{m['arm']} seed {m['seed']} {m['mi_grad_cos']['mean']:.3f}" for m in members)
    n = sorted({m["mi_grad_cos"]["iterations"] for m in members})
    return (f"MI-GRADIENT COSINE (mi.grad_halves: two half-batch d I / d phi, mean over the last "
            f"{'/'.join(map(str, n))} iterations; ~0 = noise, ~1 = the rollouts agree): {parts}")


CONSTRAINT_TAIL_BLOCKS = 5  # batch means over the tail: the MI reading is autocorrelated (held unrolls repeat it)


def constraint_tail(rows: list[dict], eps: float, fraction: float = 0.25, min_iterations: int = 10) -> dict | None:
    """Where a constrained member's training ended against its budget: over the last ``fraction`` of its
    iterations that logged the reading (metrics rows in order; at least ``min_iterations``; MI-PPO logs it
    on every iteration, a held one repeating the last unroll's), the mean of the MI term's reading
    ``mi_batch`` (Algorithm 3's I on the unroll's batch, what Algorithm 4's PID compares with eps), its
    standard error from :data:`CONSTRAINT_TAIL_BLOCKS` batch means, and lambda (``lam``) at the tail's start
    and end. "unmet": the reading is over twice the budget, over it by more than two standard errors,
    and lambda still rose over the tail, i.e. the PID had not converged. None for an unconstrained member
    (eps not finite or <= 0), rows without ``mi_batch`` / ``lam``, or too short a run."""
    if not (np.isfinite(eps) and eps > 0):
        return None
    rows = [r for r in rows if np.isfinite(r.get("mi_batch", np.nan)) and np.isfinite(r.get("lam", np.nan))]
    n = max(min_iterations, int(len(rows) * fraction))
    if len(rows) < max(n, CONSTRAINT_TAIL_BLOCKS * 2):
        return None
    tail = rows[-n:]
    mi = np.array([r["mi_batch"] for r in tail], float)
    blocks = np.array([b.mean() for b in np.array_split(mi, CONSTRAINT_TAIL_BLOCKS)])
    mean, se = float(mi.mean()), float(blocks.std(ddof=1) / np.sqrt(CONSTRAINT_TAIL_BLOCKS))
    lam0, lam1 = float(tail[0]["lam"]), float(tail[-1]["lam"])
    unmet = bool(mean > 2 * eps and mean - eps > 2 * se and lam1 > lam0)
    return {"iterations": n, "mi_mean": mean, "mi_se": se, "eps": float(eps), "lam_start": lam0, "lam_end": lam1,
            "unmet": unmet}


def attach_final_update(results: dict, metrics_path: Path, kl_warn: float | None) -> list[str]:
    """Set ``results["final_update"]`` (:func:`final_update_block`, against ``results["arms"]``) from
    ``metrics_path``, or drop a stale one where there is none (no approx_kl, no metrics.csv left);
    returns its warnings."""
    block = final_update_block(metrics_path, results["arms"], kl_warn)
    if block is None:
        results.pop("final_update", None)
        return []
    results["final_update"] = block
    return block["warnings"]


def unmeasured_seeds(arm: dict) -> list | None:
    """The seeds of ``arm`` (results.json's) whose full MI was not measured: their fresh predictor kept
    its initial, uniform parameters, so the bound reads exactly 0. [] for a u-blind arm (``"observes_u":
    false``, env.observe_u=false: its MI is 0 by construction); None where the arm does not record it
    (other algorithms, runs from before the record)."""
    if "mi_unmeasured_seeds" not in arm:
        return None
    return list(arm["mi_unmeasured_seeds"]) if arm.get("observes_u", True) else []


# Margin (nats) by which a constrained arm's full-trajectory MI must exceed its budget for a caveat: the
# fresh predictor's bound read u-blind ant policies within +-0.005 on 4,096 episodes (session 51)
MI_OVER_BUDGET_NATS = 0.02


def _mean_or_nan(x) -> float:
    """The mean of a number or (nested) list of numbers; nan for anything else or nothing (None
    entries, strings, empty lists in a hand-edited or older results.json)."""
    try:
        a = np.asarray(x, float)
        return float(np.mean(a)) if a.size else float("nan")
    except (TypeError, ValueError):
        return float("nan")


def _seed_rows(arm: dict) -> list[tuple]:
    """[(seed, fresh full MI mean, fresh per t, training predictor per t)] of an MI-PPO arm, seed by seed
    (``per_seed``; the arm's own figures, seed None, where it has none); entries may be missing (None)."""
    rows = [(r.get("seed"), r.get("mi_sampled_mean"), r.get("mi_sampled_per_t"), r.get("mi_per_t_training_predictor"))
            for r in arm.get("per_seed") or [] if isinstance(r, dict)]
    return rows or [(None, arm.get("mi_mean"), arm.get("mi_per_t"), arm.get("mi_per_t_training_predictor"))]


def over_budget(arm: dict, tighter: bool = False) -> list[dict]:
    """[{"seed", "eps", "mi", "training"}] of the seeds of a constrained MI-PPO arm (finite ``eps``,
    with the training predictor's reading ``mi_per_t_training_predictor``) whose full-trajectory MI
    exceeds the mean budget by more than :data:`MI_OVER_BUDGET_NATS`, seed by seed (``per_seed``; the
    arm's own figures where it has none). The budget bounds the truncated MI the training predictor
    reads (Algorithm 3), not the full-trajectory MI. ``tighter`` (mi.term=likelihood, whose reading is a
    lower bound too): "mi" is the larger of the two readings' means (:func:`under_read`). Unreadable
    entries count as not over budget."""
    eps = _mean_or_nan(arm.get("eps"))
    if not np.isfinite(eps):
        return []
    out = []
    for seed, mi, _, reading in _seed_rows(arm):
        mi, training = _mean_or_nan(mi), _mean_or_nan(reading)
        if tighter and np.isfinite(training):
            mi = max(mi, training)
        if np.isfinite(mi) and np.isfinite(training) and mi > eps + MI_OVER_BUDGET_NATS:
            out.append({"seed": seed, "eps": eps, "mi": mi, "training": training})
    return out


def _paired_readings(arm: dict) -> list[tuple]:
    """[(seed, fresh [T], training [T])] of the arm's seeds (:func:`_seed_rows`) with both per-t readings
    of the held-out evaluation episodes, readable and of one length."""
    out = []
    for seed, _, fresh, training in _seed_rows(arm):
        try:
            fresh, training = np.asarray(fresh, float).ravel(), np.asarray(training, float).ravel()
        except (TypeError, ValueError):
            continue
        if fresh.size and fresh.shape == training.shape and np.all(np.isfinite(fresh + training)):
            out.append((seed, fresh, training))
    return out


def under_read(arm: dict) -> list[dict]:
    """[{"seed", "fresh", "training"}] (means over t) of the seeds of an MI-PPO arm whose training predictor
    reads the held-out evaluation episodes above the fresh predictor by more than :data:`MI_OVER_BUDGET_NATS`.
    With ``mi.term=likelihood`` both are held-out cross-entropy estimates of lower bounds on I(a_1:t; u_t)
    (the training predictor's through what it reads: the prefix with mi.context=episode, else k-action
    windows), so the larger is the tighter. Session 55: warm-started ant policies at eps 0.1 / 0.3 read
    0.024-0.035 / 0.140 by the fresh predictor (4,096 episodes) and 0.053-0.122 / 0.252 by the training one."""
    return [{"seed": seed, "fresh": float(fresh.mean()), "training": float(training.mean())}
            for seed, fresh, training in _paired_readings(arm) if training.mean() > fresh.mean() + MI_OVER_BUDGET_NATS]


def tighter_mi_bound(arm: dict) -> float | None:
    """The mean over an arm's seeds of the larger of the two readings' means over t (:func:`under_read`;
    mi.term=likelihood only), or None without both readings. (Not the mean of the per-t larger: of two
    noisy readings that is biased upwards.)"""
    rows = _paired_readings(arm)
    return float(np.mean([max(f.mean(), t.mean()) for _, f, t in rows])) if rows else None


def training_reads_a_bound(cfg) -> bool:
    """Whether a run's training predictor reading (``mi_per_t_training_predictor``) is a lower bound on the MI:
    ``mi.term=likelihood`` (the default, also of configs from before the option), not ``posterior_kl``."""
    from omegaconf import OmegaConf

    return str(OmegaConf.select(cfg, "mi.term", default="likelihood")) == "likelihood"


def mi_caveats(arms: dict, min_episodes: int, budget_enforced: bool = True, training_bounds: bool = False) -> list[str]:
    """What limits the fresh predictor's full-MI figures of ``arms`` (results.json's): arms with seeds
    whose MI was not measured (:func:`unmeasured_seeds`), seeds of constrained arms whose
    full-trajectory MI is above their budget (:func:`over_budget`, on the larger of the two readings
    where ``training_bounds``: whether the training predictor's reading held it or not; only where
    ``budget_enforced``, i.e. lagrange.dual_lr > 0: with 0 the PID is off and lambda stays fixed),
    seeds whose fresh predictor reads less than the training predictor (:func:`under_read`; only where
    ``training_bounds``, i.e. mi.term=likelihood, whose reading is a lower bound too), and evaluation on
    fewer than ``min_episodes`` episodes (``mi.eval_min_episodes``; 0 = never).
    u-blind arms are left out: their MI is 0 by construction."""
    out = []
    sighted = {label: arm for label, arm in arms.items() if arm.get("observes_u", True)}
    for label, arm in sighted.items():
        seeds = unmeasured_seeds(arm)
        if seeds:
            which = "seed " + ", ".join(str(s) for s in seeds)
            out.append(f"{label} {which}: MI NOT MEASURED: the fresh predictor never beat the uniform prior on its "
                       f"validation episodes and kept its initial parameters, so its MI reads exactly 0 whatever the "
                       f"actions tell of u; re-evaluate on more episodes (mipriv evaluate RUN --episodes N)")
    for label, arm in sighted.items() if budget_enforced else ():
        for over in over_budget(arm, tighter=training_bounds):
            held = over["training"] <= over["eps"] + MI_OVER_BUDGET_NATS
            who = label if over["seed"] is None else f"{label} seed {over['seed']}"
            out.append(f"{who}: full-trajectory MI {over['mi']:.3f} nats is above the budget eps={over['eps']:g}, which "
                       f"bounds what the MI term reads; the training predictor reads these episodes at "
                       f"{over['training']:.3f}" + (": the constraint held for what the training predictor sees "
                                                    "(mi.k-action windows unless mi.context=episode), not for the "
                                                    "whole trajectory" if held else ", above it too: the constraint "
                                                    "was not held"))
    for label, arm in sighted.items() if training_bounds else ():
        for low in under_read(arm):
            who = label if low["seed"] is None else f"{label} seed {low['seed']}"
            out.append(f"{who}: the fresh predictor under-reads the MI: the training predictor reads the same held-out "
                       f"episodes at {low['training']:.3f} nats against its {low['fresh']:.3f}; both estimate lower "
                       f"bounds on I(a_1:t;u_t), so take the MI as about {low['training']:.3f} or more")
    fewest = min((arm["eval_episodes"] for arm in sighted.values() if "eval_episodes" in arm), default=None)
    if min_episodes and fewest is not None and fewest < min_episodes:
        out.append(f"full MI measured on {fewest} evaluation episodes (half fit the fresh predictor), under "
                   f"mi.eval_min_episodes={min_episodes}: a weak lower bound that can miss real MI (the split "
                   f"pusher: 512 episodes read 0.000 nats where 2,048 read 0.479)")
    return out


def mi_caveat_options(cfg) -> tuple[int, bool, bool]:
    """(min_episodes, budget_enforced, training_bounds) of :func:`mi_caveats` for a run's config:
    mi.eval_min_episodes, whether the PID enforces the budget (lagrange.dual_lr > 0), and whether the
    training predictor's reading is a lower bound on the MI (mi.term=likelihood)."""
    return int(cfg.mi.eval_min_episodes), float(cfg.lagrange.dual_lr) > 0, training_reads_a_bound(cfg)


def attach_mi_caveats(results: dict, min_episodes: int, budget_enforced: bool = True,
                      training_bounds: bool = False) -> list[str]:
    """Set ``results["mi_caveats"]`` (:func:`mi_caveats`; the table prints them), or drop a stale one."""
    caveats = mi_caveats(results["arms"], min_episodes, budget_enforced, training_bounds)
    if caveats:
        results["mi_caveats"] = caveats
    else:
        results.pop("mi_caveats", None)
    return caveats


def finish_status(out: RunOutput, timing: dict, message: str = "") -> None:
    """Mark a run whose results.json is written: ``completed``; a time-limited one also says
    ``time_limited`` (``--resume`` and a rerun of its sweep continue it from its checkpoint)."""
    if timing.get("time_limited"):
        message = (f"stopped by train.time_limit_s after {timing['iterations']} of {timing['epochs']} iterations; "
                   + message).rstrip("; ")
    out.status("completed", timing.get("iterations", out.iteration), message=message,
               time_limited=bool(timing.get("time_limited")))


# ------------------------------------------------------------------------ results
def _flat_key(*parts) -> str:
    return "::".join(str(p) for p in parts)


def params_arrays(label: str, seed: int, params: dict) -> dict:
    """params.npz's entries for one member: ``LABEL::SEED::policy/...`` (and ``critic/...``,
    ``predictor/...``) arrays."""
    return {_flat_key(label, seed, k): np.asarray(v) for k, v in flatten_dict(params, sep="/").items()}


def save_member_arrays(run_dir: Path, specs: list[MemberSpec], extra_evaluation: dict | None = None) -> None:
    params, evaluation = {}, dict(extra_evaluation or {})
    for s in specs:
        params.update(params_arrays(s.label, s.seed, s.result["params"]))
        ev = s.result["evaluation"]
        for k, v in ev["trajectories"].items():
            evaluation[_flat_key(s.label, s.seed, "traj", k)] = np.asarray(v)
        evaluation[_flat_key(s.label, s.seed, "sampled_mi_per_t")] = np.asarray(ev["mi_per_t"])
        if "exact" in ev:
            for k, v in ev["exact"].items():
                evaluation[_flat_key(s.label, s.seed, "exact", k)] = np.asarray(v)
    np.savez(run_dir / "params.npz", **params)
    np.savez(run_dir / "evaluation.npz", **evaluation)


def trained_predictor(eval_params):
    """The training predictor's parameters among an algorithm's evaluation inputs (its
    ``eval_params``: MI-PPO's with the MI term on), or None."""
    return eval_params.get("predictor") if isinstance(eval_params, dict) else None


def save_policy_snapshot(run_dir: Path, members: list, iteration: int) -> Path:
    """``RUN/snapshots/params-ITERATION.npz``: each member's policy and critic parameters (params.npz's
    ``LABEL::SEED::policy/...`` layout), its training predictor's where it has one (``predictor/...``)
    and its multipliers (``LABEL::SEED::lam``) at a checkpoint; ``members`` is [(MemberSpec, policy
    params, critic params, lam, predictor params or None)]. Written atomically; all are kept."""
    arrays = {}
    for spec, policy, critic, lam, predictor in members:
        groups = {"policy": policy, "critic": critic, **({"predictor": predictor} if predictor is not None else {})}
        arrays.update(params_arrays(spec.label, spec.seed, groups))
        arrays[_flat_key(spec.label, spec.seed, "lam")] = np.asarray(lam)
    path = snapshot_path(run_dir, iteration)
    path.parent.mkdir(exist_ok=True)
    write_npz_atomic(path, arrays)
    return path


def snapshot_path(run_dir: Path, iteration: int) -> Path:
    """Where :func:`save_policy_snapshot` keeps the run's snapshot of ``iteration``."""
    return Path(run_dir) / SNAPSHOTS / f"params-{int(iteration):09d}.npz"


def snapshot_iterations(run_dir: Path) -> list[int]:
    """Iterations at which the run kept a policy snapshot (:func:`save_policy_snapshot`), ascending."""
    folder = Path(run_dir) / SNAPSHOTS
    found = []
    for p in folder.glob("params-*.npz") if folder.is_dir() else []:
        try:
            found.append(int(p.stem.split("-", 1)[1]))
        except ValueError:
            continue
    return sorted(found)


def load_evaluation(run_dir: Path) -> dict:
    """evaluation.npz as {label: {seed: {name: array}}} (names like 'exact::action_given_u')."""
    out: dict = {}
    with np.load(Path(run_dir) / "evaluation.npz") as data:
        for key in data.files:
            label, seed, rest = key.split("::", 2)
            out.setdefault(label, {}).setdefault(int(seed), {})[rest] = data[key]
    return out


def _std(values) -> float:
    values = np.asarray(values, float)
    return float(values.std(ddof=1)) if values.size > 1 else 0.0


# per-timestep evaluation figures some algorithms add: kNN MI, variances of u and x (continuous u); the
# MI as the training predictor reads the evaluation episodes (MI-PPO)
PER_T_EXTRAS = ("mi_per_t_knn", "u_var_per_t", "x_var_per_t", "mi_per_t_training_predictor")


def member_seed_row(spec: MemberSpec) -> dict:
    """The per-seed figures of one trained member (exact ones where the env is tabular)."""
    ev = spec.result["evaluation"]
    row = {
        "seed": spec.seed,
        "reward_sampled": float(ev["return_mean"]),
        "reward_sampled_episode_std": float(ev["return_std"]),
        "mi_sampled_mean": float(np.mean(ev["mi_per_t"])),
        "mi_sampled_per_t": np.asarray(ev["mi_per_t"]).tolist(),
        "lam_final": spec.result["lam_final"],
    }
    for key in PER_T_EXTRAS:
        if key in ev:
            row[key] = np.asarray(ev[key]).tolist()
    if "mi_estimator" in ev:
        row["mi_estimator"] = str(ev["mi_estimator"])
    if "predictor_best_step" in ev:  # MI-PPO's fresh predictor: 0 = it kept its initial (uniform) parameters
        row["mi_predictor_best_step"] = int(ev["predictor_best_step"])
    if "eval_episodes" in ev:
        row["eval_episodes"] = int(ev["eval_episodes"])
    if "exact" in ev:
        row["reward_exact"] = float(ev["exact"]["return"])
        row["mi_exact_mean"] = float(np.mean(ev["exact"]["mi_per_t"]))
        row["mi_exact_per_t"] = np.asarray(ev["exact"]["mi_per_t"]).tolist()
    return row


def arm_from_seeds(per_seed: list[dict], **extra) -> dict:
    """One arm of results.json from per-seed rows (see :func:`member_seed_row`).

    reward_std / mi_std: sample standard deviation over seeds (0 for one seed).
    """
    exact = all("reward_exact" in r for r in per_seed)
    rew_key, mi_key, mit_key = (
        ("reward_exact", "mi_exact_mean", "mi_exact_per_t") if exact else ("reward_sampled", "mi_sampled_mean", "mi_sampled_per_t")
    )
    arm = {
        "reward_mean": float(np.mean([r[rew_key] for r in per_seed])),
        "reward_std": _std([r[rew_key] for r in per_seed]),
        "mi_mean": float(np.mean([r[mi_key] for r in per_seed])),
        "mi_std": _std([r[mi_key] for r in per_seed]),
        "mi_per_t": np.mean([r[mit_key] for r in per_seed], axis=0).tolist(),
        "source": "exact" if exact else "sampled",
        "sampled": {
            "reward_mean": float(np.mean([r["reward_sampled"] for r in per_seed])),
            "reward_std": _std([r["reward_sampled"] for r in per_seed]),
            "mi_mean": float(np.mean([r["mi_sampled_mean"] for r in per_seed])),
            "mi_per_t": np.mean([r["mi_sampled_per_t"] for r in per_seed], axis=0).tolist(),
            "estimator": per_seed[0].get("mi_estimator", "plug-in on evaluation rollouts"),
        },
    }
    for key in PER_T_EXTRAS:
        if all(key in r for r in per_seed):
            arm[key] = np.mean([r[key] for r in per_seed], axis=0).tolist()
    if any("mi_predictor_best_step" in r for r in per_seed):  # seeds whose MI reads 0 because none was measured
        arm["mi_unmeasured_seeds"] = [r["seed"] for r in per_seed if r.get("mi_predictor_best_step") == 0]
    if any("eval_episodes" in r for r in per_seed):
        arm["eval_episodes"] = min(r["eval_episodes"] for r in per_seed if "eval_episodes" in r)
    arm.update(extra)
    arm["seeds"] = [r["seed"] for r in per_seed]
    arm["per_seed"] = per_seed
    return arm


def summarize_arm(specs: list[MemberSpec]) -> dict:
    """One arm of results.json from the members (seeds) of one of our policies."""
    per_seed = [member_seed_row(s) for s in specs]
    return arm_from_seeds(
        per_seed,
        method=specs[0].result.get("method", DEFAULT_METHOD),
        mi_quantity=specs[0].result.get("mi_quantity", DEFAULT_MI_QUANTITY),
        lam=specs[0].lam if specs[0].eps is None else None,
        eps=specs[0].eps,
        lam_final=np.mean([r["lam_final"] for r in per_seed], axis=0).tolist(),
    )


def results_table(results: dict) -> str:
    """The short table a run ends with: what it measured beside the paper's number."""
    paper = results.get("paper", {})
    w = max([14] + [len(label) for label in results["arms"]])
    lines = [f"{'arm':<{w}} {'quantity':<18} {'ours':>18} {'ours (sampled)':>15} {'paper':>14}"]
    lines.append("-" * len(lines[0]))
    for label, arm in results["arms"].items():
        p = paper.get(label, {})
        src = arm["source"]
        pr = p.get("reward_mean")
        pr_s = "-" if pr is None else (f"{pr:.2f}" + (f" ± {p['reward_std']:.2f}" if "reward_std" in p else ""))
        pm = p.get("mi_mean")
        lines.append(
            f"{label:<{w}} {'reward':<18} {arm['reward_mean']:>9.3f} ± {arm['reward_std']:<6.3f}"
            f" {arm['sampled']['reward_mean']:>15.3f} {pr_s:>14}"
        )
        lines.append(
            f"{'':<{w}} {arm.get('mi_quantity', DEFAULT_MI_QUANTITY):<18} {arm['mi_mean']:>9.4f} ± {arm['mi_std']:<6.4f}"
            f" {arm['sampled']['mi_mean']:>15.4f} {('-' if pm is None else f'{pm:.4f}'):>14}"
        )
        if arm.get("mi_traj") is not None:  # model-free arms: the trajectory-level quantity they constrain
            pt = p.get("mi_traj")
            exact = arm.get("mi_traj_exact")
            lines.append(f"{'':<{w}} {'I(u;tau_a,tau_x)':<18} {(exact if exact is not None else arm['mi_traj']):>9.4f}{'':9}"
                         f" {arm['mi_traj']:>15.4f} {('-' if pt is None else f'{pt:.2f}'):>14}")
        if "mi_per_t_knn" in arm:  # continuous u: the nonparametric estimate beside the Gaussian one
            lines.append(f"{'':<{w}} {'mean I, kNN':<18} {sum(arm['mi_per_t_knn']) / len(arm['mi_per_t_knn']):>9.4f}")
        if "mi_per_t_training_predictor" in arm:  # what the constraint saw: the training predictor's reading
            seen = arm["mi_per_t_training_predictor"]
            lines.append(f"{'':<{w}} {'mean I, training':<18} {sum(seen) / len(seen):>9.4f}{'':9}"
                         f" {'':>15} {'-':>14}")
        if "mi_state_mean" in arm:  # baselines that regularise I(a_t; s_t) over the whole state
            ps = p.get("mi_state_mean")
            lines.append(f"{'':<{w}} {'mean I(a_t;s_t)':<18} {arm['mi_state_mean']:>9.5f}{'':9}"
                         f" {'':>15} {('-' if ps is None else f'{ps:.5f}'):>14}")
    n_seeds = max(len(a["seeds"]) for a in results["arms"].values())
    estimator = next(iter(results["arms"].values()))["sampled"]["estimator"]
    lines.append(f"ours = {src} value, mean ± std over {n_seeds} seed(s); sampled = {estimator}")
    training = results.get("training") or {}
    if results.get("snapshot"):
        snap = results["snapshot"]
        lines.append(f"SNAPSHOT: the policy of iteration {snap['iteration']} of {snap['source']}, not its final policy "
                     f"(iteration {snap['final_iteration']})")
    elif training.get("stopped_by"):
        lines.append(f"PARTIAL: trained {training['iterations']} of {training['epochs']} iterations "
                     f"(stopped by {training['stopped_by']})")
    start = training.get("init_from")
    if start:  # train.init_from: these iterations came after the source's
        at = f" ({start['member']}, iteration {start['iteration']})" if "iteration" in start else ""
        lines.append(f"STARTED FROM: {start['run']}{at}" + ("" if start.get("observes_u", True) else ", a u-blind policy"))
    for text in (results.get("final_update") or {}).get("warnings", []) + results.get("mi_caveats", []):
        lines.append(f"WARNING: {text}")
    cos = grad_cos_line(results)
    if cos:
        lines.append(cos)
    if any("mi_per_t_training_predictor" in a for a in results["arms"].values()):
        lines.append("mean I, training = the MI term's score (mi.term) from the training predictor on the same held-out "
                     "episodes (beside 'ours', the fresh predictor's bound)")
    if any(a.get("mi_traj") is not None for a in results["arms"].values()):
        lines.append("I(u;tau_a,tau_x): ours = exact-likelihood Monte Carlo, 'sampled' column = held-out fresh-predictor bound")
    return "\n".join(lines)
