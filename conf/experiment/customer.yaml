# @package _global_
# Customer service, model-based estimator: per-timestep multipliers control I(a_t;u).
defaults:
  - override /env: customer

name: customer
seeds: 3
policy:
  time_input: true
train:
  epochs: 5000
  batch_size: 12
  lr: 1.0e-4
  critic_lr: 1.0e-3
  entropy_coef: 0.1
  entropy_schedule: linear
  entropy_until: 0.5
  log_every: 100
eval:
  log_episodes: 256
arms:
  free:
    label: lambda=(0,...,0)
    lam: [0.0]
  first:
    label: lambda=(10,0,...,0)
    lam: [10.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  later:
    label: lambda=(0,10,...,10)
    lam: [0.0, 10.0, 10.0, 10.0, 10.0, 10.0]
