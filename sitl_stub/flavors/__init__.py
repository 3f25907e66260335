"""What differs between the PX4 and ArduPilot Copter flavors (`base`: the `Flavor` interface
and what both share; `px4` and `ardupilot`: one autopilot each). `FLAVORS` by name; the rest
of the stub asks its flavor instead of testing which autopilot it is.
"""

from __future__ import annotations

from .ardupilot import ARDUPILOT_CORNER_RADIUS_M, ArduPilot
from .base import (
    DATA_STREAM_GROUPS,
    HOLD,
    LAND,
    MANUAL,
    MISSION,
    OFFBOARD,
    RTL,
    STREAMABLE,
    TAKEOFF,
    FenceRule,
    Flavor,
    ParamSpec,
    ParamStore,
    StoredItem,
)
from .px4 import Px4

__all__ = ["ARDUPILOT_CORNER_RADIUS_M", "DATA_STREAM_GROUPS", "FLAVORS", "HOLD", "LAND",
           "MANUAL", "MISSION", "OFFBOARD", "RTL", "STREAMABLE", "TAKEOFF", "ArduPilot",
           "FenceRule", "Flavor", "ParamSpec", "ParamStore", "Px4", "StoredItem"]

FLAVORS: dict[str, Flavor] = {flavor.name: flavor for flavor in (Px4(), ArduPilot())}
