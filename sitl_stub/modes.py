"""Modes and arming: what may be entered or armed now, what entering a mode resets, and the
automatic disarm on the ground."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .core import AutopilotCore
from .flavors import MANUAL, MISSION, OFFBOARD
from .navigation import Guidance, MissionExecutor
from .telemetry import Telemetry


class Modes:
    """Mode changes, arming and disarming, by the flavor's rules."""

    def __init__(self, core: AutopilotCore, guidance: Guidance, mission: MissionExecutor,
                 telemetry: Telemetry) -> None:
        self.core = core
        self.guidance = guidance
        self.mission = mission
        self.telemetry = telemetry

    def arm(self, force: bool) -> int:
        """Returns the MAV_RESULT."""
        core = self.core
        if core.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force:
            reason = None
            if not core.estimator_ready:
                reason = core.flavor.arm_no_estimate_text
            elif core.mode in core.flavor.not_armable_modes:
                reason = core.flavor.arm_mode_text
            elif core.behaviour == MISSION and not self.mission.has_mission():
                reason = "Arming denied: no valid mission"
            if reason is not None:
                core.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)
                return core.flavor.arm_rejected_result
        core.armed = True
        core.flew_since_arm = False
        core.landing_done = False
        core.ground_since = core.t
        self.telemetry.set_home(core.here())
        self.guidance.hold_here()
        core.statustext(mavlink.MAV_SEVERITY_INFO, core.flavor.armed_text)
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, reason: str, force: bool = True) -> int:
        """Returns the MAV_RESULT; without `force` only on the ground."""
        core = self.core
        if not core.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force and not core.vehicle.on_ground:
            core.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return core.flavor.mode_rejected_result
        core.armed = False
        core.failsafe = None
        self.guidance.stop()
        self.mission.leg = None
        if core.flavor.rewinds_mission_after_landing and core.landing_done and \
                self.mission.mission_state in (mavlink.MISSION_STATE_COMPLETE,
                                               mavlink.MISSION_STATE_ACTIVE):
            self.mission.rewind()
        core.statustext(mavlink.MAV_SEVERITY_INFO, core.flavor.disarmed_text.format(reason))
        return mavlink.MAV_RESULT_ACCEPTED

    def auto_disarm(self) -> None:
        core = self.core
        reason = core.flavor.auto_disarm_reason(core.params, core.t - core.ground_since,
                                                core.flew_since_arm, core.landing_done,
                                                core.behaviour)
        if reason is not None:
            self.disarm(reason)

    def allowed(self, mode: str) -> str | None:
        """None if the mode can be entered now, else why not."""
        core = self.core
        behaviour = core.flavor.behaviour(mode)
        if behaviour != MANUAL and not core.estimator_ready:
            return "no position estimate"
        if behaviour == MANUAL and core.flavor.manual_refused_when_armed and core.armed:
            return "no RC: position control modes are not available while armed"
        offboard_loss = core.flavor.offboard_loss(core.params) if behaviour == OFFBOARD else None
        if offboard_loss is not None and self.guidance.setpoints_lost(offboard_loss[0]):
            return "no offboard setpoints"
        if behaviour == MISSION and not self.mission.has_mission():
            return "no mission"
        return None

    def set_mode(self, mode: str | None) -> int:
        """A ground station's mode request; returns the MAV_RESULT."""
        core = self.core
        if mode is None:
            return core.flavor.mode_rejected_result
        why = self.allowed(mode)
        if why is not None:
            core.statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change to {mode} refused: {why}")
            return core.flavor.mode_rejected_result
        core.failsafe = None
        self.enter_mode(mode)
        return mavlink.MAV_RESULT_ACCEPTED

    def enter_mode(self, mode: str) -> None:
        core = self.core
        previous = core.behaviour
        core.mode = mode
        behaviour = core.behaviour
        if behaviour == previous and behaviour != MISSION:
            return
        if previous == MISSION:
            self.mission.pause()
        self.guidance.mode_changed(previous, behaviour)
        if behaviour == MISSION:
            self.mission.restart_if_done()

    def mission_changed(self, mission_type: int) -> None:
        """The mission server stored a new list of `mission_type`."""
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        self.mission.changed()
        if self.core.behaviour == MISSION and not self.mission.has_mission():
            self.enter_mode(self.core.flavor.hold_mode)
