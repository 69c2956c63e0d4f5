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
    fmt: Optional[Callable[[float], str]] = None  # how to print our number (default: _fmt)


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


def _model_free(which: str):
    """I(u; tau_a, tau_x) of the model-free arms: the unconstrained one (lam 0), the most
    constrained one (largest final lam), or their difference."""

    def get(results):
        arms = [a for a in results["arms"].values() if a.get("estimator") == "model_free" and a.get("mi_traj") is not None]
        value = lambda a: a["mi_traj_exact"] if a.get("mi_traj_exact") is not None else a["mi_traj"]
        free = [a for a in arms if (a.get("lam") or [1.0])[0] == 0.0]
        tight = sorted((a for a in arms if a not in free), key=lambda a: a.get("lam_final") or 0.0)
        if not free or not tight:
            return None
        floor = results.get("reference", {}).get("mi_traj_u_blind")
        return {"unconstrained": value(free[0]), "constrained": value(tight[-1]),
                "gap": value(free[0]) - value(tight[-1]),
                "above_floor": None if floor is None else value(tight[-1]) - floor}[which]

    return get


def _count(v: float) -> str:
    return f"{int(v):,}"


def _snap_records(group: str):
    def get(results):
        return results.get("reference", {}).get("records", {}).get(group)

    return get


def _particle_arms(results):
    """(unconstrained, constrained) arms of a particle run: all-zero multipliers vs the largest ones."""
    arms = [a for a in results["arms"].values() if a.get("lam") is not None and "u_var_per_t" in a]
    free = [a for a in arms if max(a["lam"]) == 0]
    held = [a for a in arms if max(a["lam"]) > 0]
    if not free or not held:
        return None
    return free[0], max(held, key=lambda a: max(a["lam"]))


def _particle(fn):
    def get(results):
        arms = _particle_arms(results)
        return None if arms is None else float(fn(*arms))

    return get


def _snap_w1_ratio(results):
    con, free = results["arms"].get("lambda=1"), results["arms"].get("lambda=0")
    if con is None or free is None or "final_income_w1" not in con:
        return None
    return float(max(con["final_income_w1"][g] / free["final_income_w1_vs_no_snap"][g] for g in con["final_income_w1"]))


def _robotics(results, which: str, key: str):
    """ant / pusher: ``key`` of the unconstrained member ("free": eps = inf or lambda fixed at 0) or of
    the tightest finite budget ("tight"), over the run's arms or, for a sweep member, its whole sweep."""
    from mipriv.plots.robotics import sweep_members

    try:
        members = sweep_members(results)
    except OSError:
        return None
    free = [a[key] for e, _, a, _ in members if e == float("inf") and a.get(key) is not None]
    finite = sorted((e, a[key]) for e, _, a, _ in members if e != float("inf") and a.get(key) is not None)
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
    Claim("customer", "customer service, model-free (alpha=0.3): unconstrained I(u; tau_a, tau_x) "
          "(ours: exact-likelihood Monte Carlo; >= I(u;x_1) = 0.633 for any policy)", "0.45",
          _model_free("unconstrained"), lambda v: abs(v - 0.45) <= 0.05, "±0.05", "customer_model_free"),
    Claim("customer", "customer service, model-free (alpha=0.3): constrained I(u; tau_a, tau_x) (strongest constrained arm)",
          "0.35", _model_free("constrained"), lambda v: abs(v - 0.35) <= 0.05, "±0.05", "customer_model_free"),
    Claim("customer", "customer service, model-free: constrained below unconstrained (difference of I(u; tau_a, tau_x))",
          "0.10", _model_free("gap"), lambda v: v >= 0.005, ">= 0.005 (clearly > 0)", "customer_model_free"),
    Claim("customer", "customer service, model-free: constrained I(u; tau_a, tau_x) minus the least any u-blind policy "
          "has (not in the paper: our reference)", "-", _model_free("above_floor"), lambda v: v <= 0.005, "<= 0.005",
          "customer_model_free"),
    Claim("customer", "customer service: lambda_t = 10 zeroes I(a_t;u) at the constrained timesteps (max over them, both vectors)",
          "~0 (figure)", lambda r: _constrained_max(r), lambda v: v <= 0.02, "<= 0.02", "customer_timesteps"),
    Claim("customer", "customer service: lifting the constraint exposes u (I(a_2;u) for (10,0,...,0), I(a_1;u) for (0,10,...,10))",
          "large (figure)", lambda r: _released_min(r), lambda v: v >= 0.1, ">= 0.1", "customer_timesteps"),
    Claim("snap", "SNAP: ACS DC records with RAC1P 1 or 2 and an income (data the run used)", "5,304", _snap_records("total"), lambda v: v == 5304, "exact", "snap_income", fmt=_count),
    Claim("snap", "SNAP: of them White alone (RAC1P 1)", "2,933", _snap_records("White"), lambda v: v == 2933, "exact", "snap_income", fmt=_count),
    Claim("snap", "SNAP: of them Black alone (RAC1P 2)", "2,371", _snap_records("Black"), lambda v: v == 2371, "exact", "snap_income", fmt=_count),
    Claim("snap", "SNAP, lambda=0: the actions reveal race (mean I(a_t;u))", "> 0 (figure)", _arm("lambda=0", "mi_mean"), lambda v: v >= 0.01, ">= 0.01", "snap_income"),
    Claim("snap", "SNAP, lambda=1: action-race MI removed (mean I(a_t;u))", "~0 (figure)", _arm("lambda=1", "mi_mean"), lambda v: v <= 0.002, "<= 0.002", "snap_income"),
    Claim("snap", "SNAP, lambda=1: final incomes not unduly changed (max over groups of W1(lambda=1, lambda=0) / W1(lambda=0, no SNAP))",
          "qualitative", _snap_w1_ratio, lambda v: v < 1.0, "< 1 (moved less than SNAP itself moves them)", "snap_income"),
    Claim("particle", "Figure 2, constrained: I(a_t;u_t) under a Gaussian discriminator ~0 at every t (max over t)", "~0 (figure)",
          _particle(lambda f, c: max(c["mi_per_t"])), lambda v: v <= 0.02, "<= 0.02", "particle_trajectories"),
    Claim("particle", "Figure 2: u-variance, constrained / unconstrained (mean over t)", "much higher (figure)",
          _particle(lambda f, c: sum(c["u_var_per_t"]) / sum(f["u_var_per_t"])), lambda v: v >= 1.3, ">= 1.3", "particle_trajectories"),
    Claim("particle", "Figure 2: the constrained policy trades reward (reward constrained - unconstrained)", "< 0 (text)",
          _particle(lambda f, c: c["reward_mean"] - f["reward_mean"]), lambda v: v < 0, "< 0", "particle_trajectories"),
    Claim("particle", "Figure 2, constrained: the nonparametric MI exceeds the Gaussian one at later t (kNN - Gaussian, mean of last 3 t)",
          "> 0 (figure; KDE in the paper)", _particle(lambda f, c: sum(k - g for k, g in zip(c["mi_per_t_knn"][-3:], c["mi_per_t"][-3:])) / 3),
          lambda v: v > 0.01, "> 0.01", "particle_trajectories"),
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
    Claim("ant", "Figure 3, turning-ant unconstrained: moves along the active axis (|heading(u=0) - heading(u=1)|, degrees)",
          "~90 (figure)", lambda r: _robotics(r, "free", "heading_gap_deg"), lambda v: v >= 60, ">= 60", "ant_qualitative"),
    Claim("ant", "Figure 3, turning-ant at the tightest budget: moves diagonally whatever u (heading gap, degrees)",
          "~0 (figure)", lambda r: _robotics(r, "tight", "heading_gap_deg"), lambda v: v <= 15, "<= 15", "ant_qualitative"),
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
                ours = (c.fmt or _fmt)(value)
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
