"""One pydantic configuration tree, loaded once (from ``config.yaml``) and passed down.

Environment variables override keys: ``INTENTD__BUS__CONNECT='["tcp/router:7447"]'`` sets
``bus.connect`` (double underscore between levels, value parsed as YAML).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError

from daemon.config.base import Section
from daemon.config.bus import BusConfig
from daemon.config.engine import (
    ClassifierConfig,
    DecisionConfig,
    DspConfig,
    EngineConfig,
    FeatureConfig,
)
from daemon.config.monitor import MonitorConfig
from daemon.config.robot import RobotConfig
from daemon.config.service import ServiceConfig

ENV_PREFIX = "INTENTD__"


class IntentdConfig(Section):
    bus: BusConfig = Field(default_factory=BusConfig, description="Zenoh deployment")
    engine: EngineConfig = Field(default_factory=EngineConfig, description="signal path and classifier")
    service: ServiceConfig = Field(default_factory=ServiceConfig, description="daemon behaviour")
    robot: RobotConfig = Field(default_factory=RobotConfig, description="robot adapter")
    monitor: MonitorConfig = Field(default_factory=MonitorConfig, description="the operator's web page (intentd monitor)")


class ConfigError(ValueError):
    """An invalid configuration: the message names the key and the reason."""


def _apply_env(tree: dict[str, Any], environ: Mapping[str, str]) -> dict[str, Any]:
    for name, raw in environ.items():
        if not name.startswith(ENV_PREFIX):
            continue
        path = [p.lower() for p in name[len(ENV_PREFIX) :].split("__") if p]
        if not path:
            continue
        node = tree
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{name}: {'.'.join(path)} is not inside a section")
            node = child
        try:
            node[path[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{name}: value is not valid YAML: {exc}") from None
    return tree


# Keys that were removed, with what to do instead (refused with this message, not as "unknown key").
REMOVED_KEYS = {
    ("service", "shard"): "service.shard was removed: streams are no longer split by a static shard index; "
    "every daemon and worker joins the membership and takes its share by rendezvous hashing "
    "(docs/scaling.md, 'Migrating from service.shard'). Delete service.shard (and INTENTD__SERVICE__SHARD); "
    "keep service.workers for processes per machine and give each machine its own service.daemon_id",
}


def _check_removed(tree: Mapping[str, Any]) -> None:
    for (section, key), message in REMOVED_KEYS.items():
        node = tree.get(section)
        if isinstance(node, Mapping) and key in node:
            raise ConfigError(message)


def parse_config(tree: Mapping[str, Any] | None, environ: Mapping[str, str] | None = None) -> IntentdConfig:
    """Validate a config tree (plus environment overrides) into an :class:`IntentdConfig`."""
    data = dict(tree or {})
    data = _apply_env(data, os.environ if environ is None else environ)
    _check_removed(data)
    try:
        return IntentdConfig.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"]) or "(root)"
            msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            lines.append(f"{key}: {msg}")
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(lines)) from None


def load_config(path: str | Path | None, environ: Mapping[str, str] | None = None) -> IntentdConfig:
    """Load ``path`` (YAML) or the defaults when ``path`` is None."""
    if path is None:
        return parse_config({}, environ)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if tree is not None and not isinstance(tree, dict):
        raise ConfigError(f"{p}: top level must be a mapping of sections")
    return parse_config(tree, environ)


__all__ = [
    "BusConfig",
    "ClassifierConfig",
    "ConfigError",
    "DecisionConfig",
    "DspConfig",
    "EngineConfig",
    "FeatureConfig",
    "IntentdConfig",
    "MonitorConfig",
    "RobotConfig",
    "ServiceConfig",
    "load_config",
    "parse_config",
]
