"""One robotics run's training curve: its metrics.csv per iteration as ``curve.json`` (the file kept
beside each run under ``benchmarks/cpu_runs/``), and a table of what it did over windows of iterations.

    python benchmarks/run_curve.py RUN_DIR [--arm NAME] [--seed S] [--out curve.json] [--windows 0:100,100:200]
                                   [--spikes 0.5]

RUN_DIR may also be a stored run (``benchmarks/cpu_runs/...``) that keeps only curve.json: its table is
printed from that.

The table's columns, per window of iterations [a, b):
  return        mean training return (``return``)
  mi_batch      mean truncated k-step MI of the training predictor (what the PID holds under eps)
  lam_end       lambda at the window's last iteration
  entropy       mean policy entropy (``entropy``): a policy hiding u by noisier actions reads higher than its
                blind reference (sessions 56-59)
  kl_med/max    median / max ``approx_kl`` (the k3 estimate of KL(behaviour || new), mipriv.algorithms.mi_ppo)
  kl_stops      iterations in which ``ppo.target_kl`` stopped the gradient steps early
  mig_med/max   median / max raw norm of d I / d phi (``mi_grad_norm``; 0 on iterations without an unroll
                are left out)
  over_clip     iterations whose raw MI-gradient norm exceeded ``mi.max_grad_norm`` (read from the
                run's config.yaml; '-' when the run had no clip of its own)
  cos_mean      mean cosine between each unroll's two half-batch MI gradients (``mi_grad_cos``, logged with
                ``mi.grad_halves``: the gradient's signal against its noise, 0 for pure noise; iterations with a dropped
                unroll left out; '-' without it)

``--spikes KL`` adds the iterations whose approx_kl exceeded KL, each with its raw MI-gradient norm and
that norm's percentile among the run's iterations with an unroll, lambda and the total gradient norm;
and the Spearman rank correlation of approx_kl with the MI-gradient norm and with the total gradient
norm over those iterations (after the first 20): whether the policy's big moves come with big held MI
gradients (``mi.hold`` applies one unroll's gradient at every step of an iteration).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from mipriv.loggers import grad_cos_readings, read_metric_rows

# metrics.csv columns kept in curve.json, in this order (those the run logged)
CURVE_KEYS = ("iteration", "return", "entropy", "grad_norm", "lam", "mi_batch", "mi_grad_norm", "mi_dropped",
              "loss_predictor", "approx_kl", "kl_stopped_steps", "mi_grad_cos")


class CurveError(Exception):
    """A run whose curve cannot be read (one line for the user)."""


def load_stored_curve(run_dir: Path, arm: str | None, seed: int | None) -> tuple[list[dict], None, None]:
    """A stored run's ``curve.json`` (one member's rows, as :func:`load_curve` writes them; the runs under
    ``benchmarks/cpu_runs/`` keep it instead of metrics.csv). Its member is not recorded in it, so
    ``--arm`` / ``--seed`` are refused rather than silently ignored, and the member comes back as (None, None)."""
    if arm is not None or seed is not None:
        raise CurveError(f"{run_dir} has only a stored curve.json (one member): leave out --arm / --seed")
    try:
        curve = json.loads((Path(run_dir) / "curve.json").read_text())
    except ValueError as e:
        raise CurveError(f"{run_dir}/curve.json is not valid JSON ({e})") from None
    if not isinstance(curve, list) or not curve or not all(isinstance(r, dict) and "iteration" in r for r in curve):
        raise CurveError(f"{run_dir}/curve.json is not a list of rows with an 'iteration'")
    return sorted(curve, key=lambda r: r["iteration"]), None, None


def load_curve(run_dir: Path, arm: str | None = None, seed: int | None = None) -> tuple[list[dict], str | None, int | None]:
    """The rows of one (arm, seed) of ``run_dir/metrics.csv`` with :data:`CURVE_KEYS`, by iteration
    (a run directory with only a stored ``curve.json``: that one, :func:`load_stored_curve`).
    ``arm`` / ``seed`` may be left out when the run has only one."""
    run_dir = Path(run_dir)
    if not (run_dir / "metrics.csv").exists() and (run_dir / "curve.json").exists():
        return load_stored_curve(run_dir, arm, seed)
    rows = read_metric_rows(run_dir / "metrics.csv")
    if not rows:
        raise CurveError(f"{run_dir}/metrics.csv is missing or empty")
    members = sorted({(r["arm"], r["seed"]) for r in rows})
    pick = [m for m in members if (arm is None or m[0] == arm) and (seed is None or m[1] == seed)]
    if len(pick) != 1:
        have = ", ".join(f"{a} seed {s}" for a, s in members)
        what = "no member matches" if not pick else "several members match"
        raise CurveError(f"{what} --arm {arm} --seed {seed} in {run_dir} (it has: {have})")
    arm, seed = pick[0]
    by_it = {}
    for r in rows:  # a resumed run may repeat iterations: the last row of each wins
        if (r["arm"], r["seed"]) == (arm, seed):
            by_it[r["iteration"]] = {k: float(r[k]) for k in CURVE_KEYS if k in r}
    return [by_it[i] for i in sorted(by_it)], arm, seed


def run_mi_clip(run_dir: Path) -> float | None:
    """``mi.max_grad_norm`` of the run's config.yaml (None: no clip of its own, or no config)."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        return None
    from omegaconf import OmegaConf

    clip = OmegaConf.select(OmegaConf.load(path), "mi.max_grad_norm", default=None)
    return None if clip is None else float(clip)


def parse_windows(text: str | None, n_iterations: int) -> list[tuple[int, int]]:
    """'0:100,100:200' -> [(0, 100), (100, 200)]; None -> thirds of the run (fewer for a run of under
    three iterations: equal edges are merged, so each window holds at least one iteration)."""
    if text is None:
        edges = sorted({round(n_iterations * f / 3) for f in range(4)})
        return list(zip(edges, edges[1:]))
    windows = []
    for part in text.split(","):
        try:
            a, b = (int(x) for x in part.split(":"))
        except ValueError:
            raise CurveError(f"--windows wants A:B[,A:B...] with integers, got {part!r}") from None
        if not 0 <= a < b:
            raise CurveError(f"--windows: {part!r} is not a window of iterations (need 0 <= A < B)")
        windows.append((a, b))
    return windows


def summarize(curve: list[dict], windows: list[tuple[int, int]], mi_clip: float | None) -> list[dict]:
    """One row per window of iterations [a, b) (the columns of this module's docstring); None where the
    run logged nothing for a column (e.g. approx_kl before it existed)."""

    def col(rows, key):
        return [r[key] for r in rows if key in r]

    out = []
    for a, b in windows:
        rows = [r for r in curve if a <= r["iteration"] < b]
        kl, ret, mi = col(rows, "approx_kl"), col(rows, "return"), col(rows, "mi_batch")
        mig = [g for g in col(rows, "mi_grad_norm") if g > 0]
        stops = col(rows, "kl_stopped_steps")
        cos = grad_cos_readings(rows)  # a dropped unroll's 0 left out
        out.append({
            "iterations": f"{a}-{b}", "n": len(rows),
            "return": statistics.fmean(ret) if ret else None,
            "mi_batch": statistics.fmean(mi) if mi else None,
            "lam_end": rows[-1].get("lam") if rows else None,
            "entropy": statistics.fmean(ent) if (ent := col(rows, "entropy")) else None,
            "kl_med": statistics.median(kl) if kl else None, "kl_max": max(kl) if kl else None,
            "kl_stops": sum(s > 0 for s in stops) if stops else None,
            "mig_med": statistics.median(mig) if mig else None, "mig_max": max(mig) if mig else None,
            "over_clip": None if mi_clip is None else sum(g > mi_clip for g in mig),
            "cos_mean": statistics.fmean(cos) if cos else None,
        })
    return out


def _ranks(values: list[float]) -> list[float]:
    """Ranks 1..n, ties given their mean rank."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    ranks = [0.0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def spearman(x: list[float], y: list[float]) -> float | None:
    """Spearman's rank correlation of x and y (None for fewer than 3 pairs or a constant side)."""
    if len(x) < 3:
        return None
    rx, ry = _ranks(x), _ranks(y)
    mx, my = statistics.fmean(rx), statistics.fmean(ry)
    sxy = sum((a - mx) * (b - my) for a, b in zip(rx, ry))
    sxx, syy = sum((a - mx) ** 2 for a in rx), sum((b - my) ** 2 for b in ry)
    return None if sxx == 0 or syy == 0 else sxy / (sxx * syy) ** 0.5


def kl_spikes(curve: list[dict], threshold: float, skip: int = 20) -> dict:
    """The iterations whose approx_kl exceeded ``threshold`` and how they relate to the MI gradient
    (see the module docstring): {"spikes": [...], "rho_mi_grad", "rho_grad", "n", "mig_median"}."""
    rows = [r for r in curve if "approx_kl" in r and r.get("mi_grad_norm", 0) > 0]
    mig = [r["mi_grad_norm"] for r in rows]
    spikes = []
    for r in rows:
        if r["approx_kl"] > threshold:
            spikes.append({"iteration": int(r["iteration"]), "approx_kl": r["approx_kl"], "mi_grad_norm": r["mi_grad_norm"],
                           "mig_pct": 100.0 * sum(g < r["mi_grad_norm"] for g in mig) / len(mig),
                           "lam": r.get("lam"), "grad_norm": r.get("grad_norm")})
    late = [r for r in rows if r["iteration"] >= skip]
    kl = [r["approx_kl"] for r in late]
    return {"spikes": spikes, "n": len(late), "mig_median": statistics.median(mig) if mig else None,
            "rho_mi_grad": spearman(kl, [r["mi_grad_norm"] for r in late]),
            "rho_grad": spearman(kl, [r["grad_norm"] for r in late]) if all("grad_norm" in r for r in late) else None}


def format_spikes(report: dict, threshold: float) -> str:
    def num(v, fmt=".3g"):
        return "-" if v is None else format(v, fmt)

    lines = [f"approx_kl > {threshold:g}: {len(report['spikes'])} iteration(s); MI-gradient norm median "
             f"{num(report['mig_median'])}; Spearman rho(approx_kl, MI-gradient norm) {num(report['rho_mi_grad'], '.2f')}, "
             f"rho(approx_kl, gradient norm) {num(report['rho_grad'], '.2f')} over {report['n']} iterations"]
    if report["spikes"]:
        lines += ["| iteration | approx_kl | mi_grad_norm | its percentile | lam | grad_norm |", "|---|---|---|---|---|---|"]
        lines += [f"| {s['iteration']} | {s['approx_kl']:.3g} | {s['mi_grad_norm']:.3g} | {s['mig_pct']:.0f} | "
                  f"{num(s['lam'])} | {num(s['grad_norm'])} |" for s in report["spikes"]]
    return "\n".join(lines)


def format_table(summary: list[dict]) -> str:
    cols = ["iterations", "n", "return", "mi_batch", "lam_end", "entropy", "kl_med", "kl_max", "kl_stops", "mig_med",
            "mig_max", "over_clip", "cos_mean"]

    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(row[c]) for c in cols) + " |" for row in summary]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--arm", default=None, help="the arm to read (default: the run's only one)")
    ap.add_argument("--seed", type=int, default=None, help="the seed to read (default: the run's only one)")
    ap.add_argument("--out", type=Path, default=None, help="write the per-iteration curve here (curve.json)")
    ap.add_argument("--windows", default=None, help="iteration windows A:B,... (default: thirds of the run)")
    ap.add_argument("--spikes", type=float, default=None, metavar="KL",
                    help="also list the iterations with approx_kl > KL beside their MI-gradient norm")
    args = ap.parse_args(argv)
    try:
        if args.spikes is not None and not args.spikes > 0:
            raise CurveError(f"--spikes must be > 0, got {args.spikes}")
        curve, arm, seed = load_curve(args.run, args.arm, args.seed)
        summary = summarize(curve, parse_windows(args.windows, int(curve[-1]["iteration"]) + 1), run_mi_clip(args.run))
    except CurveError as e:
        sys.exit(f"run_curve: {e}")
    member = "its stored curve.json" if arm is None else f"arm {arm}, seed {seed}"
    print(f"{args.run}: {member}, {len(curve)} iterations")
    print(format_table(summary))
    if args.spikes is not None:
        print(format_spikes(kl_spikes(curve, args.spikes), args.spikes))
    if args.out is not None:
        args.out.write_text(json.dumps(curve))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
