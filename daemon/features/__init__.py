"""Covariance features: incremental sliding covariance, regularisation, tangent space."""

from daemon.features.covariance import (
    SlidingCovariance,
    covariance_from_sums,
    regularize,
    window_covariance,
)
from daemon.features.tangent import TangentSpace, spd_function, unupper, upper

__all__ = [
    "SlidingCovariance",
    "TangentSpace",
    "covariance_from_sums",
    "regularize",
    "spd_function",
    "unupper",
    "upper",
    "window_covariance",
]
