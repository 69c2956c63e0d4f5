# @package _global_
# Throughput/compile settings for a short GPU budget: `mipriv sweep ant +preset=robotics_fast ...`.
# Not Algorithm 3 verbatim: the k-step reverse-mode unroll (sequential, latency-bound on a GPU) runs
# once per epoch (every 8th of the 16 gradient steps) with 8x the start states, i.e. as many simulated
# rollouts per iteration as r=128 on every step, and that MI gradient is held (applied, times the
# current lambda) on the 7 steps after it too (mi.hold: without it the penalty acts on 1/8 of the
# steps; on the toy turning task, fixed lambda = 2, every = 8: MI 0.67 unheld vs 0.04 held); a
# smaller predictor (2 x 64 instead of 6 x 256) and
# checkpoints every 50 iterations without the environments' MJX states (checkpoint_env=false: a
# resumed run restarts its envs; with them a 5-member sweep's checkpoint is ~125 MB). On an H100 the paper-sized MI
# program did not finish compiling in 370 s (ant, mjx, 5 sweep members); see README.
ppo:
  num_envs: 1024
  num_minibatches: 8
  update_epochs: 2
mi:
  every: 8
  hold: true
  rollouts: 1024
  d_model: 64
  num_layers: 2
checkpoint_every: 50
checkpoint_env: false
eval:
  # 2048 (1024 before session 50): on 1024 the ant's fresh predictors stopped early at steps 8-24 of
  # 1000, and seed 3's eps 0.001 policy read full MI 0.028 there but 0.050 on 4096 episodes; under
  # mi.eval_min_episodes (2048) runs warn that the bound is weak. ~15 s more per sweep on an H200
  episodes: 2048
