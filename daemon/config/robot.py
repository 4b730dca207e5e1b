"""Robot adapter configuration (owned by adapters/robot)."""

from __future__ import annotations

from pydantic import Field

from daemon.config.base import Section


class RobotConfig(Section):
    stale_after_s: float = Field(0.5, gt=0, le=60, description="stop smoothly when no decision for this long")
