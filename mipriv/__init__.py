"""mipriv: privacy-constrained policies via mutual-information regularised policy gradients.

Reference implementation of Cundy, Desai & Ermon (AISTATS 2024) in JAX.
"""

__version__ = "0.1.0"
