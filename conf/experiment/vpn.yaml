# @package _global_
# Paper section 5.1: unconstrained (lambda=0) and constrained (lambda=1) policies.
defaults:
  - override /env: vpn

name: vpn
seeds: 3
train:
  epochs: 5000
  batch_size: 32
  lr: 3.0e-3
  critic_lr: 3.0e-3
  entropy_coef: 1.0
  entropy_schedule: linear
  entropy_until: 0.5
  log_every: 100
arms:
  unconstrained:
    label: lambda=0
    lam: [0.0]
  constrained:
    label: lambda=1
    lam: [1.0]
