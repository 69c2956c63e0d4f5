"""SNAP benefit allocation (paper appendix "SNAP Allocation").

A person of race u (sensitive, fixed: 0 = White alone, 1 = Black alone, RAC1P 1 / 2) has
household income x (public). Each year the agent gives SNAP (a = 1) or not (a = 0):
    x_{t+1} = x_t + eps + a * gamma,  eps ~ N(0, noise_std^2),  gamma ~ U(benefit_low, benefit_high),
and is rewarded r_t = -max(0, L - x_{t+1})^2 - benefit_cost * a_t (L the poverty line).
x_1 comes from a KDE of ACS incomes of the person's group (:mod:`mipriv.data.acs`): an
income drawn by inverse CDF from the group's records (``env.data_path``, a PUMS CSV) or
from the committed 200-quantile summary (the default, an approximation), plus
N(0, bandwidth^2); u ~ the group sizes.

Units: incomes in ``income_unit`` dollars (default $10,000), so with the paper's values
L = 2.49, noise_std = 0.1, gamma ~ U(0.1512, 0.72), bandwidth = 1, and rewards are in
(income_unit)^2 -- O(1) for the people the policy can help.

benefit_cost (not in the paper, default 0 = the paper's reward): with gamma > 0, SNAP only
ever raises income, so under the paper's reward giving is never worse and "always give" is
optimal (I(a_t;u) = 0 at no cost). A cost per grant makes the trade-off of the paper's
figure -- give to those below the line, not above -- the optimum.

The observation is (clip(x - L, -clip, clip), u): incomes far above the line (the top
White incomes are > $1M) all look alike to the policy; the dynamics density is exact
(``transition_log_prob``), so the model-based estimator (eq. 4) applies.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr

from mipriv.errors import UserError


def log_diff_exp(a, b):
    """log(exp(a) - exp(b)) for a >= b, stable (``b - a`` near 0 or very negative)."""
    return a + jnp.log(-jnp.expm1(jnp.minimum(b - a, 0.0)))


def log_gauss_uniform_pdf(d, sigma, lo, hi):
    """log density at d of N(0, sigma^2) + U(lo, hi): log[(Phi((d-lo)/s) - Phi((d-hi)/s)) / (hi-lo)].

    The difference of normal CDFs is taken in log space on the side of the tail it lies in
    (Phi(z1) - Phi(z2) = Phi(-z2) - Phi(-z1)), so it stays accurate far from [lo, hi].
    """
    z1, z2 = (d - lo) / sigma, (d - hi) / sigma  # z1 > z2
    upper = z2 > 0.0  # both in the upper tail: use the mirrored form
    a = jnp.where(upper, log_ndtr(-z2), log_ndtr(z1))
    b = jnp.where(upper, log_ndtr(-z1), log_ndtr(z2))
    return log_diff_exp(a, b) - jnp.log(hi - lo)


@dataclass(frozen=True, eq=False)
class SnapEnv:
    levels: jax.Array  # float [K] quantile levels in [0, 1]
    quantiles: jax.Array  # float [2, K] initial incomes per group (income units)
    u_probs: jax.Array  # float [2] p(u)
    horizon: int = 4
    bandwidth: float = 1.0
    noise_std: float = 0.1
    benefit_low: float = 0.1512
    benefit_high: float = 0.72
    poverty_line: float = 2.49
    benefit_cost: float = 0.0
    obs_clip: float = 5.0
    income_unit: float = 10000.0
    num_actions: int = 2
    num_u: int = 2
    obs_size: int = 2

    def reset(self, key):
        k_u, k_v, k_x = jax.random.split(key, 3)
        u = jax.random.categorical(k_u, jnp.log(self.u_probs)).astype(jnp.int32)
        base = jnp.interp(jax.random.uniform(k_v), self.levels, self.quantiles[u])
        x = base + self.bandwidth * jax.random.normal(k_x)
        return {"x": x.astype(jnp.float32), "u": u}

    def reward(self, x_next, a):
        return -jnp.square(jnp.maximum(0.0, self.poverty_line - x_next)) - self.benefit_cost * a

    def step(self, key, s, a):
        k_e, k_g = jax.random.split(key)
        gamma = jax.random.uniform(k_g, minval=self.benefit_low, maxval=self.benefit_high)
        x = s["x"] + self.noise_std * jax.random.normal(k_e) + a * gamma
        return {"x": x, "u": s["u"]}, self.reward(x, a)

    def transition_log_prob(self, s, a, s2):
        d = s2["x"] - s["x"]
        no = jax.scipy.stats.norm.logpdf(d, 0.0, self.noise_std)
        yes = log_gauss_uniform_pdf(d, self.noise_std, self.benefit_low, self.benefit_high)
        same_u = jnp.where(s2["u"] == s["u"], 0.0, -jnp.inf)
        return jnp.where(a == 1, yes, no) + same_u

    def observe(self, s):
        x = jnp.clip(s["x"] - self.poverty_line, -self.obs_clip, self.obs_clip)
        return jnp.stack([x, s["u"].astype(jnp.float32)])

    def sensitive(self, s):
        return s["u"]

    def public(self, s):
        return s["x"]


def make_snap(cfg) -> SnapEnv:
    from mipriv.data.acs import load_incomes

    unit = float(cfg.income_unit)
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    positive = {"env.income_unit": unit, "env.bandwidth": cfg.bandwidth, "env.noise_std": cfg.noise_std,
                "env.obs_clip": cfg.obs_clip}
    for key, value in positive.items():
        if not value > 0:
            raise UserError(f"{key} must be > 0, got {value}")
    if not 0 <= cfg.benefit_low < cfg.benefit_high:
        raise UserError(f"env.benefit_low / benefit_high must satisfy 0 <= low < high, got {cfg.benefit_low}, {cfg.benefit_high}")
    if cfg.benefit_cost < 0:
        raise UserError(f"env.benefit_cost must be >= 0, got {cfg.benefit_cost}")
    data = load_incomes(cfg.data_path)
    # records: a table as fine as the data (interpolating adjacent order statistics, i.e. the
    # records' KDE up to a shift far below the bandwidth); the committed summary: its quantiles
    levels, quantiles = data.quantile_table(max(data.counts) if data.incomes is not None else None)
    return SnapEnv(
        levels=jnp.asarray(levels, jnp.float32),
        quantiles=jnp.asarray(np.asarray(quantiles) / unit, jnp.float32),
        u_probs=jnp.asarray(data.group_probs(), jnp.float32),
        horizon=int(cfg.horizon),
        bandwidth=float(cfg.bandwidth) / unit,
        noise_std=float(cfg.noise_std) / unit,
        benefit_low=float(cfg.benefit_low) / unit,
        benefit_high=float(cfg.benefit_high) / unit,
        poverty_line=float(cfg.poverty_line) / unit,
        benefit_cost=float(cfg.benefit_cost),
        obs_clip=float(cfg.obs_clip) / unit,
        income_unit=unit,
    )
