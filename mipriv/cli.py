"""``mipriv``: run, sweep, plot and list experiments.

    mipriv run EXP [hydra overrides...]          e.g. mipriv run vpn seed=3 train.epochs=500
    mipriv run --resume RUN_DIR [--epochs N]     continue a run from its checkpoint (--epochs: train on to N)
    mipriv sweep EXP [--eps 0,0.1] [--seeds 5] [overrides...]
    mipriv plot [EXP] [--runs DIR]
    mipriv list

Bad input (unknown experiment, a mistyped or ill-typed override, a negative budget, an
existing non-empty run directory, ...) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

USAGE_ERROR = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _ArgError(message)


class _ArgError(Exception):
    pass


def _fail(message: str, code: int = USAGE_ERROR) -> int:
    print(f"mipriv: error: {message}", file=sys.stderr)
    return code


# --------------------------------------------------------------------------- config
_NOISE = ("full_key:", "reference_type", "object_type", "To append", "Set the environment", "Config search path", "provider=")


def _one_line(exc: BaseException, limit: int = 400) -> str:
    """Hydra/OmegaConf errors are multi-line and chained; join their informative lines."""
    parts: list[str] = []
    e, depth = exc, 0
    while e is not None and depth < 5:
        for ln in str(e).splitlines():
            ln = ln.strip().rstrip(":")
            if ln and not ln.startswith(_NOISE) and "$VALUE" not in ln and not any(ln in p for p in parts):
                parts.append(ln)
        e, depth = (e.__cause__ or e.__context__), depth + 1
    text = "; ".join(parts) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _config_source():
    """pkg://mipriv.conf when installed; the checkout's conf/ when run from a source tree."""
    import importlib.util

    from hydra import initialize_config_dir, initialize_config_module

    if importlib.util.find_spec("mipriv.conf") is not None:
        return initialize_config_module(config_module="mipriv.conf", version_base="1.3")
    source = Path(__file__).resolve().parents[1] / "conf"
    return initialize_config_dir(config_dir=str(source), version_base="1.3")


def _quote_hint(overrides: list[str]) -> str:
    """For a failed composition: the overrides whose value holds an unquoted '=' (a sweep member's folder,
    ``.../eps=inf_seed=0``), which Hydra's grammar refuses ("mismatched input '='"), with the quoted form."""
    bad = [o for o in overrides if "=" in o.partition("=")[2] and o.partition("=")[2][:1] not in ("'", '"')]
    if not bad:
        return ""
    key, _, value = bad[0].partition("=")
    more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
    return f"; a value with '=' in it must be quoted: {key}='{value}'{more}"


def compose_config(experiment: str, overrides: list[str]):
    """Compose conf/ (package data ``mipriv.conf``) for EXP with the user's overrides."""
    from hydra import compose
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf, open_dict

    from mipriv.config import register_configs
    from mipriv.errors import UserError

    register_configs()
    GlobalHydra.instance().clear()
    try:
        with _config_source():
            cfg = compose(config_name="config", overrides=[f"experiment={experiment}", *overrides], return_hydra_config=True)
        run_dir = str(cfg.hydra.run.dir)
        sweep_dir = str(cfg.hydra.sweep.dir)
    except Exception as e:  # Hydra's own messages (mistyped key, wrong type, bad syntax)
        raise UserError(f"invalid override: {_one_line(e)}{_quote_hint(overrides)}") from None
    finally:
        GlobalHydra.instance().clear()
    OmegaConf.set_readonly(cfg, False)
    with open_dict(cfg):
        del cfg["hydra"]
    try:
        OmegaConf.resolve(cfg)
    except Exception as e:
        raise UserError(f"invalid config: {_one_line(e)}") from None
    return cfg, run_dir, sweep_dir


def _explicit(overrides: list[str], key: str) -> bool:
    return any(o.split("=", 1)[0].lstrip("+~") == key for o in overrides)


# --------------------------------------------------------------------------- commands
def cmd_list(_args) -> int:
    from mipriv.experiments import EXPERIMENTS

    width = max(len(n) for n in EXPERIMENTS)
    for info in EXPERIMENTS.values():
        status = "" if info.implemented else f"  [not yet implemented: {info.planned_in}]"
        print(f"{info.name:<{width}}  {info.description}{status}")
    return 0


def _setup(experiment: str, overrides: list[str]):
    from mipriv.config import validate
    from mipriv.experiments import load_experiment

    module = load_experiment(experiment)
    cfg, run_dir, sweep_dir = compose_config(experiment, overrides)
    validate(cfg)
    env, algo = module.build(cfg)
    if cfg.train.get("init_from"):  # a bad source fails here, before a run directory is made
        from mipriv.runner import init_source

        init_source(cfg, algo)
    return module, cfg, env, algo, run_dir, sweep_dir


def cmd_run(args) -> int:
    from mipriv.errors import UserError
    from mipriv.runner import prepare_run_dir

    if args.experiment and "=" in args.experiment:  # `run --resume DIR key=value`: an override, not a name
        args.overrides = [args.experiment, *args.overrides]
        args.experiment = None
    if args.resume:
        return _resume(args)
    if args.epochs is not None:
        raise UserError(f"--epochs goes with --resume RUN_DIR (a new run takes train.epochs={args.epochs})")
    if args.experiment is None:
        raise UserError("run needs an experiment name (see `mipriv list`) or --resume RUN_DIR")
    module, cfg, env, algo, run_dir, _ = _setup(args.experiment, args.overrides)
    run_dir = prepare_run_dir(Path(run_dir), explicit=_explicit(args.overrides, "hydra.run.dir"))
    return _execute(module, cfg, env, algo, run_dir, args.overrides, resume_iteration=None)


def _resume(args) -> int:
    from omegaconf import OmegaConf

    from mipriv.checkpoint import checkpoint_iteration
    from mipriv.config import settings_added, typed_config, validate
    from mipriv.errors import UserError, warn
    from mipriv.experiments import load_experiment
    from mipriv.runner import RESULTS, results_table, run_state, time_limited

    run_dir = Path(args.resume)
    if not (run_dir / "config.yaml").is_file():
        raise UserError(f"--resume {run_dir}: not a run directory (no config.yaml)")
    if args.overrides:
        raise UserError("--resume takes no overrides: the run continues with its saved config.yaml")
    try:
        plain = OmegaConf.load(run_dir / "config.yaml")
        overrides = list(OmegaConf.load(run_dir / "overrides.yaml")) if (run_dir / "overrides.yaml").exists() else []
    except Exception as e:
        raise UserError(f"--resume {run_dir}: config.yaml cannot be read: {_one_line(e)}") from None
    cfg = typed_config(plain)
    if args.experiment and args.experiment != cfg.name:
        raise UserError(f"--resume {run_dir} is a {cfg.name!r} run, not {args.experiment!r}")
    added = settings_added(plain, cfg)
    if added:
        warn(f"{run_dir}/config.yaml predates {len(added)} setting(s), which take this version's defaults: "
             + ", ".join(added[:6]) + (f" (+{len(added) - 6} more)" if len(added) > 6 else ""))
    state = run_state(run_dir)
    if state == "completed" and time_limited(run_dir):
        state = "time_limited"  # stopped at train.time_limit_s: continue from its checkpoint
    if state == "running":
        raise UserError(f"--resume {run_dir}: the run is still going (its process is alive)")
    extend = args.epochs is not None
    if extend:
        cfg, overrides = _extend_epochs(run_dir, plain, overrides, args.epochs, state)
    elif state == "completed":
        print(f"[{cfg.name}] {run_dir} is already completed; nothing to resume", file=sys.stderr)
        import json

        print(results_table(json.loads((run_dir / RESULTS).read_text())))
        return 0
    module = load_experiment(cfg.name)
    validate(cfg)
    env, algo = module.build(cfg)
    iteration = checkpoint_iteration(run_dir)
    dependence = getattr(algo, "epochs_dependence", lambda: None)() if extend else None
    if dependence:
        warn(f"{dependence}: from iteration {iteration} this run follows the {cfg.train.epochs}-iteration "
             "schedule, so it differs from a fresh run of that length")
    where = f"from the checkpoint at iteration {iteration}" if iteration is not None else "from the start (no checkpoint yet)"
    print(f"[{module.NAME}] resuming {run_dir} {where}", file=sys.stderr)
    return _execute(module, cfg, env, algo, run_dir, overrides, resume_iteration=iteration)


def _extend_epochs(run_dir: Path, plain, overrides: list, epochs: int, state: str):
    """``run --resume DIR --epochs N``: train the run on to N iterations (train.epochs = N), a completed
    run too. Rewrites config.yaml / overrides.yaml (so a later plain --resume goes on to N) and keeps a
    completed run's results as results.itI.json (I = iterations trained). The continued run equals a
    fresh N-iteration run unless the algorithm's training depends on train.epochs (``epochs_dependence``)."""
    import shutil

    from omegaconf import OmegaConf

    from mipriv.checkpoint import checkpoint_iteration
    from mipriv.config import typed_config
    from mipriv.errors import UserError
    from mipriv.runner import RESULTS

    if epochs <= 0:
        raise UserError(f"--epochs must be > 0, got {epochs}")
    trained = checkpoint_iteration(run_dir)
    if trained is None:
        raise UserError(f"--resume {run_dir} --epochs: the run has no checkpoint to continue from")
    if epochs <= trained:
        raise UserError(f"--epochs {epochs} must be more than the {trained} iterations {run_dir} has trained")
    plain.train.epochs = epochs
    cfg = typed_config(plain)
    if state == "completed" and (run_dir / RESULTS).is_file():
        shutil.copyfile(run_dir / RESULTS, run_dir / f"results.it{trained}.json")
    overrides = [o for o in overrides if not str(o).startswith("train.epochs=")] + [f"train.epochs={epochs}"]
    OmegaConf.save(plain, run_dir / "config.yaml")
    OmegaConf.save(OmegaConf.create(overrides), run_dir / "overrides.yaml")
    print(f"[{cfg.name}] train.epochs {trained} -> {epochs} in {run_dir / 'config.yaml'}", file=sys.stderr)
    return cfg, overrides


def _execute(module, cfg, env, algo, run_dir: Path, overrides, resume_iteration) -> int:
    from mipriv.config import selected_arms
    from mipriv.runner import (
        RESULTS,
        MemberSpec,
        RunOutput,
        results_table,
        attach_final_update,
        attach_mi_caveats,
        mi_caveat_options,
        save_member_arrays,
        finish_status,
        summarize_arm,
        train_members,
        training_block,
        write_json_atomic,
    )

    arms = selected_arms(cfg)
    out = RunOutput(run_dir, cfg, overrides, env.horizon, module.NAME, resume_iteration=resume_iteration)
    print(f"[{module.NAME}] run directory: {run_dir}", file=sys.stderr)
    specs = [
        MemberSpec(label=label, seed=cfg.seed + k, lam=arm["lam"], eps=arm["eps"], out=out)
        for label, arm in arms.items()
        for k in range(cfg.seeds)
    ]
    try:
        timing = train_members(algo, cfg, specs, module.NAME)
        extra_arms, extra_arrays = {}, {}
        if hasattr(module, "extra_arms"):  # compared methods (baselines) of the experiment
            extra_arms, extra_arrays = module.extra_arms(cfg, env, out)
        ours = {label: summarize_arm([s for s in specs if s.label == label]) for label in arms}
        if hasattr(module, "arm_extras"):  # what the experiment measures afresh on its trained policies
            more, arrays = module.arm_extras(cfg, env, algo, specs)
            for label, extra in more.items():
                ours[label].update(extra)
            extra_arrays = {**extra_arrays, **arrays}
        save_member_arrays(run_dir, specs, extra_arrays)
        results = {
            "experiment": module.NAME,
            "arms": {**ours, **extra_arms},
            "paper": module.paper_block(cfg, list(arms)),
            "reference": module.reference(cfg),
            "training": training_block(timing),
        }
        # MI-PPO: did the update that ended training collapse the reported policy? (the table says)
        attach_final_update(results, run_dir / "metrics.csv", cfg.ppo.final_kl_warn)
        attach_mi_caveats(results, *mi_caveat_options(cfg))  # a full MI of 0 that measured nothing, few episodes
        write_json_atomic(run_dir / RESULTS, results)
        out.close()
        finish_status(out, timing, _timing_text(timing))
    except BaseException as e:
        out.close()
        interrupted = isinstance(e, KeyboardInterrupt)
        out.status("interrupted" if interrupted else "failed", out.iteration,
                   message="interrupted; resume with mipriv run --resume" if interrupted else f"{type(e).__name__}: {e}")
        raise
    print(results_table(results))
    if timing.get("time_limited"):
        print(f"[{module.NAME}] NOTE: trained {timing['iterations']} of {timing['epochs']} iterations "
              f"(train.time_limit_s); continue with: mipriv run --resume {run_dir}", file=sys.stderr)
    print(f"[{module.NAME}] {_timing_text(timing)}; outputs in {run_dir}", file=sys.stderr)
    return 0


def _timing_text(timing: dict) -> str:
    on = f" on {timing['devices']} devices" if timing.get("devices", 1) > 1 else ""
    return f"compile {timing['compile_s']:.1f}s, train {timing['train_s']:.1f}s, evaluate {timing['eval_s']:.1f}s{on}"


def _parse_floats(text: str, what: str) -> list[float]:
    from mipriv.errors import UserError

    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise UserError(f"{what} must be a comma-separated list of numbers, got {text!r}") from None
    if not values:
        raise UserError(f"{what} is empty")
    if any(v < 0 for v in values):
        raise UserError(f"{what} must be >= 0, got {text!r}")
    return values


def _parse_iterations(text: str, what: str) -> list[int]:
    from mipriv.errors import UserError

    items = [v.strip() for v in text.split(",")]
    if "" in items:
        raise UserError(f"{what} has an empty item in {text!r}; give iterations like 350,390,430")
    try:
        values = [int(v) for v in items]
    except ValueError:
        raise UserError(f"{what} must be an iteration or a comma-separated list of them, got {text!r}") from None
    if any(v < 0 for v in values):
        raise UserError(f"{what} must be >= 0, got {text!r}")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise UserError(f"{what} names iteration {', '.join(map(str, twice))} more than once")
    return values


def cmd_sweep(args) -> int:
    from mipriv.sweep import run_sweep

    # Hydra's spelling of a launcher choice selects ours (conf/launcher/*.yaml)
    args.overrides = [("launcher=" + o.split("=", 1)[1]) if o.startswith("hydra/launcher=") else o for o in args.overrides]
    return run_sweep(args, _setup, _parse_floats, _explicit)


def cmd_audit(args) -> int:
    from mipriv.audit import audit_command

    return audit_command(args)


def cmd_evaluate(args) -> int:
    from mipriv.evaluate import evaluate_command

    if args.at is not None:
        args.at = _parse_iterations(args.at, "--at")
    return evaluate_command(args)


def cmd_report(args) -> int:
    from mipriv.report import report_command

    return report_command(args)


def cmd_plot(args) -> int:
    from mipriv.plots import plot_command

    return plot_command(args.experiment, Path(args.runs))


# ------------------------------------------------------------------------------ main
def build_parser() -> _Parser:
    p = _Parser(prog="mipriv", description="Privacy-constrained RL via mutual-information regularised policy gradients.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    r = sub.add_parser("run", help="train an experiment's policies into one run directory")
    r.add_argument("experiment", nargs="?", default=None)
    r.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. seed=3 train.epochs=500 hydra.run.dir=PATH")
    r.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue an interrupted run from its last checkpoint (with its saved config)")
    r.add_argument("--epochs", type=int, default=None, metavar="N",
                   help="with --resume: train on to N iterations (train.epochs=N), a completed run too")
    r.set_defaults(func=cmd_run)
    s = sub.add_parser("sweep", help="sweep budgets eps (x seeds) as one vmapped program")
    s.add_argument("experiment")
    s.add_argument("--eps", default=None, help="comma-separated budgets, e.g. 0,0.05,0.2 (default: sweeps/EXP.yaml)")
    s.add_argument("--seeds", type=int, default=None, help="seeds per budget (default: sweeps/EXP.yaml)")
    s.add_argument("--force", action="store_true",
                   help="resume members still marked running (their process or cluster job is known to be gone)")
    s.add_argument("overrides", nargs="*", help="Hydra overrides; hydra.sweep.dir=PATH sets the sweep directory; "
                   "launcher=submitit_slurm (or hydra/launcher=submitit_slurm) runs members as cluster jobs")
    s.set_defaults(func=cmd_sweep)
    pl = sub.add_parser("plot", help="regenerate an experiment's paper figures from saved runs")
    pl.add_argument("experiment", nargs="?", default=None)
    pl.add_argument("--runs", default="outputs", help="a run directory or a folder of runs (default: outputs)")
    pl.set_defaults(func=cmd_plot)
    au = sub.add_parser("audit", help="measure a run's leakage afresh with independent estimators")
    au.add_argument("run_dir")
    au.add_argument("--threat", default="a_t", help="a_t | a_1:t | tau_a | tau_a,tau_x (default a_t)")
    au.add_argument("--n", type=int, default=20000, help="fresh evaluation episodes per policy")
    au.add_argument("--seed", type=int, default=12345, help="seed of the fresh rollouts")
    au.set_defaults(func=cmd_audit)
    ev = sub.add_parser("evaluate", help="evaluate a completed run's (or sweep's) saved policies again with the current code")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int, default=None, help="evaluation episodes per policy (default: the run's eval.episodes)")
    ev.add_argument("--at", default=None, metavar="ITERATION[,ITERATION...]",
                    help="evaluate the policy snapshot the run kept at this checkpoint instead (into --out); "
                         "a comma-separated list evaluates several in one program")
    ev.add_argument("--out", default=None, metavar="DIR",
                    help="with --at: where its evaluation goes (default RUN/snapshots/at-ITERATION); "
                         "with a list, the folder of their at-ITERATION directories")
    ev.set_defaults(func=cmd_evaluate)
    rp = sub.add_parser("report", help="paper results beside ours, with verdicts, into RUNS/report.md")
    rp.add_argument("--runs", default="outputs", help="folder of runs (default: outputs)")
    rp.set_defaults(func=cmd_report)
    ls = sub.add_parser("list", help="list the experiments")
    ls.set_defaults(func=cmd_list)
    return p


def _sigterm_as_interrupt() -> None:
    """SIGTERM ends a run like Ctrl-C: status 'interrupted', logs closed, resumable."""
    import signal
    import threading

    def handler(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def main(argv: list[str] | None = None) -> int:
    from mipriv.errors import RunFailure, UserError

    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    _sigterm_as_interrupt()
    try:
        args, extra = parser.parse_known_args(argv)
        if args.command is None:
            parser.print_help()
            return USAGE_ERROR
        # overrides may come after options (mipriv sweep vpn --eps 0,0.1 seed=3)
        flags = [e for e in extra if e.startswith("-")]
        if flags or (extra and not hasattr(args, "overrides")):
            return _fail(f"unrecognized arguments: {' '.join(flags or extra)}")
        if extra:
            args.overrides = list(args.overrides) + extra
        return args.func(args)
    except _ArgError as e:
        return _fail(str(e))
    except UserError as e:
        return _fail(str(e))
    except RunFailure as e:
        return _fail(f"run failed: {e}", 1)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    except Exception as e:  # never a raw traceback from deep inside JAX
        if os.environ.get("MIPRIV_DEBUG"):
            raise
        return _fail(internal_error_message(e), 1)


def internal_error_message(e: Exception) -> str:
    """The one line for an unexpected exception; an XLA out-of-memory error says what to shrink."""
    from mipriv.errors import OUT_OF_MEMORY_HINT, is_out_of_memory

    first = str(e).splitlines()[0] if str(e) else ""
    if is_out_of_memory(e):
        return f"out of memory: {first or type(e).__name__} ({OUT_OF_MEMORY_HINT}; set MIPRIV_DEBUG=1 for the traceback)"
    return f"internal error: {type(e).__name__}: {first} (set MIPRIV_DEBUG=1 for the traceback)"


if __name__ == "__main__":
    raise SystemExit(main())
