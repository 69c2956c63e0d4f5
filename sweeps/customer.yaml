# Default budget sweep for `mipriv sweep customer`.
eps: [0.0, 0.02, 0.05, 0.1, 0.3]
seeds: 3
