"""Failsafes: offboard setpoints that stop, a ground station that goes quiet, a flat battery."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore
from .flavors import LAND, OFFBOARD, RTL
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
            last = self.guidance.last_setpoint_t
            if last is None or core.t - last > timeout:
                self._act("offboard", action, "offboard control lost")
        if self.gcs_heartbeat_t is not None and not self._gcs_lost:
            timeout, action = core.flavor.gcs_loss(core.params)
            if core.gcs_now() - self._gcs_heartbeat_clock > timeout:
                self._gcs_lost = True
                if action is not None and not core.vehicle.on_ground and \
                        core.behaviour not in (RTL, LAND):
                    self._act("gcs", action, "GCS connection lost")
        if not core.vehicle.on_ground and battery_remaining(core.vehicle, core.vparams) < 0.05 \
                and core.behaviour != LAND and core.failsafe != "battery":
            self._act("battery", "land", "battery critical")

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
