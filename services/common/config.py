"""Load YAML configuration files into validated pydantic models.

Every error names the file and the field, e.g.
``deploy/gains.yaml: impedance.mass: Input should be greater than 0``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)

#: The repository's ``deploy/`` folder, where the shipped robot, gains and deploy files live.
DEPLOY_DIR = Path(__file__).resolve().parents[2] / "deploy"


class ConfigError(ValueError):
    """A configuration file is missing, unreadable or invalid; the message names file and field."""


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def format_validation_error(path: Path | str, err: ValidationError) -> str:
    """Render a pydantic error as ``file: field: message`` lines."""
    lines = [f"{path}: {_loc(e['loc'])}: {e['msg']}" for e in err.errors()]
    return "\n".join(lines)


def read_yaml(path: Path | str) -> Any:
    """Read a YAML file; raise :class:`ConfigError` naming the file on any failure."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc


def load_model(path: Path | str, model: type[M]) -> M:
    """Read ``path`` and validate it as ``model``; errors name the file and the field."""
    data = read_yaml(path)
    if data is None:
        data = {}
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(path, exc)) from None


def load_section(path: Path | str, section: str, model: type[M]) -> M:
    """Read one top-level ``section`` of the YAML file ``path`` and validate it as ``model``.

    A service loads only its own section of the gains file this way; errors name the file
    and ``section.field``.
    """
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: (top level): expected a mapping of sections, got {type(data).__name__}")
    if section not in data:
        raise ConfigError(f"{path}: {section}: section missing")
    try:
        return model.model_validate(data[section] or {})
    except ValidationError as exc:
        lines = [f"{path}: {section}.{_loc(e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ConfigError("\n".join(lines)) from None
