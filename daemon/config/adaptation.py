"""Live-path robustness: online Riemannian potato and unsupervised re-centring, on every branch.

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
        3.0, gt=0, le=50,
        description="z-score of a field's log distance (Thompson metric) to its centre above which a window is an artifact",
    )
    calibration_s: float = Field(
        30.0, ge=1, le=600,
        description="seconds of complete windows whose log distances (outliers removed) start the potato's statistics",
    )
    rate: float = Field(
        0.0002, ge=0, le=1,
        description="per-sample update rate of the centre and of the distance statistics from clean windows (0 = frozen)",
    )


class AdaptationConfig(Section):
    enabled: bool = Field(
        False, description="unsupervised re-centring of the tangent-space reference on the incoming session"
    )
    rate: float = Field(
        0.0003, ge=0, le=1,
        description="per accepted window: weight of a window in its class centre (1/rate ~ memory in windows; 0 = frozen)",
    )
    every: int = Field(
        16, ge=1, le=4096,
        description="block length in samples: the session reference and the potato's state update once per block",
    )
    confidence: float = Field(
        0.6, ge=0.5, le=1.0,
        description="a window updates the mean of its predicted class only when max p exceeds this (class balance guard)",
    )
