"""A kinematic vehicle that answers MAVLink like PX4 or ArduPilot (the built-in SITL).

Independent of gcs_planner. Public pieces (imported lazily, so `sitl_stub.cli` stays light):
`Sitl`, `SitlConfig`, `ThreadedSitl`, `run_sitl` (server), `FaultSettings` (transport),
`Autopilot` (autopilot), `AutopilotSettings` (core), `SitlError` (world), `SitlSettings`
(settings: the command line's options as a typed value, which builds a `SitlConfig`); the pure
kinematics in `sitl_stub.vehicle`.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the real types for type checkers; at run time `__getattr__` imports them
    from .autopilot import Autopilot as Autopilot
    from .core import AutopilotSettings as AutopilotSettings
    from .server import Sitl as Sitl
    from .server import SitlConfig as SitlConfig
    from .server import ThreadedSitl as ThreadedSitl
    from .server import run_sitl as run_sitl
    from .settings import SitlSettings as SitlSettings
    from .transport import FaultSettings as FaultSettings
    from .world import SitlError as SitlError

_EXPORTS = {
    "Sitl": "server", "SitlConfig": "server", "ThreadedSitl": "server", "run_sitl": "server",
    "FaultSettings": "transport", "Autopilot": "autopilot", "AutopilotSettings": "core",
    "SitlError": "world", "SitlSettings": "settings",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'sitl_stub' has no attribute {name!r}")
