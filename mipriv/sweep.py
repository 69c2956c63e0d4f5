"""``mipriv sweep EXP --eps ... --seeds N``: a grid of budgets x seeds as ONE vmapped program.

Every member is a budget arm (projected dual ascent on lambda, see mipriv.lagrange) with
eps_t = eps at every t. Each member gets its own run directory ``ROOT/eps=E_seed=S`` with
the usual contents; ``ROOT/summary.csv`` and ``ROOT/summary.md`` tabulate reward vs MI.
"""

from __future__ import annotations

import copy
import csv
import json
import sys
from importlib import resources
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from mipriv.config import ArmConfig, selected_arms
from mipriv.errors import UserError, warn
from mipriv.lagrange import starting_multipliers
from mipriv.checkpoint import checkpoint_iteration
from mipriv.runner import (
    RESULTS,
    MemberSpec,
    RunOutput,
    prepare_run_dir,
    run_state,
    time_limited,
    training_block,
    unmeasured_seeds,
    attach_final_update,
    attach_mi_caveats,
    mi_caveat_options,
    finish_status,
    save_member_arrays,
    summarize_arm,
    train_members,
    write_json_atomic,
)


def sweep_defaults(experiment: str) -> dict:
    """sweeps/EXP.yaml (package data mipriv.sweeps), or {} when there is none."""
    try:
        text = resources.files("mipriv.sweeps").joinpath(f"{experiment}.yaml").read_text()
    except ModuleNotFoundError:  # a source checkout that is not installed
        path = Path(__file__).resolve().parents[1] / "sweeps" / f"{experiment}.yaml"
        if not path.exists():
            return {}
        text = path.read_text()
    except FileNotFoundError:
        return {}
    return OmegaConf.to_container(OmegaConf.create(text))


def member_config(cfg, label: str, eps: float, seed: int):
    member = copy.deepcopy(cfg)
    member.seed = seed
    member.seeds = 1
    member.only = []
    member.arms = {label: ArmConfig(label=label, lam=starting_multipliers(cfg.lagrange.lam_init, [eps]), eps=[float(eps)])}
    return member


SWEEP_MARKER = "sweep.json"


# overrides that say how an invocation runs, not what the sweep trains: a sweep re-run with other
# values of these (e.g. a longer time limit to continue a time-limited sweep) is the same sweep
RUN_CONTROL = ("train.time_limit_s", "progress", "devices")


def _identity(grid: dict) -> dict:
    keep = [o for o in grid.get("overrides", []) if o.split("=")[0].lstrip("+~") not in RUN_CONTROL]
    return dict(grid, overrides=keep)


def _open_root(root: Path, grid: dict, explicit: bool) -> tuple[Path, bool]:
    """A new sweep directory, or (re-running the same sweep into it, up to RUN_CONTROL overrides)
    the existing one."""
    marker = root / SWEEP_MARKER
    if explicit and marker.exists():
        try:
            previous = json.loads(marker.read_text())
        except json.JSONDecodeError:
            raise UserError(f"{marker} is corrupted") from None
        if not isinstance(previous, dict) or _identity(previous) != _identity(grid):
            raise UserError(f"{root} holds a different sweep ({SWEEP_MARKER} differs); choose another hydra.sweep.dir")
        return root, True
    root = prepare_run_dir(root, explicit=explicit)
    write_json_atomic(marker, grid)
    return root, False


def _member_row(arm: dict, eps: float, seed: int, dirname: str) -> dict:
    return {"eps": eps, "seed": seed, "reward": arm["reward_mean"], "mi_mean": arm["mi_mean"],
            "mi_max_t": float(np.max(arm["mi_per_t"])), "mi_sampled": arm["sampled"]["mi_mean"],
            "lam_final": float(np.mean(arm["lam_final"])), "source": arm["source"], "dir": dirname,
            # MI-PPO: False where the full MI was not measured (runner.unmeasured_seeds); None where the
            # arm does not say (other algorithms, members from before the record)
            "mi_measured": None if (seeds := unmeasured_seeds(arm)) is None else not seeds}


def plan_members(root: Path, eps_list: list, seeds: int, seed0: int, again: bool, force: bool):
    """(rows of members completed earlier, pending members [(eps, seed)]) of a sweep directory."""
    rows, pending = {}, []
    for eps in eps_list:
        label = f"eps={eps:g}"
        for k in range(seeds):
            seed = seed0 + k
            mdir = root / f"{label}_seed={seed}"
            state = run_state(mdir) if again and mdir.exists() else "new"
            if state == "completed" and time_limited(mdir):  # stopped at train.time_limit_s: continue it
                state = "time_limited"
            if state == "completed":  # finished by an earlier invocation: skip
                arm = json.loads((mdir / RESULTS).read_text())["arms"][label]
                rows[(eps, seed)] = _member_row(arm, eps, seed, mdir.name)
                continue
            if state == "running" and not force:
                raise UserError(f"sweep member {mdir} is still running (its process or job is alive; if that job is "
                                f"gone, rerun with --force)")
            pending.append((eps, seed))
    return rows, pending


def _warn_if_start_changed(mdir: Path, label: str, lam: list) -> None:
    """A resumed member whose saved config.yaml started it at another lambda than this code does (an eps=inf
    member of a lam_init sweep begun before session 55's fix): say so, since its unconstrained PID state
    is reset to the new starting lambda at every step."""
    try:
        saved = OmegaConf.load(mdir / "config.yaml").arms[label].lam
        before = float(np.mean([float(v) for v in saved]))
    except Exception:
        return  # no readable record of how it started: nothing to compare
    now = float(np.mean(lam))
    if abs(before - now) > 1e-9:
        warn(f"{mdir.name}: it was started at lambda {before:g} (its config.yaml) and resumes at lambda {now:g} "
             f"(lagrange.starting_multipliers: unconstrained members start at 0)")


def train_sweep_members(module, cfg, env, algo, root: Path, overrides: list, members: list) -> dict:
    """Train members [(eps, seed)] of the sweep in ROOT as one vmapped program and write each
    member's run directory (results.json last). A member with a checkpoint resumes from it.
    Used in-process (launcher=inline) and inside each launcher job; returns the timings."""
    horizon = env.horizon
    specs = []
    for eps, seed in members:
        label = f"eps={eps:g}"
        mdir = root / f"{label}_seed={seed}"
        resume = checkpoint_iteration(mdir) if mdir.exists() else None
        mdir.mkdir(exist_ok=True)
        mcfg = member_config(cfg, label, eps, seed)
        arm = selected_arms(mcfg)[label]  # its starting lambda (lagrange.starting_multipliers) and budget per t
        if resume is not None:
            _warn_if_start_changed(mdir, label, arm["lam"])
        out = RunOutput(mdir, mcfg, [*overrides, f"(sweep member eps={eps:g} seed={seed})"],
                        horizon, module.NAME, resume_iteration=resume)
        specs.append(MemberSpec(label=label, seed=seed, lam=arm["lam"], eps=arm["eps"], out=out))
    try:
        timing = train_members(algo, cfg, specs, module.NAME)
    except BaseException as e:
        interrupted = isinstance(e, KeyboardInterrupt)
        for s in specs:
            s.out.close()
            s.out.status("interrupted" if interrupted else "failed", s.out.iteration, message=f"{type(e).__name__}: {e}")
        raise
    for s in specs:
        arm, arrays = summarize_arm([s]), {}
        if hasattr(module, "arm_extras"):  # what the experiment measures afresh on its trained policies
            more, arrays = module.arm_extras(cfg, env, algo, [s])
            arm.update(more.get(s.label, {}))
        save_member_arrays(s.out.dir, [s], arrays)
        results = {
            "experiment": module.NAME,
            "arms": {s.label: arm},
            "paper": module.paper_block(cfg, [s.label]),
            "reference": module.reference(cfg),
            "sweep": {"eps": s.eps[0], "seed": s.seed, "root": str(root)},
            "training": training_block(timing),
        }
        # MI-PPO: did the update that ended training collapse the reported policy?
        for text in (attach_final_update(results, s.out.dir / "metrics.csv", cfg.ppo.final_kl_warn)
                     + attach_mi_caveats(results, *mi_caveat_options(cfg))):
            warn(f"{s.out.dir.name}: {text}")
        write_json_atomic(s.out.dir / RESULTS, results)
        s.out.close()
        finish_status(s.out, timing)
    return timing


def run_sweep(args, setup, parse_floats, explicit) -> int:
    module, cfg, env, algo, _, sweep_dir = setup(args.experiment, args.overrides)
    defaults = sweep_defaults(module.NAME)
    eps_list = parse_floats(args.eps, "--eps") if args.eps is not None else [float(e) for e in defaults.get("eps", [])]
    if not eps_list:
        raise UserError(f"no budgets: pass --eps (no sweeps/{module.NAME}.yaml default)")
    seeds = args.seeds if args.seeds is not None else int(defaults.get("seeds", 1))
    if seeds <= 0:
        raise UserError(f"--seeds must be > 0, got {seeds}")
    overrides = [o for o in args.overrides if not o.startswith("hydra.sweep.dir=") and not o.split("=")[0].startswith("launcher")]
    grid = {"experiment": module.NAME, "eps": eps_list, "seeds": seeds, "seed": int(cfg.seed), "overrides": overrides}
    root, again = _open_root(Path(sweep_dir), grid, explicit(args.overrides, "hydra.sweep.dir"))
    rows, pending = plan_members(root, eps_list, seeds, int(cfg.seed), again, bool(getattr(args, "force", False)))
    done_before = len(rows)
    verb = "resuming" if again else "running"
    where = "" if cfg.launcher.kind == "inline" else f" through {cfg.launcher.kind}"
    print(f"[{module.NAME}] sweep of {len(eps_list)} budgets x {seeds} seeds in {root}: {verb} {len(pending)} member(s)"
          + (f", {done_before} already completed" if done_before else "") + where, file=sys.stderr)
    timing = {"compile_s": 0.0, "train_s": 0.0, "eval_s": 0.0}
    if pending and cfg.launcher.kind == "inline":
        timing = train_sweep_members(module, cfg, env, algo, root, overrides, pending)
    elif pending:
        from mipriv.launchers import launch_sweep_jobs

        timing = launch_sweep_jobs(cfg.launcher, module.NAME, overrides, root, pending)
    for eps, seed in pending:
        label = f"eps={eps:g}"
        mdir = root / f"{label}_seed={seed}"
        arm = json.loads((mdir / RESULTS).read_text())["arms"][label]
        rows[(eps, seed)] = _member_row(arm, eps, seed, mdir.name)
    ordered = [rows[(eps, cfg.seed + k)] for eps in eps_list for k in range(seeds)]
    with open(root / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ordered[0]))
        w.writeheader()
        w.writerows(ordered)
    table = summary_table(ordered, module.NAME, timing, getattr(algo, "MI_QUANTITY", "mean I(a_t;u_t)"))
    (root / "summary.md").write_text(table + "\n")
    print(table)
    return 0


def summary_table(rows: list[dict], name: str, timing: dict, quantity: str = "mean I(a_t;u_t)") -> str:
    per_t = quantity.removeprefix("mean ")
    lines = [
        f"# {name} sweep: reward vs {quantity} per budget ({rows[0]['source']} values, mean ± std over seeds)",
        "",
        f"| eps | seeds | reward | mean_t {per_t} | max_t {per_t} (worst seed) | final lambda (mean over t) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for eps in dict.fromkeys(r["eps"] for r in rows):
        group = [r for r in rows if r["eps"] == eps]
        rew = np.array([r["reward"] for r in group])
        mi = np.array([r["mi_mean"] for r in group])
        lam = np.array([r["lam_final"] for r in group])
        worst = max(r["mi_max_t"] for r in group)
        sd = lambda v: v.std(ddof=1) if v.size > 1 else 0.0
        unmeasured = sum(r.get("mi_measured") is False for r in group)
        mark = f" (not measured: {unmeasured} seed(s))" if unmeasured else ""
        lines.append(
            f"| {eps:g} | {len(group)} | {rew.mean():.3f} ± {sd(rew):.3f} | {mi.mean():.4f} ± {sd(mi):.4f}{mark} | {worst:.4f} | {lam.mean():.3f} |"
        )
    how = f"{timing['jobs']} launcher job(s)" if "jobs" in timing else "one program"
    lines += ["", f"this invocation: compile {timing['compile_s']:.1f}s, train {timing['train_s']:.1f}s, "
              f"evaluate {timing['eval_s']:.1f}s ({how})"]
    if timing.get("time_limited"):
        lines.append(f"stopped by train.time_limit_s after {timing['iterations']} of {timing['epochs']} iterations; "
                     "rerun the same sweep command to continue")
    return "\n".join(lines)
