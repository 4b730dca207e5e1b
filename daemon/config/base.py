"""Base class of every configuration section: typed, bounded, documented, strict."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """Unknown keys are refused; every field has a type, default, bounds and a description."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
