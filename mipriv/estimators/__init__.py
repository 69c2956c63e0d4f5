"""MI gradient estimators and the discriminators they use."""

from mipriv.estimators.discriminators import (
    GaussianMLPDiscriminator,
    TabularDiscriminator,
    gaussian_mi,
    make_discriminator,
    tabular_log_ratio,
)
from mipriv.estimators.model_based import (
    VARIANTS,
    model_based_mi_surrogate,
    reward_surrogate,
    transition_log_marginal,
)

__all__ = ["VARIANTS", "GaussianMLPDiscriminator", "TabularDiscriminator", "gaussian_mi", "make_discriminator",
           "model_based_mi_surrogate", "reward_surrogate", "tabular_log_ratio", "transition_log_marginal"]
