# Primary config. `mipriv run EXP` selects experiment=EXP; every node is typed by the
# schemas in mipriv/config.py, so mistyped keys or values are rejected by Hydra.
defaults:
  - base_config
  - env: vpn
  - estimator: model_based
  - launcher: inline
  - experiment: vpn
  - _self_

hydra:
  run:
    dir: outputs/${name}/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: outputs/sweeps/${name}/${now:%Y-%m-%d_%H-%M-%S-%f}
