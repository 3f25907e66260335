"""The validated mission model: one YAML file is the single source of settings."""

from .model import Mission, load_mission

__all__ = ["Mission", "load_mission"]
