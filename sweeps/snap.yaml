# Default budget sweep for `mipriv sweep snap` (eps on each I(a_t;u); the unconstrained arm's is ~0.03).
eps: [0.0, 0.002, 0.005, 0.01, 0.03]
seeds: 3
