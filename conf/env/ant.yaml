# turning-ant: Brax ant, forward reward along x (u=1) or y (u=0) (paper 5.5).
defaults:
  - robotics_schema
  - _self_

kind: ant
backend: mjx  # mjx | generalized | positional
horizon: 100  # episode length (paper PPO table)
