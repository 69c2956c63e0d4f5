"""``mipriv evaluate RUN``: evaluate a completed run's saved policies again with the current code.

For when the evaluation itself changes after training (e.g. a better full-trajectory MI
estimator): loads ``params.npz`` of the run (or of every member of a sweep directory), runs the
algorithm's ``evaluate`` under ``vmap`` with the same evaluation keys as training used (same
episodes where the environment code is unchanged), and rewrites ``results.json`` and
``evaluation.npz``. The numbers it replaces are kept in ``results.json["reevaluation"]
["previous"]``; training metrics, checkpoints and parameters are untouched. A sweep's
``summary.csv`` / ``summary.md`` are rebuilt from its members.

``mipriv evaluate RUN --at ITERATION`` evaluates the policy snapshot the run kept at that checkpoint
(``snapshot_policies``) instead, into a run directory of its own (default
``RUN/snapshots/at-ITERATION``; RUN is untouched): for a run whose last updates spoiled the final
policy (results.json ``"final_update"`` warns of that). Its results.json says so under
``"snapshot"``, beside the final policy's numbers; plots and reports skip such directories.
``--at I,J,...`` evaluates several snapshots in one compiled, vmapped program (each with the keys
``--at I`` alone would use), each into ``RUN/snapshots/at-I`` (with ``--out DIR``: ``DIR/at-I``),
and ends with a table of their reward and MI.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from omegaconf import OmegaConf

from mipriv.errors import UserError, warn

PREVIOUS_KEYS = ("reward_mean", "reward_std", "mi_mean", "mi_per_t", "mi_per_t_training_predictor")
NOT_KEPT = {"per_seed", "mi_per_t_training_predictor", "mi_unmeasured_seeds", "eval_episodes"}  # read afresh or not at all, never kept from before


def _run_dirs(path: Path) -> tuple[list[Path], bool]:
    """(run directories to evaluate, whether PATH is a sweep directory)."""
    from mipriv.sweep import SWEEP_MARKER

    if (path / SWEEP_MARKER).is_file():
        members = sorted(d for d in path.iterdir() if d.is_dir() and (d / "results.json").is_file())
        if not members:
            raise UserError(f"sweep directory {path} has no completed members")
        return members, True
    if not (path / "results.json").is_file():
        raise UserError(f"{path} is neither a completed run (no results.json) nor a sweep directory")
    return [path], False


def reevaluate(path: Path, episodes: int | None = None) -> list[Path]:
    """Re-evaluate every policy of the run / sweep at PATH (one compiled, vmapped program)."""
    path = Path(path)
    run_dirs, is_sweep = _run_dirs(path)
    return reevaluate_runs(run_dirs, episodes, source=str(path), sweep=path if is_sweep else None)


def reevaluate_runs(run_dirs: list[Path], episodes: int | None, source: str, sweep: Path | None = None) -> list[Path]:
    """Re-evaluate every policy of ``run_dirs`` (completed runs of one config) in one compiled, vmapped
    program, each with the evaluation key of its seed; ``source`` names them in the progress line.
    With ``sweep`` (their sweep directory) their warnings go to stderr and its summary is rebuilt."""
    from mipriv.audit import load_params_group, load_policies
    from mipriv.config import typed_config, validate
    from mipriv.experiments import load_experiment
    from mipriv.runner import (RESULTS, MemberSpec, _take, attach_final_update, attach_mi_caveats, evaluate_members, mi_caveat_options,
                               run_state, save_member_arrays, summarize_arm, write_json_atomic)

    for d in run_dirs:
        if run_state(d) != "completed":
            raise UserError(f"{d} is not completed (status {run_state(d)}); finish or resume it first")
    cfg = typed_config(OmegaConf.load(run_dirs[0] / "config.yaml"))
    validate(cfg)
    module = load_experiment(cfg.name)
    env, algo = module.build(cfg)
    n = int(episodes or cfg.eval.episodes)
    keep = int(cfg.eval.log_episodes)
    if n < 2:
        raise UserError(f"--episodes must be >= 2, got {n}")
    # (run dir, label, seed) of every policy, and its parameters
    entries, params, predictors = [], [], []
    for d in run_dirs:
        policies = load_policies(d)
        critics = load_params_group(d, "critic")
        trained = load_params_group(d, "predictor")  # the training predictor (runs since session 35)
        for (label, seed), p in sorted(policies.items()):
            entries.append((d, label, seed, critics.get((label, seed), {})))
            params.append(p)
            predictors.append(trained.get((label, seed)))
    inputs = params
    if all(q is not None for q in predictors):  # then also the training predictor's reading (one program: all or none)
        inputs = [{**p, "predictor": q} for p, q in zip(params, predictors)]
    elif any(q is not None for q in predictors):
        warn("some of these policies come without a training predictor (a params.npz or snapshot from before "
             "session 35): none gets the training predictor's reading this time")
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *inputs)
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(seed), 2**31 - 1) for _, _, seed, _ in entries])
    print(f"[{cfg.name}] evaluating {len(entries)} saved polic{'y' if len(entries) == 1 else 'ies'} "
          f"({n} episodes each) from {source}", file=sys.stderr)
    t0 = time.time()
    evaluation = jax.device_get(jax.jit(evaluate_members(lambda p, k: algo.evaluate(p, k, n, keep), getattr(algo, "eval_chunk", 0)))(stacked, keys))
    print(f"[{cfg.name}] evaluated in {time.time() - t0:.1f}s", file=sys.stderr)

    written = []
    for d in run_dirs:
        results = json.loads((d / RESULTS).read_text())
        specs = []
        for i, (dd, label, seed, critic) in enumerate(entries):
            if dd != d:
                continue
            ev = _take(evaluation, i)
            if hasattr(algo, "finish_evaluation"):
                ev = algo.finish_evaluation(ev)
            old = results["arms"][label]
            lam_final = next((r["lam_final"] for r in old.get("per_seed", []) if r["seed"] == seed), old.get("lam_final"))
            spec = MemberSpec(label=label, seed=seed, lam=old.get("lam"), eps=old.get("eps"), out=None)
            spec.result = {"evaluation": ev, "method": old.get("method"), "mi_quantity": old.get("mi_quantity"),
                           "lam_final": lam_final, "params": {"policy": params[i], "critic": critic,
                                                     **({"predictor": predictors[i]} if predictors[i] is not None else {})}}
            specs.append(spec)
        more, arrays = module.arm_extras(cfg, env, algo, specs) if hasattr(module, "arm_extras") else ({}, {})
        previous = {}
        for label in dict.fromkeys(s.label for s in specs):
            old = results["arms"][label]
            previous[label] = {k: old[k] for k in PREVIOUS_KEYS if k in old}
            previous[label]["estimator"] = old.get("sampled", {}).get("estimator")
            new = summarize_arm([s for s in specs if s.label == label])
            new.update(more.get(label, {}))  # what the experiment measures afresh on its trained policies
            stale = sorted(set(old) - set(new) - NOT_KEPT)
            results["arms"][label] = {**{k: old[k] for k in stale}, **new}
            if stale:
                previous[label]["kept_from_training_evaluation"] = stale
        earlier = results.get("reevaluation", {}).get("previous")
        results["reevaluation"] = {"when": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "episodes": n,
                                   "previous": earlier or previous}
        # its warnings quote the new evaluated reward (a stale block goes where none can be made); a
        # single run's come under the table evaluate_command prints, a sweep's (no table) on stderr
        warnings = attach_final_update(results, d / "metrics.csv", cfg.ppo.final_kl_warn)
        warnings += attach_mi_caveats(results, *mi_caveat_options(cfg))
        for text in warnings if sweep else []:
            warn(f"{d.name}: {text}")
        save_member_arrays(d, specs, arrays)
        write_json_atomic(d / RESULTS, results)
        written.append(d)
    if sweep:
        _rebuild_sweep_summary(sweep, run_dirs, cfg.name, getattr(algo, "MI_QUANTITY", "mean I(a_t;u_t)"))
    return written


def _rebuild_sweep_summary(root: Path, members: list[Path], name: str, quantity: str) -> None:
    import csv

    from mipriv.sweep import _member_row, summary_table

    rows = []
    for d in members:
        res = json.loads((d / "results.json").read_text())
        for label, arm in res["arms"].items():
            rows.append(_member_row(arm, float(res["sweep"]["eps"]), int(res["sweep"]["seed"]), d.name))
    rows.sort(key=lambda r: (r["eps"], r["seed"]))
    with open(root / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    timing = {"compile_s": 0.0, "train_s": 0.0, "eval_s": 0.0}
    table = summary_table(rows, name, timing, quantity).rsplit("\n\nthis invocation", 1)[0]
    (root / "summary.md").write_text(table + "\n\n(re-evaluated with `mipriv evaluate`)\n")
    print(table)


def _snapshot_run_dir(run_dir: Path, iteration: int, out: Path) -> dict:
    """Lay out ``out`` as a completed run of the snapshot: the source's config, its metrics.csv rows
    before ``iteration``, the snapshot's parameters as params.npz, and its results.json with lambda
    and the training length of the snapshot (the evaluation numbers are then replaced). Returns the
    "snapshot" block."""
    import csv

    from mipriv.runner import RESULTS, STATUS, snapshot_path, write_json_atomic

    source = snapshot_path(run_dir, iteration)
    try:
        with np.load(source, allow_pickle=False) as data:
            params = {k: data[k] for k in data.files if k.split("::", 2)[2].startswith(("policy/", "critic/", "predictor/"))}
            lam = {tuple(k.split("::", 2)[:2]): data[k].tolist() for k in data.files if k.endswith("::lam")}
    except Exception as e:
        raise UserError(f"policy snapshot {source} cannot be read ({type(e).__name__})") from None
    out.mkdir(parents=True, exist_ok=True)
    for name in ("config.yaml", "overrides.yaml"):
        if (run_dir / name).is_file():
            shutil.copyfile(run_dir / name, out / name)
    with open(run_dir / "metrics.csv", newline="") as f_in, open(out / "metrics.csv", "w", newline="") as f_out:
        reader = csv.reader(f_in)
        header = next(reader)
        at = header.index("iteration")
        writer = csv.writer(f_out)
        writer.writerow(header)
        for row in reader:
            try:
                if int(row[at]) < iteration:
                    writer.writerow(row)
            except (IndexError, ValueError):
                break  # a torn last line
    np.savez(out / "params.npz", **params)
    results = json.loads((run_dir / RESULTS).read_text())
    final_iteration = results.get("training", {}).get("iterations")
    for key in ("reevaluation", "final_update", "snapshot"):
        results.pop(key, None)
    # arms the snapshot holds no policy of (a baseline, a sub-run's arms) are left out, not shown
    # with the final policy's numbers
    held = {label for label, _ in lam}
    left_out = sorted(set(results["arms"]) - held)
    results["arms"] = {label: arm for label, arm in results["arms"].items() if label in held}
    left_out += [f"{label} seed {row['seed']}" for label, arm in results["arms"].items()
                 for row in arm.get("per_seed", []) if (label, str(row["seed"])) not in lam]
    if not results["arms"]:
        raise UserError(f"policy snapshot {source} holds none of the run's arms")
    for label, arm in results["arms"].items():
        for row in arm.get("per_seed", []):
            row["lam_final"] = lam.get((label, str(row["seed"])), row.get("lam_final"))
    if "training" in results:
        results["training"] = {**results["training"], "iterations": iteration, "stopped_by": "snapshot"}
    block = {"source": str(run_dir.resolve()), "iteration": iteration, "final_iteration": final_iteration,
             "file": str(source.resolve()), **({"left_out": left_out} if left_out else {})}
    results["snapshot"] = block
    write_json_atomic(out / RESULTS, results)
    status = json.loads((run_dir / STATUS).read_text())
    write_json_atomic(out / STATUS, {**status, "iteration": iteration, "time_limited": False,
                                     "message": f"policy snapshot of {run_dir} at iteration {iteration}"})
    return block


def evaluate_snapshots(run_dir: Path, iterations: list[int], out: Path | None = None,
                       episodes: int | None = None) -> list[Path]:
    """Evaluate the policy snapshots RUN kept at ``iterations`` in one program, each into a directory
    of its own (see the module docstring); returns them in the order of ``iterations``."""
    from mipriv.runner import RESULTS, SNAPSHOTS, run_state, snapshot_iterations, write_json_atomic
    from mipriv.sweep import SWEEP_MARKER

    run_dir = Path(run_dir)
    if (run_dir / SWEEP_MARKER).is_file():
        raise UserError(f"--at evaluates one run: name a member directory of the sweep {run_dir}")
    if not (run_dir / RESULTS).is_file() or not (run_dir / "metrics.csv").is_file():
        raise UserError(f"{run_dir} is not a completed run (no results.json or metrics.csv)")
    if run_state(run_dir) != "completed":
        raise UserError(f"{run_dir} is not completed (status {run_state(run_dir)}); finish or resume it first")
    source = json.loads((run_dir / RESULTS).read_text())
    if source.get("snapshot"):
        raise UserError(f"{run_dir} is itself a snapshot's evaluation; name the run it came from")
    have = snapshot_iterations(run_dir)
    missing = [i for i in iterations if i not in have]
    if missing:
        kept = ", ".join(map(str, have)) if have else (
            "none (they are written at each checkpoint by runs with snapshot_policies=true)")
        at = f"iteration{'s' * (len(missing) > 1)} {', '.join(map(str, missing))}"
        raise UserError(f"{run_dir} has no policy snapshot at {at}; it has: {kept}")
    if out is None:
        outs = [run_dir / SNAPSHOTS / f"at-{i}" for i in iterations]
    elif len(iterations) == 1:
        outs = [Path(out)]
    else:  # several: --out is the folder of their at-ITERATION directories
        outs = [Path(out) / f"at-{i}" for i in iterations]
    outs = [o.resolve() for o in outs]
    for o in outs:
        _check_snapshot_out(o, run_dir)
    # the final policy's numbers it is compared with came from this many episodes (by default the same)
    final_episodes = source.get("reevaluation", {}).get("episodes") or OmegaConf.load(run_dir / "config.yaml").eval.episodes
    episodes = episodes or final_episodes
    if int(episodes) != int(final_episodes):
        what = "the snapshot is" if len(iterations) == 1 else "the snapshots are"
        warn(f"{what} evaluated on {episodes} episodes, the final policy's numbers came from {final_episodes}")
    # each built beside its place and moved there whole: an interrupted evaluation leaves no half-made run,
    # nor a folder it made for them (a new --out DIR)
    made = list(dict.fromkeys(d for o in outs for d in (o.parent, *o.parent.parents) if not d.exists()))
    tmps = []
    try:
        blocks = []
        for i, o in zip(iterations, outs):
            o.parent.mkdir(parents=True, exist_ok=True)
            tmps.append(Path(tempfile.mkdtemp(dir=o.parent, prefix=f".{o.name}.")))
            blocks.append(_snapshot_run_dir(run_dir, i, tmps[-1]))
        which = (f"snapshot at iteration {iterations[0]}" if len(iterations) == 1
                 else f"snapshots at iterations {', '.join(map(str, iterations))}")
        reevaluate_runs(tmps, episodes, source=f"{run_dir}'s {which}")
        for tmp, block in zip(tmps, blocks):
            results = json.loads((tmp / RESULTS).read_text())
            # what reevaluate kept as "previous" is the source run's numbers for its final policy
            done = results.pop("reevaluation")
            block["final_policy"], block["episodes"] = done["previous"], done["episodes"]
            block["final_episodes"] = int(final_episodes)
            results["snapshot"] = block
            write_json_atomic(tmp / RESULTS, results)
    except BaseException:
        for tmp in tmps:
            shutil.rmtree(tmp, ignore_errors=True)
        for d in made:  # deepest first
            try:
                d.rmdir()
            except OSError:
                pass
        raise
    for tmp, o in zip(tmps, outs):
        if o.exists():
            shutil.rmtree(o)  # an earlier evaluation of this run's snapshot (_check_snapshot_out)
        os.replace(tmp, o)
    return outs


def _check_snapshot_out(out: Path, run_dir: Path) -> None:
    """A one-line error unless ``out`` is new, empty, or an earlier evaluation of ``run_dir``'s
    snapshots, and is not where a sweep (its members) or a run (audit's sub-runs) would take it
    for one of its own."""
    from mipriv.runner import RESULTS, SNAPSHOTS
    from mipriv.sweep import SWEEP_MARKER

    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; give a new or empty directory")
    if out.is_dir() and any(out.iterdir()):
        try:
            earlier = json.loads((out / RESULTS).read_text()).get("snapshot") or {}
        except (OSError, ValueError):
            earlier = {}
        ours = Path(earlier.get("source", "")).resolve() == run_dir.resolve() or out.parent == (run_dir / SNAPSHOTS).resolve()
        if not earlier or not ours:  # (a run moved since, or named by another relative path: its own snapshots/)
            raise UserError(f"--out {out} is not empty and is not an earlier evaluation of {run_dir}'s snapshots; "
                            "give a new or empty directory")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise UserError(f"--out {out}: {parent} is a file; give a new or empty directory")
    if (parent / SWEEP_MARKER).is_file():
        raise UserError(f"--out {out} is inside the sweep directory {parent}, where it would count as a member")
    if (parent / RESULTS).is_file() or (parent / "config.yaml").is_file():
        raise UserError(f"--out {out} is inside the run {parent}, where it would count as a sub-run "
                        f"(the default is {run_dir / SNAPSHOTS}/at-ITERATION)")


def snapshot_comparison(results: dict) -> str:
    """Lines comparing a snapshot's evaluated numbers with the final policy's, per arm."""
    s = results["snapshot"]
    lines = [f"policy snapshot at iteration {s['iteration']} of {s['source']} "
             f"(its final policy: iteration {s['final_iteration']})"]
    for label, arm in results["arms"].items():
        final = s.get("final_policy", {}).get(label, {})
        def pair(key):
            a, b = arm.get(key), final.get(key)
            return f"{a:.4g}" if b is None else f"{a:.4g} (final {b:.4g})"
        lines.append(f"  {label}: reward {pair('reward_mean')}, MI {pair('mi_mean')}")
    return "\n".join(lines)


def snapshots_table(snapshots: list[dict]) -> str:
    """Reward and MI of each evaluated snapshot (results.json of each) per arm, their mean ± sample
    standard deviation over the snapshots (two or more), then the final policy's: how noisy the last
    checkpoints are."""
    def cells(arm):
        return ["-" if arm.get(k) is None else f"{arm[k]:.{d}f}" for k, d in (("reward_mean", 2), ("mi_mean", 4))]

    rows = [["iteration", "arm", "reward", "MI"]]
    rows += [[str(r["snapshot"]["iteration"]), label, *cells(arm)] for r in snapshots for label, arm in r["arms"].items()]
    for label in dict.fromkeys(label for r in snapshots for label in r["arms"]):
        values = np.array([[r["arms"][label].get(k, np.nan) for k in ("reward_mean", "mi_mean")]
                           for r in snapshots if label in r["arms"]], dtype=float)
        if len(values) > 1:
            m, sd = np.nanmean(values, 0), np.nanstd(values, 0, ddof=1)  # sd: the sample standard deviation
            rows.append([f"mean of {len(values)}", label, f"{m[0]:.2f} ± {sd[0]:.2f}", f"{m[1]:.4f} ± {sd[1]:.4f}"])
    last = snapshots[-1]["snapshot"]
    rows += [[f"{last['final_iteration']} (final)", label, *cells(arm)] for label, arm in last.get("final_policy", {}).items()]
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    return "\n".join(" | ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows)


def evaluate_command(args) -> int:
    from mipriv.runner import results_table
    from mipriv.sweep import SWEEP_MARKER

    if args.at is not None:  # a list of iterations (cli._parse_iterations)
        outs = evaluate_snapshots(Path(args.run_dir), args.at, args.out, args.episodes)
        snapshots = [json.loads((out / "results.json").read_text()) for out in outs]
        for results in snapshots:
            print(results_table(results))
            print(snapshot_comparison(results))
        print(snapshots_table(snapshots))
        for out in outs:
            print(f"[evaluate] wrote the snapshot's evaluation to {out} ({args.run_dir} untouched)", file=sys.stderr)
        return 0
    if args.out is not None:
        raise UserError("--out goes with --at ITERATION (plain `mipriv evaluate` rewrites the run in place)")
    written = reevaluate(Path(args.run_dir), args.episodes)
    if not (Path(args.run_dir) / SWEEP_MARKER).is_file():  # a sweep's warnings went to stderr
        print(results_table(json.loads((written[0] / "results.json").read_text())))
    print(f"[evaluate] rewrote results.json and evaluation.npz of {len(written)} run(s) under {args.run_dir}",
          file=sys.stderr)
    return 0
