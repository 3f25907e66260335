"""Failsafes: offboard setpoints that stop, a ground station that goes quiet, a flat battery,
the geofence."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore
from .fence import Zone, breach, zones
from .flavors import LAND, OFFBOARD, RTL
from .mission import Item
from .modes import Modes
from .navigation import Guidance
from .vehicle import battery_remaining


class Failsafes:
    """Checked every physics step while armed; each acts once per loss."""

    def __init__(self, core: AutopilotCore, guidance: Guidance, modes: Modes) -> None:
        self.core = core
        self.guidance = guidance
        self.modes = modes
        self.gcs_heartbeat_t: float | None = None
        """Simulated time of the last ground-station HEARTBEAT (None: never had one)."""
        self._gcs_heartbeat_clock = 0.0  # the same, on the ground stations' clock
        self._gcs_lost = False
        self.fence_zones: list[Zone] = []

    def fence_changed(self, items: list[Item]) -> None:
        geo = self.core.geo
        self.fence_zones = zones(items, lambda lat, lon: geo.to_enu(lat, lon, geo.alt_m)[:2])

    def gcs_heartbeat(self) -> None:
        self.gcs_heartbeat_t = self.core.t
        self._gcs_heartbeat_clock = self.core.gcs_now()
        self._gcs_lost = False
        if self.core.failsafe == "gcs":
            self.core.failsafe = None

    def update(self) -> None:
        core = self.core
        offboard_loss = core.flavor.offboard_loss(core.params) \
            if core.behaviour == OFFBOARD else None
        if offboard_loss is not None:
            timeout, action = offboard_loss
            if self.guidance.setpoints_lost(timeout):
                self._act("offboard", action, "offboard control lost")
        if self.gcs_heartbeat_t is not None and not self._gcs_lost:
            gcs_timeout, gcs_action = core.flavor.gcs_loss(core.params)
            if core.gcs_now() - self._gcs_heartbeat_clock > gcs_timeout:
                self._gcs_lost = True
                if gcs_action is not None and not core.vehicle.on_ground and \
                        core.behaviour not in (RTL, LAND):
                    self._act("gcs", gcs_action, "GCS connection lost")
        if not core.vehicle.on_ground and battery_remaining(core.vehicle, core.vparams) < 0.05 \
                and core.behaviour != LAND and core.failsafe != "battery":
            self._act("battery", "land", "battery critical")
        self._check_fence()

    def _check_fence(self) -> None:
        """Once per breach (until back inside): said, then the flavor's action."""
        core = self.core
        rule = core.flavor.fence_rule(core.params)
        if rule is None or core.vehicle.on_ground:
            core.fence_breached = False
            return
        x, y, z = core.here()
        if rule.predict:  # PX4 GF_PREDICT: where it would stop, braking at its acceleration
            vx, vy, _ = core.vehicle.velocity_enu
            speed = math.hypot(vx, vy)
            ahead = speed / (2.0 * core.vparams.max_accel_m_s2)  # braking distance / speed
            x, y = x + vx * ahead, y + vy * ahead
        hx, hy, hz = core.home_enu or core.here()
        outside = ((rule.polygons and breach(self.fence_zones, x, y))
                   or (rule.max_altitude_m is not None and z - hz > rule.max_altitude_m)
                   or (rule.home_radius_m is not None and
                       math.hypot(x - hx, y - hy) > rule.home_radius_m))
        if outside and not core.fence_breached:
            core.statustext(mavlink.MAV_SEVERITY_CRITICAL, rule.breach_text)
            if rule.action is not None and core.behaviour not in (RTL, LAND):
                self._act("fence", rule.action, "geofence breached")
        core.fence_breached = outside

    def _act(self, kind: str, action: str, why: str) -> None:
        core = self.core
        if action == "disarm":
            core.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}, disarming")
            self.modes.disarm(why, force=True)
            return
        mode = {"hold": core.flavor.hold_mode, "rtl": core.flavor.rtl_mode,
                "land": core.flavor.land_mode}[action]
        self.modes.enter_mode(mode)
        core.failsafe = kind if core.armed else None
        core.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}, switching to {mode}")
