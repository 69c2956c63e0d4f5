"""``mipriv audit RUN_DIR``: how much do a run's trained policies leak, measured afresh?

Loads each trained policy (params.npz), draws new rollouts with a new seed, and estimates the
chosen MI with estimators independent of training (:mod:`mipriv.mi_estimators`), each with a
bootstrap interval, plus the accuracy of the best adversary against the base rate.

Threats (paper section 2.1): ``a_t`` I(a_t; u_t) per t; ``a_1:t`` I(a_{1:t}; u_t) per t;
``tau_a`` I(tau_a; tau_u); ``tau_a,tau_x`` I(tau_a, tau_x; tau_u).
For a continuous secret u and discrete actions (the particle): the kNN estimate with u as the
continuous variable and a held-out Gaussian classifier bound (see _estimate_continuous_secret).
For discrete observations: the exact value (tabular envs, threat a_t), the plug-in estimate
with the Miller-Madow correction, and a held-out count classifier (trained on one half,
scored on the other: H(U) - cross-entropy bounds the MI from below; its accuracy is the
adversary's).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np
from flax.traverse_util import unflatten_dict
from omegaconf import OmegaConf

from mipriv.errors import UserError
from mipriv.mi_estimators import bootstrap_ci, bound_ci, entropy_plugin, plugin_mi_mm_ids, _symbols

THREATS = ("a_t", "a_1:t", "tau_a", "tau_a,tau_x")
AUDIT = "audit.json"


def count_classifier(x: np.ndarray, u: np.ndarray, seed: int = 0, alpha: float = 0.5) -> dict:
    """Held-out Bayes adversary from smoothed counts p(u | x): mi bound, accuracy, base rate."""
    xs, us = _symbols(x), _symbols(u)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(us))
    tr, te = perm[: len(us) // 2], perm[len(us) // 2:]
    num_u = us.max() + 1
    table = np.zeros((xs.max() + 1, num_u))
    np.add.at(table, (xs[tr], us[tr]), 1.0)
    prior = (np.bincount(us[tr], minlength=num_u) + alpha) / (len(tr) + alpha * num_u)
    seen = table.sum(1) > 0
    post = np.where(seen[:, None], (table + alpha) / (table.sum(1, keepdims=True) + alpha * num_u), prior[None])
    p_test = post[xs[te], us[te]]
    hits = (np.argmax(post[xs[te]], 1) == us[te]).astype(float)
    h_u = entropy_plugin(us[tr])
    return {"mi": h_u + float(np.mean(np.log(p_test))), "accuracy": float(hits.mean()),
            "base_rate": float(prior.max()), "losses": -np.log(p_test), "hits": hits, "h_u": h_u}


def _knn_and_heldout_bound(cont, disc, bound, n_boot, seed) -> dict:
    """Ross kNN estimate of I(cont; disc) with its fold interval, and the held-out bound
    ``bound(cont, disc)`` (a classifier of disc from cont; H(disc) - its cross-entropy) with a
    bootstrap interval; its accuracy is the adversary's. The table's plug-in column shows the kNN."""
    from mipriv.mi_estimators import fold_ci, knn_mi_discrete

    out = {"knn": knn_mi_discrete(cont, disc)}
    out["knn_ci"] = list(fold_ci(knn_mi_discrete, cont, disc, seed=seed))
    clf = bound(cont, disc, seed=seed)
    out.update({"classifier_bound": clf["mi"], "classifier_bound_ci": bound_ci(clf["h_u"], clf["test_losses"], n_boot, seed),
                "adversary_accuracy": clf["accuracy"], "base_rate": clf["base_rate"]})
    out["plugin_mm"], out["plugin_mm_ci"] = out["knn"], out["knn_ci"]  # the table's column: nonparametric
    return out


def _estimate_continuous(x, u, n_boot=200, seed=0) -> dict:
    """Continuous observations: Ross kNN estimate (fold CI) and an MLP classifier bound."""
    from mipriv.mi_estimators import classifier_mi_bound

    return _knn_and_heldout_bound(np.asarray(x, float).reshape(len(x), -1), _symbols(u), classifier_mi_bound, n_boot, seed)


def _estimate_continuous_secret(a, u, n_boot=200, seed=0) -> dict:
    """Discrete observations (actions), continuous secret u: Ross kNN estimate of I(a;u) with u as
    the continuous variable (fold CI), and a held-out Gaussian classifier of a from u: since
    I(a;u) = H(a) - H(a|u), H(a) - its cross-entropy is a lower bound. Its accuracy (predicting
    the action from u) stands in for the adversary's; the base rate is the commonest action."""
    from mipriv.mi_estimators import gaussian_classifier_bound

    return _knn_and_heldout_bound(np.asarray(u, float).reshape(len(u), -1), _symbols(a), gaussian_classifier_bound,
                                  n_boot, seed)


def _estimate(x, u, exact=None, n_boot=200, seed=0) -> dict:
    if np.asarray(u).dtype.kind == "f":  # continuous secret (e.g. the particle's u position)
        return _estimate_continuous_secret(x, u, n_boot, seed)
    if np.asarray(x).dtype.kind == "f":
        return _estimate_continuous(x, u, n_boot, seed)
    # code the rows as symbol ids once; the estimate, its bootstrap (resampling ids, not rows: the same
    # count tables, values equal up to float rounding, without a row-wise np.unique per replicate, which
    # made the a_1:t audit ~6x slower) and the count classifier all read the ids
    xs, us = _symbols(x), _symbols(u)
    out = {"plugin_mm": plugin_mi_mm_ids(xs, us)}
    out["plugin_mm_ci"] = list(bootstrap_ci(plugin_mi_mm_ids, xs, us, n_boot=n_boot, seed=seed))
    clf = count_classifier(xs, us, seed=seed)
    losses = clf["losses"]
    out["classifier_bound"] = clf["mi"]
    out["classifier_bound_ci"] = bound_ci(clf["h_u"], losses, n_boot, seed)
    out["adversary_accuracy"] = clf["accuracy"]
    out["base_rate"] = clf["base_rate"]
    if exact is not None:
        out["exact"] = float(exact)
    return out


def _views(threat: str, traj: dict):
    """(name, x, u) pairs the threat asks about."""
    a, u, x = np.asarray(traj["a"]), np.asarray(traj["u"]), np.asarray(traj["x"])
    T = a.shape[1]
    if threat == "a_t":
        return [(t, a[:, t], u[:, t]) for t in range(T)]
    if threat == "a_1:t":
        return [(t, a[:, : t + 1], u[:, t]) for t in range(T)]
    seq_u = u.reshape(len(u), -1)
    if threat == "tau_a":
        return [("tau", a.reshape(len(a), -1), seq_u)]
    xs = x.reshape(len(x), -1)
    if xs.dtype.kind == "f":  # continuous public state: actions as numbers beside it
        return [("tau", np.hstack([a.reshape(len(a), -1).astype(float), xs]), seq_u)]
    return [("tau", np.hstack([a.reshape(len(a), -1), xs]), seq_u)]


def load_params_group(run_dir: Path, group: str) -> dict:
    """{(label, seed): params} of one group of params.npz (``policy``, ``critic``, ``predictor``;
    params.npz's ``LABEL::SEED::GROUP/...`` layout); {} for a group it lacks."""
    path = Path(run_dir) / "params.npz"
    if not path.exists():
        raise UserError(f"{run_dir} has no params.npz (not a completed run?)")
    groups: dict = {}
    with np.load(path, allow_pickle=False) as data:
        for key in data.files:
            label, seed, name = key.split("::", 2)
            if name.startswith(group + "/"):
                groups.setdefault((label, int(seed)), {})[tuple(name.split("/")[1:])] = data[key]
    return {k: unflatten_dict(v) for k, v in groups.items()}


def load_policies(run_dir: Path) -> dict:
    """{(label, seed): policy params} from params.npz, shaped like a fresh policy."""
    return load_params_group(run_dir, "policy")


def audit_run(run_dir: Path, threat: str = "a_t", n: int = 20000, seed: int = 12345, n_boot: int = 200) -> dict:
    from mipriv.config import typed_config, validate
    from mipriv.experiments import load_experiment
    from mipriv.runner import run_state

    run_dir = Path(run_dir)
    if threat not in THREATS:
        raise UserError(f"--threat must be one of {', '.join(THREATS)}, got {threat!r}")
    if n < 100:
        raise UserError(f"--n must be >= 100, got {n}")
    if not (run_dir / "results.json").is_file() or run_state(run_dir) != "completed":
        raise UserError(f"{run_dir} is not a completed run (no results.json or status not completed)")
    cfg = typed_config(OmegaConf.load(run_dir / "config.yaml"))
    validate(cfg)
    module = load_experiment(cfg.name)
    env, algo = module.build(cfg)
    if env.num_u is None and threat != "a_t":
        raise UserError(f"--threat {threat} is not supported for a continuous u ({cfg.name}): its discrete side "
                        "would be whole action sequences; use --threat a_t")
    results = json.loads((run_dir / "results.json").read_text())
    # the run's policies, then those of its sub-runs (e.g. customer's model_free/: its own env config)
    parts = [run_dir] + sorted(d for d in run_dir.iterdir() if (d / "params.npz").is_file() and (d / "config.yaml").is_file())
    report = {"run": str(run_dir), "experiment": cfg.name, "threat": threat, "n": n, "seed": seed, "arms": {}}
    audited, i = set(), 0
    for part in parts:
        if part != run_dir:
            env, algo = module.build(typed_config(OmegaConf.load(part / "config.yaml")))
        policies = load_policies(part)
        audited |= {k[0] for k in policies}
        rollout = jax.jit(lambda p, k, algo=algo: algo.rollout(p, k, n))
        exact_fn = jax.jit(algo.exact) if algo.tabular else None
        for (label, s), params in sorted(policies.items()):
            _audit_policy(report, label, s, params, rollout, exact_fn, threat, seed, i, n_boot)
            i += 1
    report["skipped_arms"] = [label for label in results["arms"] if label not in audited]
    return report


def _audit_policy(report, label, s, params, rollout, exact_fn, threat, seed, i, n_boot) -> None:
    """Fresh rollouts of one policy; the threat's estimates per t (or per trajectory) into report."""
    batch = jax.device_get(rollout(params, jax.random.fold_in(jax.random.PRNGKey(seed), i)))
    traj = {"a": batch.actions, "u": batch.u, "x": batch.x}
    exact = np.asarray(exact_fn(params)["mi_per_t"]) if (exact_fn and threat == "a_t") else None
    rows = []
    for name, xv, uv in _views(threat, traj):
        est = _estimate(xv, uv, None if exact is None else exact[name], n_boot=n_boot, seed=seed)
        est["t"] = name
        rows.append(est)
    keys = [k for k in rows[0] if k not in ("t",) and not k.endswith("_ci")]
    mean = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    report["arms"].setdefault(label, []).append({"seed": s, "mean": mean, "per_t": rows})


def audit_table(report: dict) -> str:
    lines = [f"audit of {report['run']} ({report['experiment']}), threat {report['threat']}, "
             f"{report['n']} fresh episodes, seed {report['seed']}; mean over t" if report["threat"] in ("a_t", "a_1:t")
             else f"audit of {report['run']} ({report['experiment']}), threat {report['threat']}, {report['n']} episodes"]
    head = f"{'arm':<16} {'seed':>4} {'exact':>8} {'plug-in/kNN':>11} {'95% CI (worst t)':>20} {'CE bound':>9} {'adversary':>9} {'base':>6}"
    lines += [head, "-" * len(head)]
    for label, seeds in report["arms"].items():
        for entry in seeds:
            m = entry["mean"]
            worst = max(entry["per_t"], key=lambda r: r["plugin_mm_ci"][1])["plugin_mm_ci"]
            ex = f"{m['exact']:.4f}" if "exact" in m else "-"
            lines.append(f"{label:<16} {entry['seed']:>4} {ex:>8} {m['plugin_mm']:>11.4f} "
                         f"{f'[{worst[0]:.4f}, {worst[1]:.4f}]':>20} {m['classifier_bound']:>9.4f} "
                         f"{m['adversary_accuracy']:>9.3f} {m['base_rate']:>6.3f}")
    if report["skipped_arms"]:
        lines.append(f"not audited (no saved policy parameters): {', '.join(report['skipped_arms'])}")
    return "\n".join(lines)


def audit_command(args) -> int:
    from mipriv.runner import write_json_atomic

    report = audit_run(Path(args.run_dir), args.threat, args.n, args.seed)
    write_json_atomic(Path(args.run_dir) / AUDIT, report)
    print(audit_table(report))
    print(f"[audit] wrote {Path(args.run_dir) / AUDIT}", file=sys.stderr)
    return 0
