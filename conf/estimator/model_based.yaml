# Model-based score-function estimator of grad I(a_t;u_t) (paper eq. 4, Algorithm 1).
kind: model_based
variant: marginal  # marginal | resampled | paper | reinforce (see mipriv/estimators/model_based.py)
mi_baseline: true
pseudocount: 0.0
