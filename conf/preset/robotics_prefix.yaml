# @package _global_
# The session 53 ant recipe on top of robotics_fast: `mipriv sweep ant --eps 0.001,0.01,0.1 +preset=robotics_prefix`.
# Not the paper's Algorithm 3: the training predictor reads the episode's whole action prefix a_1:t
# (mi.context=episode: the quantity the evaluation measures), each action before tanh (mi.pre_tanh) and
# standardised per timestep by running batch statistics (mi.standardize); one k-step unroll per 32 gradient
# steps (2 iterations), held, with the PID stepping on the held steps too (session 51's GPU schedule). On the
# turning ant at eps 0.001 (4 seeds, 430 iterations) it read full MI 0.007 on average where the window recipe
# read 0.060, and earned 72 against 138 (window) and 118 (u-blind): private, but below ignoring u
# (benchmarks/RESULTS.md, session 53). The evaluation reads standardised actions on 4,096 episodes.
defaults:
  - robotics_fast
  - _self_

mi:
  every: 32
  hold_pid: true
  context: episode
  standardize: true
  pre_tanh: true
  eval_standardize: true
train:
  log_every: 10
eval:
  episodes: 4096
