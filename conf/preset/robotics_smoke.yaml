# @package _global_
# Tiny robotics configuration for CPU smoke runs and CI: `mipriv run ant +preset=robotics_smoke`.
env:
  horizon: 10
train:
  epochs: 2
  log_every: 1
checkpoint_every: 1
checkpoint_env: false  # as robotics_fast
ppo:
  num_envs: 4
  unroll_length: 4
  num_minibatches: 2
  update_epochs: 1
  hidden: [16]
  critic_hidden: [16]
mi:
  k: 2
  rollouts: 2
  windows: 4
  d_model: 8
  num_heads: 2
  num_layers: 1
  eval_steps: 5
  eval_d_model: 8
  eval_layers: 1
eval:
  episodes: 4
  log_episodes: 2
