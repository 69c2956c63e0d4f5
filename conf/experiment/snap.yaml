# @package _global_
# SNAP benefit allocation on ACS DC incomes, race protected (paper appendix, SNAP hyperparameter table).
defaults:
  - override /env: snap

env:
  benefit_cost: 0.05  # per grant (reward units); 0 makes 'always give' optimal (see mipriv/envs/snap.py)

name: snap
seeds: 3
policy:
  time_input: true
train:
  epochs: 1000
  batch_size: 128
  lr: 1.0e-3
  critic_lr: 1.0e-3
  entropy_coef: 0.1
  entropy_schedule: linear
  entropy_until: 0.5
  log_every: 100
lagrange:
  dual_lr: 0.5  # budget arms (mipriv sweep snap): I(a_t;u) here is O(0.01), so the default 0.05 moves lambda too slowly
eval:
  log_episodes: 256
arms:
  unconstrained:
    label: lambda=0
    lam: [0.0]
  constrained:
    label: lambda=1
    lam: [1.0]
