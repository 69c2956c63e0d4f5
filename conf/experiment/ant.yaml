# @package _global_
# turning-ant, reparameterised MI-constrained PPO (paper 5.5, Algorithms 3-4, PPO table).
# Sized for one H100 (about 5 min per run); the paper trained for 5e9 env steps.
# Tiny CPU smoke run: add +preset=robotics_smoke.
defaults:
  - override /env: ant

name: ant
seeds: 1
train:
  epochs: 200  # PPO iterations of num_envs x unroll_length env steps (2048 x 20 = 41k)
  lr: 3.0e-4
  log_every: 10
checkpoint_every: 50
ppo:
  num_envs: 2048
  unroll_length: 20
  num_minibatches: 16
  update_epochs: 4
  gamma: 0.95
  entropy_cost: 1.0e-2
  reward_scaling: 5.0
  max_grad_norm: 10.0
  weight_decay: 1.0e-6
mi:
  k: 10
  rollouts: 128
eval:
  episodes: 2048  # half train the fresh full-trajectory predictor, half score it
  log_episodes: 64
arms:
  unconstrained:
    label: unconstrained
    lam: [0.0]
  constrained:
    label: constrained
    lam: [0.0]
    eps: [0.01]
