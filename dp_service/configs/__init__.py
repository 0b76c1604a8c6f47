"""Shipped controller configurations (gains and guards per vehicle), loadable by name."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dp_service.controller import ControllerConfig

__all__ = ["builtin_controller_configs", "controller_config_path", "load_controller_config"]


def builtin_controller_configs() -> list[str]:
    """Names of the configs shipped next to this file."""
    folder = resources.files("dp_service") / "configs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def controller_config_path(name_or_path: str | Path) -> Path:
    """Resolve a built-in config name (``bluerov2_heavy``) or a path."""
    s = str(name_or_path)
    if not s.endswith(".toml") and s in builtin_controller_configs():
        return Path(str(resources.files("dp_service") / "configs" / f"{s}.toml"))
    return Path(s)


def load_controller_config(name_or_path: str | Path) -> ControllerConfig:
    """Load a built-in controller config by name or a config file by path."""
    from dp_service.controller import ControllerConfig

    return ControllerConfig.from_toml(controller_config_path(name_or_path))
