name: ant
seed: 0
seeds: 1
env:
  kind: ant
  backend: mjx
  horizon: 100
  rotation_barrier: null
  inline_cholesky: null
  ball_layout: shared
  observe_u: true
policy:
  hidden:
  - 32
  - 32
  critic_hidden:
  - 32
  - 32
  time_input: false
train:
  epochs: 430
  batch_size: 32
  lr: 0.0003
  critic_lr: 0.003
  entropy_coef: 1.0
  entropy_schedule: linear
  entropy_until: 0.5
  log_every: 10
  time_limit_s: 480.0
  init_from: /work/main/.gpu_init/ablind_s57_0
estimator:
  kind: model_based
  variant: marginal
  mi_baseline: true
  pseudocount: 1.0
  leave_one_out: false
  discriminator: tabular
  disc_hidden:
  - 32
  - 32
  disc_lr: 0.01
  disc_steps: 1
lagrange:
  dual_lr: 0.05
  dual_every: 1
  lam_init: 7.0
  lam_max: 100.0
  mi_estimate: plugin_mm
  mi_ema: 0.9
eval:
  episodes: 4096
  log_episodes: 64
  chunk: null
arms:
  eps=0.001:
    label: eps=0.001
    lam:
    - 7.0
    eps:
    - 0.001
only: []
progress: true
checkpoint_every: 20
checkpoint_env: false
snapshot_policies: true
devices: 0
parallel: members
launcher:
  kind: inline
  members_per_job: 1
  folder: null
  timeout_min: 60
  cpus_per_task: 2
  gpus_per_node: 0
  mem_gb: 8.0
  partition: null
  account: null
  qos: null
  additional: {}
  max_parallel: 64
debug:
  nan_at_iteration: -1
  nan_mi_at_iteration: -1
dpql:
  sigmas:
  - 0.1
  - 5.0
  episodes: 1500
  hidden:
  - 32
  - 32
  lr: 0.001
  gamma: 0.9
  truncate: false
  batch_size: 32
  buffer_size: 10000
  target_every: 100
  huber_delta: 1.0
  grad_clip: 1.0
  noise_capacity: 32
  eval_epsilon: 0.0
  eval_paths: 2000
mirl:
  betas:
  - 0.1
  beta_schedule: constant
  beta_final: 100.0
  episodes: 3000
  gamma: 0.9
  lr: 1.0
  lr_exponent: 0.8
  prior_lr: 0.002
model_free:
  enabled: false
  alpha: 0.3
  arms: {}
  predictor_hidden:
  - 64
  - 64
  predictor_lr: 0.001
  predictor_steps: 1
  pseudocount: 1.0
  audit_steps: 600
ppo:
  num_envs: 1024
  unroll_length: 20
  num_minibatches: 8
  update_epochs: 2
  gamma: 0.95
  gae_lambda: 0.95
  clip_eps: 0.3
  entropy_cost: 0.01
  value_cost: 0.5
  reward_scaling: 5.0
  max_grad_norm: 10.0
  weight_decay: 1.0e-06
  normalize_obs: true
  target_kl: 0.1
  final_kl_warn: 1.0
  lr_final: null
  hidden:
  - 32
  - 32
  - 32
  - 32
  critic_hidden:
  - 256
  - 256
  - 256
  - 256
  - 256
mi:
  enabled: true
  k: 10
  rollouts: 4096
  windows: 256
  every: 32
  hold: true
  hold_pid: true
  predictor_every: 1
  remat: false
  d_model: 64
  num_heads: 4
  num_layers: 2
  dropout: 0.1
  predictor_precision: null
  max_grad_norm: null
  predictor_lr: null
  context: episode
  standardize: true
  standardize_momentum: 0.9
  pre_tanh: true
  scale_grad: true
  grad_halves: true
  sequences: 32
  term: likelihood
  grad_temperature: 1.0
  kp: 1.0
  ki: 0.1
  kd: 0.001
  grad_norm_ks: []
  eval_steps: 1000
  eval_d_model: 64
  eval_layers: 2
  eval_lr: 0.0003
  eval_validation: 0.25
  eval_standardize: true
  eval_min_episodes: 2048
