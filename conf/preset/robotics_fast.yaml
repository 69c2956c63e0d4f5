# @package _global_
# Throughput/compile settings for a short GPU budget: `mipriv sweep ant +preset=robotics_fast ...`.
# Not Algorithm 3 verbatim: the k-step reverse-mode unroll (sequential, latency-bound on a GPU) runs
# once per epoch (every 8th of the 16 gradient steps) with 8x the start states, i.e. as many simulated
# rollouts per iteration as r=128 on every step; a smaller predictor (2 x 64 instead of 6 x 256) and
# no mid-run checkpoints (a checkpoint holds every env's MJX state). On an H100 the paper-sized MI
# program did not finish compiling in 370 s (ant, mjx, 5 sweep members); see README.
ppo:
  num_envs: 1024
  num_minibatches: 8
  update_epochs: 2
mi:
  every: 8
  rollouts: 1024
  d_model: 64
  num_layers: 2
checkpoint_every: 100000
eval:
  episodes: 1024
