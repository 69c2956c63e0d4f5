# @package _global_
# Paper section 5.2: ours (lambda=0, lambda=1) vs DPQL (sigma = 0.1, 5.0) on the VPN, n=4.
defaults:
  - vpn
  - _self_

name: dpql-compare
seeds: 5
arms:
  unconstrained:
    label: ours_lambda=0
  constrained:
    label: ours_lambda=1
dpql:
  sigmas: [0.1, 5.0]
