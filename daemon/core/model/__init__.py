"""Model artifact: versioned, verified data (npz + JSON), never pickle."""

from daemon.core.model.artifact import (
    ArtifactError,
    Model,
    RestStage,
    load_model,
    save_model,
    validate_model,
    with_id,
)

__all__ = ["ArtifactError", "Model", "RestStage", "load_model", "save_model", "validate_model", "with_id"]
