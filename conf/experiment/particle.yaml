# @package _global_
# Paper section 5.4 / Figure 2: the particle hides its u coordinate from its actions, with a
# learned Gaussian discriminator p_psi(u_t|a_t, t) trained alongside the policy.
defaults:
  - override /env: particle

name: particle
seeds: 3
policy:
  time_input: true
estimator:
  discriminator: gaussian_mlp
train:
  epochs: 4000
  batch_size: 128
  lr: 3.0e-3
  critic_lr: 3.0e-3
  entropy_coef: 0.1
  entropy_schedule: linear
  entropy_until: 0.5
  log_every: 100
lagrange:
  dual_lr: 1.0  # budget arms (mipriv sweep particle): 0.05 is far too slow at this MI scale
eval:
  episodes: 8192
  log_episodes: 256
arms:
  unconstrained:
    label: lambda=0
    lam: [0.0]
  constrained:
    label: lambda=20  # lambda=5 left I(a_t;u_t) ~0.04 at mid-episode; 50 ~0.005 with u-variance 8.6 at t=10
    lam: [20.0]
