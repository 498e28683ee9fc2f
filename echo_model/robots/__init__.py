"""Robots: registry, URDF search path, limits and batched FK (no zenoh, no services)."""

from echo_model.robots.config import RobotConfig, RobotConfigError, RobotLinks, SideLinks
from echo_model.robots.registry import Registry, UnknownRobotError, available, get_robot, register_file
from echo_model.robots.search_path import UrdfNotFoundError, search_dirs
from echo_model.robots.urdf import RobotModel, RobotModelError

__all__ = [
    "RobotConfig", "RobotConfigError", "RobotLinks", "SideLinks", "Registry", "UnknownRobotError",
    "available", "get_robot", "register_file", "UrdfNotFoundError", "search_dirs", "RobotModel",
    "RobotModelError",
]
