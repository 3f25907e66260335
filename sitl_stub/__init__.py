"""A kinematic vehicle that answers MAVLink like PX4 or ArduPilot (the built-in SITL).

Independent of gcs_planner. Public pieces (imported lazily, so `sitl_stub.cli` stays light):
`Sitl`, `SitlConfig`, `ThreadedSitl`, `run_sitl` (server), `FaultSettings` (transport),
`Autopilot` (autopilot), `AutopilotSettings` (core), `SitlError` (world); the pure kinematics in
`sitl_stub.vehicle`.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Sitl": "server", "SitlConfig": "server", "ThreadedSitl": "server", "run_sitl": "server",
    "FaultSettings": "transport", "Autopilot": "autopilot", "AutopilotSettings": "core",
    "SitlError": "world",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'sitl_stub' has no attribute {name!r}")
