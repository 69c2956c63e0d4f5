# Model-based score-function estimator of grad I(a_t;u_t) (paper eq. 4, Algorithm 1).
kind: model_based
variant: marginal  # marginal | resampled | paper | reinforce (see mipriv/estimators/model_based.py)
mi_baseline: true
pseudocount: 1.0  # Laplace smoothing of the (a_t,u_t) table: without it most constrained seeds stop at "same mirror" (6.25)
leave_one_out: false
