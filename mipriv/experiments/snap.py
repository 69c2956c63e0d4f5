"""Wiring of ``snap`` (paper appendix "SNAP Allocation", final-income figure): Algorithm 1 with
the tabular discriminator p(u|a_t) (a_t and u discrete) on the SNAP env
(:mod:`mipriv.envs.snap`, exact dynamics density), unconstrained (lambda = 0) vs
constrained (lambda = 1) policies.

Besides the standard figures (reward, plug-in I(a_t;u) on the evaluation episodes) each arm
gets, from ``eval.episodes`` fresh episodes per seed (:func:`arm_extras`): the final income
x_{T+1} (after the last decision) per group -- mean, median, share below the poverty line
--, the give-rate per group and t, and the 1-Wasserstein distance (dollars) of its final
income distribution per group to the unconstrained arm's and to that of giving no SNAP: the
number behind the paper's "not changing the final income distribution unduly".
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mipriv.algorithms.score_pg import ScorePG, rollout
from mipriv.data.acs import GROUPS, load_incomes
from mipriv.envs import make_env

NAME = "snap"
PAPER_RECORDS = {"total": 5304, "White": 2933, "Black": 2371}  # appendix "SNAP Allocation"
CLAIMS = {
    "lambda=0": "gives SNAP to those below the poverty line and not above: a peak of final incomes near the line; "
                "the actions reveal race (correlated with income)",
    "lambda=1": "removes all action-race mutual information; gentler increase of low incomes (a stochastic policy "
                "that cannot target by race); final income distribution not unduly changed",
}
GROUP_NAMES = list(GROUPS.values())  # u = 0, 1
FINAL_SALT = 2**31 - 2  # key of the final-income episodes (the evaluation uses 2**31 - 1)


def build(cfg):
    env = make_env(cfg.env)
    return env, ScorePG(env, cfg)


def paper_block(cfg, arm_labels) -> dict:
    block = {label: {"claim": CLAIMS[label]} for label in arm_labels if label in CLAIMS}
    block["records"] = dict(PAPER_RECORDS)
    block["note"] = "the paper reports this experiment as a figure only (no numbers besides the record counts)"
    return block


def reference(cfg) -> dict:
    data = load_incomes(cfg.env.data_path)
    return {
        "data": data.source,
        "data_kind": "ACS records" if data.incomes is not None else
                     "committed 200-quantile summary of the ACS records (approximation, see mipriv/data/acs.py)",
        "records": {"total": data.total, **{name: int(c) for name, c in zip(GROUP_NAMES, data.counts)}},
        "poverty_line": float(cfg.env.poverty_line),
        "benefit_cost": float(cfg.env.benefit_cost),
    }


def final_incomes(env, log_pi_fn, key, n: int):
    """n episodes: (x_1 float [n], x_{T+1} float [n], u int [n], a int [n, T]); incomes in env units.

    x_{T+1} is a fresh draw of the last transition from (x_T, a_T), i.e. a sample of the
    final income distribution.
    """
    k_roll, k_last = jax.random.split(key)
    batch = rollout(env, log_pi_fn, k_roll, n)
    last = {"x": batch.x[:, -1], "u": batch.u[:, -1]}
    final, _ = jax.vmap(env.step)(jax.random.split(k_last, n), last, batch.actions[:, -1])
    return batch.x[:, 0], final["x"], batch.u[:, 0], batch.actions


def wasserstein_1(a, b, grid: int = 2000) -> float:
    """W1 between the empirical distributions of samples a and b: the mean |Q_a(p) - Q_b(p)|."""
    p = (np.arange(grid) + 0.5) / grid
    return float(np.mean(np.abs(np.quantile(a, p) - np.quantile(b, p))))


def _income_stats(x, poverty_line) -> dict:
    return {"mean": float(np.mean(x)), "median": float(np.median(x)), "below_poverty": float(np.mean(x < poverty_line))}


@functools.lru_cache(maxsize=4)
def _samplers(env, algo, n: int):
    """Jitted final-income samplers, compiled once (a sweep calls arm_extras once per member)."""
    policy = jax.jit(lambda p, k: final_incomes(env, lambda obs, t: algo.log_pi(p, obs, t), k, n))

    @jax.jit
    def no_snap(key):  # a = 0 throughout: x_{T+1} = x_1 + N(0, T noise_std^2)
        k_reset, k_noise = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, n))
        final = s["x"] + env.noise_std * jnp.sqrt(env.horizon) * jax.random.normal(k_noise, (n,))
        return s["x"], final, s["u"], jnp.zeros((n, env.horizon), jnp.int32)

    return policy, no_snap


def arm_extras(cfg, env, algo, specs):
    """Final-income figures per arm (see the module docstring), and their samples for the figure.

    Returns ({label: extra results}, {"LABEL::SEED::final::x": dollars, ...} for evaluation.npz).
    """
    n = int(cfg.eval.episodes)
    unit = env.income_unit
    sample, sample_no_snap = _samplers(env, algo, n)
    _, none_final, none_u, _ = jax.device_get(sample_no_snap(jax.random.PRNGKey(int(cfg.seed) + FINAL_SALT)))
    no_snap = {g: none_final[none_u == g] * unit for g in range(2)}
    pooled, arrays = {}, {"no_snap::0::final::x": none_final * unit, "no_snap::0::final::u": none_u.astype(np.int8)}
    for spec in specs:
        key = jax.random.fold_in(jax.random.PRNGKey(spec.seed), FINAL_SALT)
        x1, xf, u, a = jax.device_get(sample(spec.result["params"]["policy"], key))
        arrays[f"{spec.label}::{spec.seed}::final::x"] = xf * unit
        arrays[f"{spec.label}::{spec.seed}::final::u"] = u.astype(np.int8)
        p = pooled.setdefault(spec.label, {"x1": [], "xf": [], "u": [], "a": []})
        for name, v in (("x1", x1 * unit), ("xf", xf * unit), ("u", u), ("a", a)):
            p[name].append(v)
    pooled = {label: {k: np.concatenate(v) for k, v in p.items()} for label, p in pooled.items()}
    reference_label = next((s.label for s in specs if s.eps is None and not any(s.lam)), None)
    line = env.poverty_line * unit
    extras = {}
    for label, p in pooled.items():
        groups = {g: p["u"] == g for g in range(2)}
        extra = {
            "income_unit": "dollars",
            "initial_income": {GROUP_NAMES[g]: _income_stats(p["x1"][m], line) for g, m in groups.items()},
            "final_income": {GROUP_NAMES[g]: _income_stats(p["xf"][m], line) for g, m in groups.items()},
            "give_rate": {GROUP_NAMES[g]: p["a"][m].mean(0).tolist() for g, m in groups.items()},
            "final_income_w1_vs_no_snap": {GROUP_NAMES[g]: wasserstein_1(p["xf"][m], no_snap[g]) for g, m in groups.items()},
        }
        if reference_label is not None and label != reference_label:
            ref = pooled[reference_label]
            extra["final_income_w1_vs"] = reference_label
            extra["final_income_w1"] = {GROUP_NAMES[g]: wasserstein_1(p["xf"][m], ref["xf"][ref["u"] == g])
                                        for g, m in groups.items()}
        extras[label] = extra
    return extras, arrays


def figures(run_dir, out_dir):
    from mipriv.plots.snap import plot_snap

    return plot_snap(run_dir, out_dir)
