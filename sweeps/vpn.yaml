# Default budget sweep for `mipriv sweep vpn` (used when --eps / --seeds are not given).
eps: [0.0, 0.05, 0.2, 0.5, 1.4]
seeds: 5
