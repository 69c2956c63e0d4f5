# Default budget sweep (paper Figure 4): eps = inf is the unconstrained member (lambda stays 0).
eps: [0.001, 0.01, 0.1, 0.3, .inf]
seeds: 1
