# @package _global_
# Paper section 5.3: ours (lambda=1) vs MIRL with fixed beta = 0.1 on the VPN, n=4.
defaults:
  - vpn
  - _self_

name: mirl-compare
seeds: 5
only: [constrained]
arms:
  unconstrained:
    label: ours_lambda=0
  constrained:
    label: ours_lambda=1
mirl:
  betas: [0.1]
  beta_schedule: constant
