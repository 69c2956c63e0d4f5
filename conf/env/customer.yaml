# Customer service (paper appendix "Controlling Individual Timesteps' Mutual Information").
defaults:
  - customer_schema
  - _self_

kind: customer
horizon: 6
separation: 2.0
init_std: 0.5
noise_std: 0.5
alpha: 0.0
