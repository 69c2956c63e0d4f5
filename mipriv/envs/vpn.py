"""Private internet connection (paper section 5.1).

The agent has one of n IP addresses u (private, uniform, fixed for the episode). At each of
T steps it connects through one of n mirrors, or buys a VPN (action n). Without the VPN
(x=0) the mirror matching u gives r*, any other mirror r-; buying the VPN gives 0 and sets
x=1, after which every mirror gives r_VPN. Unconstrained optimum: T r* (always mirror u);
optimum under I(a_t;u_t)=0: (T-1) r_VPN (VPN first, then any fixed mirror), which beats
"always the same mirror" ((r* + (n-1) r-)/n per step) when (T-1)/T > r-/r_VPN.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from mipriv.envs.base import TabularMDP
from mipriv.envs.tabular import TabularEnv
from mipriv.errors import UserError


def vpn_mdp(n_mirrors: int, r_star: float, r_minus: float, r_vpn: float) -> TabularMDP:
    """States s = x * n + u (x: VPN bought, u: IP address); actions 0..n-1 mirrors, n VPN."""
    n = n_mirrors
    S, A = 2 * n, n + 1
    P = np.zeros((S, A, S))
    R = np.zeros((S, A))
    for x in (0, 1):
        for u in range(n):
            s = x * n + u
            for m in range(n):
                P[s, m, s] = 1.0
                R[s, m] = r_vpn if x == 1 else (r_star if m == u else r_minus)
            P[s, n, n + u] = 1.0  # buying (again) leaves / puts you on the VPN
            R[s, n] = 0.0
    initial = np.zeros(S)
    initial[:n] = 1.0 / n
    states = np.arange(S)
    return TabularMDP(
        initial=jnp.asarray(initial, jnp.float32),
        transition=jnp.asarray(P, jnp.float32),
        reward=jnp.asarray(R, jnp.float32),
        u=jnp.asarray(states % n, jnp.int32),
        x=jnp.asarray(states // n, jnp.int32),
    )


def make_vpn(cfg) -> TabularEnv:
    if cfg.n_mirrors < 2:
        raise UserError(f"env.n_mirrors must be >= 2, got {cfg.n_mirrors}")
    if cfg.horizon < 1:
        raise UserError(f"env.horizon must be >= 1, got {cfg.horizon}")
    mdp = vpn_mdp(cfg.n_mirrors, cfg.r_star, cfg.r_minus, cfg.r_vpn)
    return TabularEnv(mdp=mdp, horizon=int(cfg.horizon), num_x=2, num_u=int(cfg.n_mirrors))


def vpn_reference(n_mirrors: int, horizon: int, r_star: float, r_minus: float, r_vpn: float) -> dict:
    """Analytic rewards of the three policies the paper discusses."""
    return {
        "unconstrained_reward": horizon * r_star,
        "private_reward": (horizon - 1) * r_vpn,
        "same_mirror_reward": horizon * (r_star + (n_mirrors - 1) * r_minus) / n_mirrors,
        "unconstrained_mi": float(np.log(n_mirrors)),
    }
