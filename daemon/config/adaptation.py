"""Live-path robustness (issue 8): online Riemannian potato and unsupervised re-centring.

See ``docs/adaptation.md`` for the update rules and the benchmark behind the defaults.
"""

from __future__ import annotations

from pydantic import Field

from daemon.config.base import Section


class ArtifactConfig(Section):
    enabled: bool = Field(
        False, description="online Riemannian potato: abstain (reason artifact) on windows far from the clean centre"
    )
    threshold: float = Field(
        3.0, gt=0, le=50, description="z-score of the log Riemannian distance above which a window is an artifact"
    )
    calibration_s: float = Field(
        20.0, ge=1, le=600,
        description="seconds of complete windows whose robust (median/MAD) log-distance statistics start the potato",
    )
    rate: float = Field(
        0.002, ge=0, le=1,
        description="per-sample update rate of the centre and of the distance statistics from clean windows (0 = frozen)",
    )


class AdaptationConfig(Section):
    enabled: bool = Field(
        False, description="unsupervised re-centring of the tangent-space reference on the incoming session"
    )
    rate: float = Field(
        0.02, ge=0, le=1,
        description="geodesic step alpha of a class mean towards the mean of each accepted block (0 = frozen)",
    )
    every: int = Field(
        16, ge=1, le=4096, description="update the session reference every N samples (one eigh per update, not per sample)"
    )
    confidence: float = Field(
        0.6, ge=0.5, le=1.0,
        description="a window updates the mean of its predicted class only when max p exceeds this (class balance guard)",
    )
