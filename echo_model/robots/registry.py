"""Robot registry: name → config → :class:`RobotModel` (URDF found on the search path).

Built-in configs live in ``echo_model/robots/configs/*.yaml``; any other robot is added with
:func:`register_file` (``--robot-config FILE.yaml``) without code. The registry is an explicit
object (:class:`Registry`); the module-level functions use one default instance.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from pathlib import Path

from echo_model.robots.config import RobotConfig, load_config_file
from echo_model.robots.search_path import PathLike, find_urdf
from echo_model.robots.urdf import RobotModel, load_robot

log = logging.getLogger("echo_model.robots.registry")

BUILTIN_DIR = Path(__file__).resolve().parent / "configs"


class UnknownRobotError(KeyError):
    """No config registered under that name."""

    def __init__(self, name: str, known: Iterable[str]) -> None:
        self.name = name
        self.known = sorted(known)
        super().__init__(name)

    def __str__(self) -> str:
        return (f"unknown robot {self.name!r}; registered: {self.known}. "
                f"Add one with --robot-config FILE.yaml (echo_model.robots.register_file).")


class Registry:
    """Robot configs by name, plus a cache of loaded models keyed by (name, URDF path)."""

    def __init__(self, config_dirs: Iterable[Path] = (BUILTIN_DIR,)) -> None:
        self._configs: dict[str, RobotConfig] = {}
        self._models: dict[tuple[str, Path], RobotModel] = {}
        for d in config_dirs:
            for f in sorted(Path(d).glob("*.yaml")):
                self.register(load_config_file(f))

    def register(self, config: RobotConfig) -> str:
        if config.name in self._configs and self._configs[config.name].source != config.source:
            log.info("robot %s: config %s replaces %s", config.name, config.source, self._configs[config.name].source)
        self._configs[config.name] = config
        self._models = {k: v for k, v in self._models.items() if k[0] != config.name}
        return config.name

    def register_file(self, path: PathLike) -> str:
        return self.register(load_config_file(path))

    def names(self) -> list[str]:
        return sorted(self._configs)

    def config(self, name: str) -> RobotConfig:
        if name not in self._configs:
            raise UnknownRobotError(name, self._configs)
        return self._configs[name]

    def get(self, name: str, search_path: PathLike | Iterable[PathLike] | None = None) -> RobotModel:
        """Load robot ``name`` (or a ``*.yaml`` config path, registered on the fly)."""
        if str(name).endswith((".yaml", ".yml")) and Path(name).is_file():
            name = self.register_file(name)
        cfg = self.config(name)
        urdf = find_urdf(cfg.name, cfg.urdf, search_path)
        key = (cfg.name, urdf)
        if key not in self._models:
            self._models[key] = load_robot(cfg, urdf)
            log.info("robot %s: loaded %s (%d joints)", cfg.name, urdf, self._models[key].num_joints)
        return self._models[key]


_DEFAULT: Registry | None = None


def default_registry() -> Registry:
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Registry()
    return _DEFAULT


def get_robot(name: str, search_path: PathLike | Iterable[PathLike] | None = None) -> RobotModel:
    """The robot model for ``name``; see :mod:`echo_model.robots.search_path` for the URDF order."""
    return default_registry().get(name, search_path)


def register_file(path: PathLike) -> str:
    """Register a robot config YAML in the default registry; returns the robot name."""
    return default_registry().register_file(os.fspath(path))


def available() -> list[str]:
    return default_registry().names()
