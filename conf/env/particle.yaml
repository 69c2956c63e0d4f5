# 2-D particle, u coordinate sensitive (paper 5.4 and the "2d Control" table).
defaults:
  - particle_schema
  - _self_

kind: particle
horizon: 10
noise_std: 0.5
init_std: 1.0
impulse: 1.0
dt: 0.5
