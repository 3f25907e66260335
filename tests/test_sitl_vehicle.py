"""Pure kinematics of sitl_stub.vehicle: lag, limits, ground contact, wind, battery."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl_stub.vehicle import (
    Command,
    VehicleParams,
    VehicleState,
    WindModel,
    battery_remaining,
    body_to_enu,
    enu_to_body,
    step,
)

DT = 0.01
FAST = VehicleParams(max_accel_m_s2=1e6)  # isolates the first-order lag


def fly(state: VehicleState, command: Command, seconds: float, params: VehicleParams = FAST,
        wind=None, ground_z: float = -1e9) -> VehicleState:
    for _ in range(int(round(seconds / DT))):
        state = step(state, command, DT, params, wind, ground_z)
    return state


def airborne(z: float = 10.0) -> VehicleState:
    return VehicleState(position_enu=np.array([0.0, 0.0, z]), on_ground=False)


def test_velocity_follows_command_with_first_order_lag():
    s = fly(airborne(), Command(velocity_enu=(2.0, 0.0, 0.0)), FAST.tau_s)
    assert s.velocity_enu[0] == pytest.approx(2.0 * (1 - math.exp(-1)), abs=0.03)
    s = fly(s, Command(velocity_enu=(2.0, 0.0, 0.0)), 10 * FAST.tau_s)
    assert s.velocity_enu[0] == pytest.approx(2.0, abs=1e-3)


def test_speed_climb_descent_and_acceleration_limits():
    p = VehicleParams(max_speed_m_s=5.0, max_climb_m_s=2.0, max_descent_m_s=1.0,
                      max_accel_m_s2=2.0)
    s = fly(airborne(), Command(velocity_enu=(30.0, 40.0, 10.0)), 0.5, p)
    assert np.hypot(*s.velocity_enu[:2]) == pytest.approx(1.0, abs=0.03)  # 2 m/s2 for 0.5 s
    s = fly(s, Command(velocity_enu=(30.0, 40.0, 10.0)), 10.0, p)
    assert np.hypot(*s.velocity_enu[:2]) == pytest.approx(5.0, abs=1e-6)
    assert s.velocity_enu[0] / s.velocity_enu[1] == pytest.approx(0.75)  # direction kept
    assert s.velocity_enu[2] == pytest.approx(2.0, abs=1e-6)
    s = fly(s, Command(velocity_enu=(0.0, 0.0, -10.0)), 10.0, p)
    assert s.velocity_enu[2] == pytest.approx(-1.0, abs=1e-6)


def test_body_velocity_is_j_of_psi():
    yaw = math.radians(30)
    v = body_to_enu(2.0, 1.0, 0.5, yaw)
    assert v == pytest.approx([2 * math.cos(yaw) - math.sin(yaw),
                               2 * math.sin(yaw) + math.cos(yaw), 0.5])
    assert enu_to_body(v, yaw) == pytest.approx([2.0, 1.0, 0.5])


def test_yaw_rate_limit_and_yaw_target():
    p = VehicleParams(max_yaw_rate_rad_s=math.radians(45))
    s = fly(airborne(), Command(yaw_rate_rad_s=10.0), 3.0, p)
    assert s.yaw_rate_rad_s == pytest.approx(math.radians(45), rel=1e-3)
    s = fly(airborne(), Command(yaw_rad=math.radians(-120)), 10.0, p)
    assert s.yaw_rad == pytest.approx(math.radians(-120), abs=1e-3)
    assert abs(s.yaw_rate_rad_s) < 1e-3


def test_position_target_is_reached_without_overshoot():
    p = VehicleParams(max_speed_m_s=8.0, max_accel_m_s2=3.0)
    s, farthest = airborne(), 0.0
    for _ in range(3000):
        s = step(s, Command(position_enu=(40.0, 0.0, 10.0)), DT, p)
        farthest = max(farthest, s.position_enu[0])
    assert s.position_enu == pytest.approx([40.0, 0.0, 10.0], abs=0.05)
    assert farthest < 40.5


def test_ground_contact_no_sinking_no_sliding():
    s = VehicleState(position_enu=np.array([1.0, 2.0, 0.3]), on_ground=False)
    s = fly(s, Command(velocity_enu=(3.0, 0.0, -2.0)), 5.0, ground_z=0.0)
    assert s.on_ground and s.position_enu[2] == 0.0
    x_touch = s.position_enu[0]
    s = fly(s, Command(velocity_enu=(3.0, 0.0, -1.0)), 2.0, ground_z=0.0)
    assert s.position_enu[0] == x_touch and np.all(s.velocity_enu[:2] == 0)
    s = fly(s, Command(velocity_enu=(0.0, 0.0, 1.0)), 2.0, ground_z=0.0)
    assert not s.on_ground and s.position_enu[2] > 1.0


def test_idling_on_the_ground_in_gusts_stays_put():
    """Armed on the ground and asked to hold there, gusts neither lift nor slide it (a real
    copter idles below hover thrust), so the auto-disarm on the ground can happen."""
    s = VehicleState(position_enu=np.array([1.0, 2.0, 0.0]), on_ground=True)
    gust = WindModel((0.0, 0.0, 0.0), gust_m_s=3.0, seed=5)
    hold = Command(position_enu=(1.0, 2.0, 0.0))
    for _ in range(3000):
        s = step(s, hold, DT, VehicleParams(), gust.sample(DT), 0.0)
        assert s.on_ground
    assert np.array_equal(s.position_enu, [1.0, 2.0, 0.0])


def test_motors_off_falls_to_the_ground():
    s = fly(airborne(20.0), Command(powered=False), 5.0, ground_z=0.0)
    assert s.on_ground and s.position_enu[2] == 0.0


def test_steady_wind_is_rejected_gusts_push():
    wind = np.array([3.0, 0.0, 0.0])
    hold = Command(position_enu=(0.0, 0.0, 10.0))
    s = fly(airborne(), hold, 30.0, wind=wind)
    assert np.linalg.norm(s.position_enu - [0, 0, 10]) < 0.05  # compensated in steady state
    a = WindModel((0.0, 0.0, 0.0), gust_m_s=2.0, seed=7)
    b = WindModel((0.0, 0.0, 0.0), gust_m_s=2.0, seed=7)
    gusts = np.array([a.sample(DT) for _ in range(2000)])
    assert np.array_equal(gusts, np.array([b.sample(DT) for _ in range(2000)]))
    assert 0.5 < gusts[:, 0].std() < 4.0
    s, worst = airborne(), 0.0
    gust = WindModel((0.0, 0.0, 0.0), gust_m_s=2.0, seed=7)
    for _ in range(3000):
        s = step(s, hold, DT, FAST, gust.sample(DT))
        worst = max(worst, float(np.linalg.norm(s.position_enu - [0, 0, 10])))
    assert worst > 0.1


def test_battery_drains_more_fast_and_climbing_than_hovering():
    p = VehicleParams()
    hover = fly(airborne(), Command(velocity_enu=(0.0, 0.0, 0.0)), 60.0, p)
    cruise = fly(airborne(), Command(velocity_enu=(10.0, 0.0, 0.0)), 60.0, p)
    climb = fly(airborne(), Command(velocity_enu=(0.0, 0.0, 2.0)), 60.0, p)
    assert hover.energy_used_wh == pytest.approx(p.hover_power_w / 60 + p.idle_power_w / 60,
                                                 rel=0.01)
    assert cruise.energy_used_wh > 1.3 * hover.energy_used_wh
    assert climb.energy_used_wh > 1.3 * hover.energy_used_wh
    assert 0 < battery_remaining(cruise, p) < battery_remaining(hover, p) < 1
    idle = fly(VehicleState(), Command(powered=False), 60.0, p, ground_z=0.0)
    assert idle.energy_used_wh == pytest.approx(p.idle_power_w / 60, rel=1e-6)


def test_step_does_not_modify_its_input():
    s = airborne()
    before = replace(s, position_enu=s.position_enu.copy())
    step(s, Command(velocity_enu=(1.0, 1.0, 1.0)), DT, FAST)
    assert np.array_equal(s.position_enu, before.position_enu) and s.yaw_rad == before.yaw_rad
