# Default budget sweep for `mipriv sweep particle` (dual ascent on lambda_t; lagrange.dual_lr
# is 1.0 for this experiment: the MI here is ~0.2 nats, so 0.05 would need ~10^4 steps to reach lambda ~20).
eps: [0.0, 0.01, 0.05, 0.1]
seeds: 3
