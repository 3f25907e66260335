"""The stub in wind (issue 22): each flavor's simulator parameters (ArduPilot SIM_WIND_*, PX4
SIH_WIND_N / _E), the height profile and turbulence, drag on the airspeed up to the tilt limit,
and what each says of its wind estimate (as the real ones: ArduPilot WIND of zero speed, PX4 no
WIND_COV); on virtual time."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M
from test_sitl_virtual import airborne, stub_and_gcs

from gcs_planner.link.clock import run_virtual
from sitl_stub import Autopilot, AutopilotSettings
from sitl_stub.flavors.ardupilot import ARDUPILOT_DRAG
from sitl_stub.vehicle import (
    GRAVITY_M_S2,
    Command,
    VehicleParams,
    VehicleState,
    WindModel,
    WindProfile,
    drag_accel_enu,
    max_airspeed,
    step,
    wind_towards_enu,
)

DT = 0.01
ARDUPILOT = VehicleParams(drag_linear_1_s=ARDUPILOT_DRAG[0], drag_quadratic_1_m=ARDUPILOT_DRAG[1],
                          max_tilt_rad=math.radians(30.0))
PX4 = VehicleParams(drag_linear_1_s=1.0)  # SIH: drag 1/s, 45 degrees


def hover(params: VehicleParams, wind: np.ndarray, seconds: float
          ) -> tuple[VehicleState, np.ndarray]:
    """Hold the origin at 10 m in this wind: the last state and the track."""
    s = VehicleState(position_enu=np.array([0.0, 0.0, 10.0]), on_ground=False)
    hold = Command(position_enu=(0.0, 0.0, 10.0))
    track = []
    for _ in range(int(round(seconds / DT))):
        s = step(s, hold, DT, params, wind)
        track.append(s.position_enu.copy())
    return s, np.array(track)


def test_wind_directions_are_where_it_comes_from() -> None:
    np.testing.assert_allclose(wind_towards_enu(8.0, 90.0), (-8.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(wind_towards_enu(8.0, 0.0), (0.0, -8.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(wind_towards_enu(2.0, 180.0, 90.0), (0.0, 0.0, 2.0), atol=1e-12)


def test_the_airspeed_limit_is_where_the_drag_takes_the_whole_tilt() -> None:
    assert max_airspeed(PX4) == pytest.approx(GRAVITY_M_S2)
    # ArduPilot's SITL quad at ANGLE_MAX 30: 10.3 m/s airspeed (2.29 m/s into 8 m/s of wind).
    assert max_airspeed(ARDUPILOT) == pytest.approx(8.0 + 2.29, abs=0.05)
    assert max_airspeed(VehicleParams()) == math.inf


@pytest.mark.parametrize("params", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])
def test_a_wind_beyond_the_tilt_limit_pushes_a_hover_downwind_at_the_excess(
        params: VehicleParams) -> None:
    wind = np.array([14.0, 0.0, 0.0])
    s, track = hover(params, wind, 40.0)
    drift = (track[-1] - track[-1001]) / 10.0  # over the last 10 s
    assert drift[0] == pytest.approx(14.0 - max_airspeed(params), abs=0.05)
    assert abs(drift[1]) < 0.01
    # All the tilt holds the drag.
    drag = np.hypot(*drag_accel_enu(s, params))
    assert drag == pytest.approx(GRAVITY_M_S2 * math.tan(params.max_tilt_rad), rel=1e-3)


def test_a_wind_within_the_limit_is_held_after_a_drift_and_costs_drag_power() -> None:
    params = ARDUPILOT
    s, track = hover(params, np.array([0.0, 6.0, 0.0]), 40.0)
    drift = np.linalg.norm(track - [0.0, 0.0, 10.0], axis=1)
    # The autopilot learns a new wind over wind_rejection_s: until then it drifts.
    assert 0.3 < drift.max() < 6.0 * params.wind_rejection_s
    assert drift[-1] < 0.05
    calm = step(VehicleState(position_enu=np.array([0.0, 0.0, 10.0]), on_ground=False),
                Command(position_enu=(0.0, 0.0, 10.0)), DT, params)
    assert s.power_w == pytest.approx(calm.power_w + params.drag_power_w_s2_m2 * 36.0, rel=0.02)
    # The real quad leant 22.0 degrees hovering in 8 m/s.
    still = VehicleState(velocity_enu=np.array([8.0, 0.0, 0.0]))
    tilt = math.degrees(math.atan(-drag_accel_enu(still, params)[0] / GRAVITY_M_S2))
    assert tilt == pytest.approx(22.0, abs=0.3)


def test_height_profile_changes_and_turbulence() -> None:
    wind = WindModel(profile=WindProfile("sqrt", 60.0))
    wind.mean_enu = (8.0, 0.0, 0.0)
    assert wind.sample(DT, 15.0)[0] == pytest.approx(4.0)  # sqrt(15 / 60)
    assert wind.sample(DT, 90.0)[0] == pytest.approx(8.0)
    linear = WindModel((8.0, 0.0, 0.0), profile=WindProfile("linear", 60.0, 0.05))
    assert linear.sample(DT, 20.0)[0] == pytest.approx(6.0)
    assert linear.sample(DT, -200.0)[0] == 0.0  # never negative
    # A new mean takes effect over change_tc_s (SIM_WIND_TC).
    slow = WindModel((0.0, 0.0, 0.0), change_tc_s=5.0)
    slow.sample(DT)
    slow.mean_enu = (10.0, 0.0, 0.0)
    after = [slow.sample(DT)[0] for _ in range(500)]
    assert after[-1] == pytest.approx(10.0 * (1.0 - math.exp(-1.0)), rel=0.01)
    # Turbulence: ArduPilot's, a random horizontal azimuth each step, std SIM_WIND_TURB.
    turbulent = WindModel(turbulence_m_s=2.0, seed=3)
    samples = np.array([turbulent.sample(DT) for _ in range(20000)])
    assert np.sqrt((samples[:, :2] ** 2).sum(axis=1).mean()) == pytest.approx(2.0, rel=0.1)
    assert abs(samples[:, 0].mean()) < 0.1 and abs(samples[:, 1].mean()) < 0.1


@pytest.mark.parametrize("flavor, names", [
    ("ardupilot", {"SIM_WIND_SPD": 8.0, "SIM_WIND_DIR": 90.0, "SIM_WIND_TURB": 2.0}),
    ("px4", {"SIH_WIND_N": 0.0, "SIH_WIND_E": 8.0}),
])
def test_sitl_wind_sets_the_flavors_parameters(flavor: str, names: dict[str, float]) -> None:
    autopilot = Autopilot(AutopilotSettings(flavor=flavor, wind=(8.0, 90.0, 2.0)),
                          lambda msg, to: None)
    for name, value in names.items():
        assert autopilot.params[name] == pytest.approx(value, abs=1e-9), name
    wind = autopilot.core.wind
    np.testing.assert_allclose(wind.mean_enu, (-8.0, 0.0, 0.0), atol=1e-9)
    assert wind.turbulence_m_s == 2.0


def _set_param(gcs, name: str, value: float) -> None:
    gcs.send(gcs.mav.param_set_encode(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))


AP_WIND = {"SIM_WIND_SPD": 6.0, "SIM_WIND_DIR": 270.0, "SIM_WIND_T": 1.0}
DRAG_FUSION = {"EK3_DRAG_BCOEF_X": 20.0, "EK3_DRAG_BCOEF_Y": 20.0, "EK3_DRAG_MCOEF": 0.2}


@pytest.mark.parametrize("flavor, params, vehicle", [
    ("ardupilot", AP_WIND, ARDUPILOT),
    ("ardupilot", {**DRAG_FUSION, **AP_WIND}, ARDUPILOT),
    ("px4", {"SIH_WIND_N": 0.0, "SIH_WIND_E": -6.0}, PX4),
], ids=["ardupilot", "ardupilot-drag-fusion", "px4"])
def test_wind_set_in_flight_is_held_and_leant_into(
        flavor: str, params: dict[str, float], vehicle: VehicleParams) -> None:
    """Wind from the west (270 degrees) at 6 m/s, set over MAVLink while hovering: the vehicle
    drifts, comes back and leans into it; its estimate message says what the real one says."""

    async def scenario() -> None:
        async with stub_and_gcs(flavor) as (sitl, gcs):
            await airborne(sitl, gcs)
            here = sitl.position_enu.copy()
            message = "WIND" if flavor == "ardupilot" else "WIND_COV"
            wind_id = getattr(M, f"MAVLINK_MSG_ID_{message}")
            assert await gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, wind_id, 1e6) == 0
            assert await gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                     M.MAVLINK_MSG_ID_ATTITUDE, 1e5) == 0
            since = asyncio.get_running_loop().time()
            for name, value in params.items():
                _set_param(gcs, name, value)
            await asyncio.sleep(40.0 / sitl.config.speedup)
            estimates = [m.to_dict() for _, m in gcs.of(message, since)]
            if flavor == "ardupilot" and "EK3_DRAG_MCOEF" in params:  # estimated
                assert estimates[-1]["direction"] == pytest.approx(-90.0, abs=2.0)
                assert estimates[-1]["speed"] == pytest.approx(6.0, abs=0.2)
            elif flavor == "ardupilot":  # in the air, of zero wind: it estimates none
                assert estimates and all(e["speed"] == 0.0 and e["direction"] == -180.0
                                         for e in estimates)
            else:
                assert not estimates
            assert np.linalg.norm(sitl.position_enu[:2] - here[:2]) < 0.5
            attitude = (await gcs.wait("ATTITUDE")).to_dict()
            tilt = math.degrees(math.hypot(attitude["roll"], attitude["pitch"]))
            still = VehicleState(velocity_enu=np.array([6.0, 0.0, 0.0]))
            expected = math.degrees(math.atan(-drag_accel_enu(still, vehicle)[0] / GRAVITY_M_S2))
            assert tilt == pytest.approx(expected, abs=1.5)
            # Leaning west, into the wind: the tilt's pull in ENU from roll, pitch and yaw.
            forward = -math.tan(attitude["pitch"])
            left = -math.tan(attitude["roll"])
            heading = math.pi / 2 - attitude["yaw"]  # ENU, from the east
            pull_east = math.cos(heading) * forward - math.sin(heading) * left
            pull_north = math.sin(heading) * forward + math.cos(heading) * left
            assert pull_east < 0 and abs(pull_north) < 0.3 * abs(pull_east)

    run_virtual(scenario())


def test_the_other_flavors_wind_message_is_refused() -> None:
    async def scenario() -> None:
        async with stub_and_gcs("px4") as (_, gcs):
            assert await gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_WIND,
                                     1e6) == M.MAV_RESULT_DENIED
        async with stub_and_gcs("ardupilot") as (_, gcs):
            assert await gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                     M.MAVLINK_MSG_ID_WIND_COV, 1e6) == M.MAV_RESULT_DENIED

    run_virtual(scenario())
