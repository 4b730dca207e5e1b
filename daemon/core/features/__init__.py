"""Covariance features: incremental sliding covariance, regularisation, tangent space."""

from daemon.core.features.covariance import (
    RankTwoSteps,
    SlidingCovariance,
    covariance_from_sums,
    regularize,
    replacement_kernel,
    ridge,
    window_covariance,
)
from daemon.core.features.incremental import IncrementalTangent
from daemon.core.features.tangent import (
    TangentSpace,
    positive_definite,
    spd_function,
    unupper,
    upper,
)

__all__ = [
    "IncrementalTangent",
    "RankTwoSteps",
    "SlidingCovariance",
    "TangentSpace",
    "covariance_from_sums",
    "positive_definite",
    "regularize",
    "replacement_kernel",
    "ridge",
    "spd_function",
    "unupper",
    "upper",
    "window_covariance",
]
