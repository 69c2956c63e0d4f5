"""``mipriv report``: one table of the paper's results, ours beside them, with a verdict each.

For every quantitative result of the paper a row: claim, the paper's value, ours (from the
newest completed run of that experiment under --runs), and a verdict: ``reproduced`` (within
the stated tolerance), ``differs`` (a value was measured and missed it) or ``not run`` (no
completed run; the row says which command makes one). Tolerances are part of each row.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from mipriv.experiments import EXPERIMENTS
from mipriv.plots import FIGURE_DIR, completed_runs


@dataclass(frozen=True)
class Claim:
    experiment: str
    claim: str
    paper: str
    value: Optional[Callable[[dict], Optional[float]]]  # results.json -> our number (None: not measured)
    check: Optional[Callable[[float], bool]]
    tolerance: str
    figure: str = ""
    planned: str = ""  # the part of the experiment that would measure it is not implemented yet


def _arm(label: str, key: str):
    def get(results: dict):
        arm = results["arms"].get(label)
        return None if arm is None or key not in arm else float(arm[key])

    return get


def _customer_mi(results):
    first = results["arms"].get("lambda=(10,0,...,0)")
    later = results["arms"].get("lambda=(0,10,...,10)")
    return None if first is None or later is None else (first["mi_per_t"], later["mi_per_t"])


def _constrained_max(results):
    mi = _customer_mi(results)
    return None if mi is None else float(max(mi[0][0], max(mi[1][1:])))


def _released_min(results):
    mi = _customer_mi(results)
    return None if mi is None else float(min(mi[0][1], mi[1][0]))


def _robotics(results, which: str, key: str):
    """ant / pusher: ``key`` of the unconstrained member ("free": eps = inf or lambda fixed at 0) or of
    the tightest finite budget ("tight"), over the run's arms or, for a sweep member, its whole sweep."""
    from mipriv.plots.robotics import sweep_members

    try:
        members = sweep_members(results)
    except OSError:
        return None
    free = [a[key] for e, _, a, _ in members if e == float("inf")]
    finite = sorted((e, a[key]) for e, _, a, _ in members if e != float("inf"))
    if which == "free":
        return float(free[0]) if free else None
    return float(finite[0][1]) if finite else None


def _robotics_ratio(results, key: str):
    free, tight = _robotics(results, "free", key), _robotics(results, "tight", key)
    return None if free is None or tight is None or free == 0 else tight / free


def _robotics_drop(results):
    free, tight = _robotics(results, "free", "reward_mean"), _robotics(results, "tight", "reward_mean")
    return None if free is None or tight is None or free == 0 else (tight - free) / abs(free)


CLAIMS = [
    Claim("vpn", "VPN, lambda=0: mean I(a_t;u_t)", "1.38", _arm("lambda=0", "mi_mean"), lambda v: abs(v - 1.38) <= 0.02, "±0.02", "vpn_trajectories"),
    Claim("vpn", "VPN, lambda=0: reward", "10", _arm("lambda=0", "reward_mean"), lambda v: abs(v - 10.0) <= 0.05, "±0.05", "vpn_trajectories"),
    Claim("vpn", "VPN, lambda=1: mean I(a_t;u_t)", "0.0047", _arm("lambda=1", "mi_mean"), lambda v: v <= 0.01, "<= 0.01", "vpn_trajectories"),
    Claim("vpn", "VPN, lambda=1: reward (VPN first, then one mirror)", "8.1", _arm("lambda=1", "reward_mean"), lambda v: abs(v - 8.1) <= 0.05, "±0.05", "vpn_trajectories"),
    Claim("dpql-compare", "DPQL sigma=5: mean I(a_t;u_t)", "0.11", _arm("dpql_sigma=5.0", "mi_mean"), lambda v: abs(v - 0.11) <= 0.05, "±0.05", "dpql_actions"),
    Claim("dpql-compare", "DPQL sigma=5: reward", "7.5 ± 0.3", _arm("dpql_sigma=5.0", "reward_mean"), lambda v: abs(v - 7.5) <= 0.6, "±0.6 (2 sd)", "dpql_actions"),
    Claim("dpql-compare", "ours (lambda=1) beside DPQL: mean I(a_t;u_t)", "0.004", _arm("ours_lambda=1", "mi_mean"), lambda v: v <= 0.01, "<= 0.01", "dpql_actions"),
    Claim("dpql-compare", "ours (lambda=1) beside DPQL: reward", "8.10 ± 0.01", _arm("ours_lambda=1", "reward_mean"), lambda v: abs(v - 8.1) <= 0.05, "±0.05", "dpql_actions"),
    Claim("mirl-compare", "MIRL beta=0.1: reward", "6.3 ± 0.2", _arm("mirl_beta=0.1", "reward_mean"), lambda v: abs(v - 6.3) <= 0.4, "±0.4 (2 sd)", "mirl_actions"),
    Claim("mirl-compare", "MIRL beta=0.1: mean I(a_t;s_t)", "0.00049 ± 0.0001", _arm("mirl_beta=0.1", "mi_state_mean"), lambda v: v <= 0.005, "<= 0.005 (~0)", "mirl_actions"),
    Claim("customer", "customer service, model-free: I(u; tau_a, tau_x) constrained vs unconstrained", "0.35 vs 0.45", None, None, "", "customer_model_free",
          planned="the model-free estimator (Algorithm 2) is planned: issue 4"),
    Claim("customer", "customer service: lambda_t = 10 zeroes I(a_t;u) at the constrained timesteps (max over them, both vectors)",
          "~0 (figure)", lambda r: _constrained_max(r), lambda v: v <= 0.02, "<= 0.02", "customer_timesteps"),
    Claim("customer", "customer service: lifting the constraint exposes u (I(a_2;u) for (10,0,...,0), I(a_1;u) for (0,10,...,10))",
          "large (figure)", lambda r: _released_min(r), lambda v: v >= 0.1, ">= 0.1", "customer_timesteps"),
    Claim("snap", "SNAP: ACS DC records (RAC1P 1, 2) total / White / Black", "5,304 / 2,933 / 2,371", None, None, "", "snap_income"),
    Claim("snap", "SNAP: constrained MI ~0, final income distribution not unduly changed", "qualitative", None, None, "", "snap_income"),
    Claim("particle", "Figure 2: constrained MI ~0 (Gaussian discriminator), more u-variance", "qualitative", None, None, "", "particle_trajectories"),
    Claim("pusher", "Figure 4, multi-pusher: unconstrained reveals u (full-trajectory mean_t I(a_1:t;u_t), nats; max log 2)",
          "high (figure)", lambda r: _robotics(r, "free", "mi_mean"), lambda v: v >= 0.2, ">= 0.2", "robotics_mi_reward_pusher"),
    Claim("pusher", "Figure 4, multi-pusher: tightest budget cuts the full-trajectory MI (fraction of the unconstrained MI)",
          "large cut (figure)", lambda r: _robotics_ratio(r, "mi_mean"), lambda v: v <= 0.5, "<= 0.5", "robotics_mi_reward_pusher"),
    Claim("pusher", "Figure 4, multi-pusher: small reward drop at the tightest budget ((R_eps - R_free) / |R_free|)",
          "minor drop (figure)", lambda r: _robotics_drop(r), lambda v: v >= -0.25, ">= -0.25", "robotics_mi_reward_pusher"),
    Claim("ant", "Figure 4, turning-ant: unconstrained reveals u (full-trajectory mean_t I(a_1:t;u_t), nats; max log 2)",
          "high (figure)", lambda r: _robotics(r, "free", "mi_mean"), lambda v: v >= 0.2, ">= 0.2", "robotics_mi_reward_ant"),
    Claim("ant", "Figures 3-4, turning-ant: tightest budget hides u (full-trajectory MI near 0)",
          "~0 (figure)", lambda r: _robotics(r, "tight", "mi_mean"), lambda v: v <= 0.05, "<= 0.05", "robotics_mi_reward_ant"),
    Claim("ant", "Figure 4, turning-ant: reward at the tightest budget over the unconstrained reward (diagonal: ~0.7 of the progress)",
          "trade-off (figure)", lambda r: _robotics_ratio(r, "reward_mean"), lambda v: v >= 0.5, ">= 0.5", "robotics_mi_reward_ant"),
]


def _fmt(v: float) -> str:
    return f"{v:.4f}" if abs(v) < 0.1 else f"{v:.3f}"


def build_report(runs: Path) -> str:
    runs = Path(runs)
    newest = {}
    for name in EXPERIMENTS:
        if EXPERIMENTS[name].implemented and runs.exists():
            found = completed_runs(runs, name)
            newest[name] = found[0] if found else None
    lines = [
        "# mipriv reproduction report",
        "",
        f"Newest completed run of each experiment under `{runs}`. Verdicts: **reproduced** (within the tolerance "
        "given), **differs** (measured and missed), **not run** (no completed run: the command makes one).",
        "",
        "| experiment | claim | paper | ours | tolerance | verdict | figure |",
        "|---|---|---|---|---|---|---|",
    ]
    counts = {"reproduced": 0, "differs": 0, "not run": 0}
    for c in CLAIMS:
        info = EXPERIMENTS[c.experiment]
        run = newest.get(c.experiment)
        fig = ""
        if run is not None:
            for folder in (runs / FIGURE_DIR, run / FIGURE_DIR):
                if (folder / f"{c.figure}.png").exists():
                    fig = f"[{c.figure}]({os.path.relpath(folder / (c.figure + '.png'), runs)})"
                    break
        if c.planned:
            ours, verdict = "-", f"not run ({c.planned})"
        elif not info.implemented:
            ours, verdict = "-", f"not run (`mipriv run {c.experiment}` is planned: {info.planned_in})"
        elif run is None:
            ours, verdict = "-", f"not run (`mipriv run {c.experiment}`)"
        else:
            results = json.loads((run / "results.json").read_text())
            value = c.value(results) if c.value else None
            if value is None:
                ours, verdict = "-", "not run (this run has no such arm)"
            else:
                ours = _fmt(value)
                verdict = "reproduced" if c.check(value) else "differs"
        counts["not run" if verdict.startswith("not run") else verdict] += 1
        lines.append(f"| {c.experiment} | {c.claim} | {c.paper} | {ours} | {c.tolerance} | {verdict} | {fig} |")
    lines += ["", f"{counts['reproduced']} reproduced, {counts['differs']} differ, {counts['not run']} not run.", "",
              "Runs used:"]
    for name, run in newest.items():
        lines.append(f"- {name}: {run if run is not None else 'none'}")
    return "\n".join(lines)


def report_command(args) -> int:
    from mipriv.errors import UserError

    runs = Path(args.runs)
    if not runs.exists():
        raise UserError(f"--runs {runs} does not exist")
    text = build_report(runs)
    (runs / "report.md").write_text(text + "\n")
    print(text)
    return 0
