# multi-pusher: Brax pusher with a second ball; u = the active ball (paper 5.5).
defaults:
  - robotics_schema
  - _self_

kind: pusher
backend: mjx  # mjx | generalized | positional
horizon: 100  # episode length (paper PPO table)
