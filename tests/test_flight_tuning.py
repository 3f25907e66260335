"""The autopilot parameters around a flight, and home's altitude as the recording uses it."""

from __future__ import annotations

import pytest
from helpers import MISSIONS

from gcs_planner.flight.backend import VehicleState
from gcs_planner.flight.tuning import (
    PX4_OFFBOARD_ACCEL_M_S2,
    PX4_OFFBOARD_SPEED_SHARE,
    capped_limits,
    flight_parameters,
    offboard_velocity_gain,
    reported_parameters,
    timing_limits,
)
from gcs_planner.mission import load_mission


def test_only_limits_slower_than_the_mission_cap_it() -> None:
    mission = load_mission(MISSIONS / "env1.yaml")  # 8 m/s, climb 3, descent 2
    # PX4's defaults: 12 m/s horizontally (faster: kept), 3 up (same), 1.5 down (slower).
    px4 = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5}
    assert capped_limits("px4", mission, px4) == {"max_descent_m_s": 1.5}
    # ArduPilot counts centimetres per second.
    ardupilot = {"WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0}
    assert capped_limits("ardupilot", mission, ardupilot) == {"max_climb_m_s": 2.5,
                                                              "max_descent_m_s": 1.5}
    assert capped_limits("px4", mission, {"MPC_Z_VEL_MAX_DN": 0.0}) == {}  # unset: no cap


def test_mission_mode_sets_the_corner_parameters_in_the_autopilots_units() -> None:
    offboard = load_mission(MISSIONS / "env2.yaml").with_overrides(link={"mode": "offboard"})
    mission = offboard.with_overrides(link={"mode": "mission"})
    assert flight_parameters("ardupilot", offboard) == {} == flight_parameters("px4", offboard)
    assert flight_parameters("ardupilot", mission) == {"WPNAV_ACCEL": 300.0,
                                                       "WPNAV_RADIUS": 200.0}
    assert flight_parameters("px4", mission) == {"MPC_ACC_HOR": 3.0, "NAV_ACC_RAD": 2.0}
    assert "MPC_JERK_AUTO" in reported_parameters("px4", mission)
    assert reported_parameters("px4", offboard) == ()


def test_home_altitude_is_frozen_once_armed() -> None:
    state = VehicleState()
    state.set_home_altitude(2499.6)
    state.set_home_altitude(2499.8)  # on the ground: the latest
    state.armed = True
    state.set_home_altitude(2498.4)  # PX4's in-flight correction: ignored
    assert state.home_amsl_m == 2499.8


def test_px4_plans_descend_slower_than_its_descent_limit() -> None:
    mission = load_mission(MISSIONS / "env1.yaml").with_overrides(  # descent 2 m/s
        link={"mode": "mission"})
    # As the real PX4 ships: both 1.5 m/s; the plan descends at two thirds of the limit.
    as_shipped = {"MPC_Z_V_AUTO_DN": 1.5, "MPC_Z_VEL_MAX_DN": 1.5}
    assert timing_limits("px4", mission, as_shipped) == {"max_descent_m_s": pytest.approx(1.0)}
    slower = {"MPC_Z_V_AUTO_DN": 0.8, "MPC_Z_VEL_MAX_DN": 1.5}  # its automatic descent speed
    assert timing_limits("px4", mission, slower) == {"max_descent_m_s": 0.8}
    assert timing_limits("px4", mission, {"MPC_Z_V_AUTO_DN": 3.0}) == {}  # faster: not used
    assert timing_limits("px4", mission, {}) == {} == timing_limits("ardupilot", mission,
                                                                     {"MPC_Z_V_AUTO_DN": 1.0})


def test_px4_offboard_plans_are_timed_with_the_acceleration_its_velocity_loop_follows() -> None:
    offboard = load_mission(MISSIONS / "env1.yaml").with_overrides(link={"mode": "offboard"})
    assert offboard.vehicle.max_accel_m_s2 > PX4_OFFBOARD_ACCEL_M_S2
    top = PX4_OFFBOARD_SPEED_SHARE * offboard.vehicle.max_speed_m_s
    assert timing_limits("px4", offboard, {}) == {"max_accel_m_s2": PX4_OFFBOARD_ACCEL_M_S2,
                                                  "max_speed_m_s": top}
    assert timing_limits("ardupilot", offboard, {}) == {}
    gentle = offboard.with_overrides(vehicle={"max_accel_m_s2": 1.0})
    assert timing_limits("px4", gentle, {}) == {"max_speed_m_s": top}  # accel: not raised
    assert offboard_velocity_gain("px4") > 0 == offboard_velocity_gain("ardupilot")
