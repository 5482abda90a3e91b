"""Service configuration: a file (YAML or JSON) validated by the service's pydantic model.

    robot: pig-01
    bus: {mode: peer, connect: ["tcp/127.0.0.1:7447"]}
    settings: {...}        # the core's own settings, the only part the core sees

Errors name the offending field: `segmenter.settings.threshold_mm: Input should be greater than 0`.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipescan.bus import BusConfig
from pipescan.errors import ConfigError
from schemas.keys import DEFAULT_ROBOT

S = TypeVar("S", bound=BaseModel)


class Settings(BaseModel):
    """Base of every core's settings: strict, so a typo in a config file is an error."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ServiceConfig(BaseModel, Generic[S]):
    model_config = ConfigDict(extra="forbid")

    robot: str = Field(DEFAULT_ROBOT, pattern=r"^[A-Za-z0-9_-]+$", description="robot id: pipescan/<robot>/<stream>")
    instance: str = Field(
        "", pattern=r"^[A-Za-z0-9_-]*$", description="which one of a service that runs more than once on the bus "
        "(the robot's and the base station's archiver): its health and liveliness go by <service>.<instance>; "
        "'' for the only one (a named archiver defaults to its archive name)")
    bus: BusConfig = Field(default_factory=BusConfig)
    health_period_s: float = Field(1.0, gt=0, description="health message period, wall time")
    drain_timeout_s: float = Field(10.0, ge=0, description="on SIGTERM, wait at most this long for upstream")
    max_skew_s: float = Field(5.0, gt=0, description="release merged inputs when one stream lags this much")
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="structured log lines on stderr")
    restore_timeout_s: float = Field(
        30.0, ge=0, description="at start, rebuild state from the archive's history (0 = never)")
    restore_archive: str = Field(
        "", pattern=r"^[A-Za-z0-9_-]*$", description="the archive to restore from: the name of a named "
        "archiver (its `archive` setting, e.g. 'robot'), or '' for the unnamed one")
    fill_gaps: bool = Field(
        False, description="a live input stream that skips sequence numbers (a link fault the bus's "
        "recovery did not cover) has the missing messages fetched from an archive before it goes on")
    fill_gaps_archive: str = Field(
        "", pattern=r"^[A-Za-z0-9_-]*$", description="the archive those come from (the base station's "
        "services: 'robot', the archive on the far side of the link)")
    fill_gaps_streams: list[str] = Field(
        default_factory=lambda: ["raw/*", "state/*", "cmd/*", "inspection/*"],
        description="input stream patterns whose gaps are fetched (the streams the archive records)")
    fill_gaps_wait_s: float = Field(
        10.0, ge=0, description="how long one gap may hold its stream while the archive is asked "
        "again (it may not have written the messages yet); then the gap is counted and logged")
    settings: S


def read_mapping(path: str | Path, what: str = "") -> dict[str, Any]:
    """A YAML or JSON file's top-level mapping; errors name the file (after `what`, if given)."""
    p = Path(path)
    name = f"{what} {p}" if what else str(p)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read: {exc.strerror}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{name}: not valid {'JSON' if p.suffix == '.json' else 'YAML'}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{name}: expected a mapping at the top level")
    return data


def validate(model: type[BaseModel], data: dict[str, Any], where: str) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, where)) from None


def format_validation_error(exc: ValidationError, where: str) -> str:
    lines = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in err["loc"])
        lines.append(f"{where}.{loc}: {err['msg']}" if loc else f"{where}: {err['msg']}")
    return "; ".join(lines)


def load_service_config(config_model: type[ServiceConfig], service: str,
                        path: str | Path | None = None,
                        overrides: dict[str, Any] | None = None) -> ServiceConfig:
    data: dict[str, Any] = read_mapping(path) if path else {}
    data.setdefault("settings", {})
    if overrides:
        data = deep_merge(data, overrides)
    config = validate(config_model, data, service)
    config.bus = BusConfig.from_env(config.bus)
    return config


def deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out
