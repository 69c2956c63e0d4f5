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
# Model-free arms (Algorithm 2) on the variant where u drives the dynamics (alpha = 0.3),
# trained after the arms above into RUN/model_free/; constraint on I(tau_a, tau_x; tau_u).
model_free:
  enabled: true
  alpha: 0.3
  arms:
    free:
      label: model_free_unconstrained
      lam: [0.0]
    constrained:
      label: model_free_lambda=10
      lam: [10.0]
