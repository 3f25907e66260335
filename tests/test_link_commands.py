"""Commands, modes, parameters, telemetry and the offboard streamer against the pymavlink peer,
in memory on virtual time: retries with the confirmation counter and their pacing in vehicle
time, IN_PROGRESS, refusals with the vehicle's reason, arming while the estimator is not ready,
mode changes confirmed by HEARTBEAT, the setpoint stream's period. Times asserted are loop
(virtual) seconds: exact, whatever the machine's load."""

from __future__ import annotations

import asyncio
import math

import pytest
from helpers.link_peer import FakeVehicle, connected, in_virtual_time
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.errors import LinkError
from gcs_planner.link import (
    ARDUPILOT,
    PX4,
    CommandError,
    OffboardStreamer,
    PositionNed,
    Telemetry,
    VelocityBody,
    VelocityNed,
    arm,
    command_int,
    command_long,
    custom_mode,
    disarm,
    get_param,
    mode_name,
    request_intervals,
    set_mode,
    set_param,
    setpoint_message,
    start_mission,
    takeoff,
)
from gcs_planner.link.clock import REPLY_FLOOR_S
from gcs_planner.link.commands import decode_param, encode_param, fence_altitude_params
from gcs_planner.link.modes import ARDUPILOT_COPTER_MODES, PX4_MODES

pytestmark = pytest.mark.timeout(30)
R = mavlink


def commands_received(vehicle: FakeVehicle, command: int) -> list:
    return [m for m in vehicle.received if m.get_type() == "COMMAND_LONG" and m.command == command]


def gaps(times: list[float]) -> list[float]:
    return [b - a for a, b in zip(times, times[1:], strict=False)]


def command_times(vehicle: FakeVehicle, command: int) -> list[float]:
    """Loop times at which the vehicle received COMMAND_LONG `command`."""
    return [
        t
        for m, t in zip(vehicle.received, vehicle.arrival_times, strict=True)
        if m.get_type() == "COMMAND_LONG" and m.command == command
    ]


@pytest.mark.parametrize(
    "speedup, resend_after_s",
    [(1.0, 1.0), (4.0, 0.25), (20.0, REPLY_FLOOR_S)],  # 1 s of vehicle time, floored
)
def test_command_long_resends_with_confirmation_until_acked(
    speedup: float, resend_after_s: float
) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(speedup=speedup)
        async with conn, vehicle:
            vehicle.command_script[R.MAV_CMD_DO_CHANGE_SPEED].extend([(), ()])  # two acks lost
            ack = await command_long(conn, R.MAV_CMD_DO_CHANGE_SPEED, 1, 5, -1, timeout_s=1.0)
            assert ack.result == R.MAV_RESULT_ACCEPTED
            sent = commands_received(vehicle, R.MAV_CMD_DO_CHANGE_SPEED)
            assert [m.confirmation for m in sent] == [0, 1, 2]
            assert (sent[0].param1, sent[0].param2, sent[0].param3, sent[0].param7) == (1, 5, -1, 0)
            times = command_times(vehicle, R.MAV_CMD_DO_CHANGE_SPEED)
            assert gaps(times) == [pytest.approx(resend_after_s)] * 2

    in_virtual_time(scenario())


def test_in_progress_extends_the_wait_without_resending() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(speedup=2.0)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            vehicle.command_script[R.MAV_CMD_NAV_TAKEOFF].append((R.MAV_RESULT_IN_PROGRESS,))
            # The final ACCEPTED comes 2.5 reply timeouts later (5 s of vehicle time).
            vehicle.on_command[R.MAV_CMD_NAV_TAKEOFF] = lambda msg: loop.call_later(
                2.5, vehicle._ack, msg, R.MAV_RESULT_ACCEPTED
            )
            started = loop.time()
            await command_long(conn, R.MAV_CMD_NAV_TAKEOFF, timeout_s=2.0)
            assert loop.time() - started == pytest.approx(2.5)
            assert len(commands_received(vehicle, R.MAV_CMD_NAV_TAKEOFF)) == 1
            vehicle.command_script[R.MAV_CMD_NAV_TAKEOFF].append((R.MAV_RESULT_IN_PROGRESS,))
            vehicle.on_command.clear()
            started = loop.time()
            with pytest.raises(CommandError, match="stuck in progress for 6 s"):
                await command_long(
                    conn, R.MAV_CMD_NAV_TAKEOFF, timeout_s=2.0, in_progress_timeout_s=6.0
                )
            assert loop.time() - started == pytest.approx(3.0)  # 6 s of vehicle time

    in_virtual_time(scenario())


def test_refusal_carries_result_and_the_vehicles_reason() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            vehicle.refusal_text = "Takeoff denied: not armed"
            vehicle.command_script[R.MAV_CMD_NAV_TAKEOFF].append((R.MAV_RESULT_DENIED,))
            with pytest.raises(CommandError) as info:
                await command_long(conn, R.MAV_CMD_NAV_TAKEOFF)
            assert info.value.result == R.MAV_RESULT_DENIED
            assert str(info.value) == (
                "MAV_CMD_NAV_TAKEOFF refused: MAV_RESULT_DENIED (Takeoff denied: not armed)"
            )
            assert info.value.exit_code == 4

    in_virtual_time(scenario())


def test_no_ack_at_all_is_an_error_after_the_retries() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            vehicle.command_script[R.MAV_CMD_NAV_LAND].extend([()] * 10)
            with pytest.raises(
                CommandError,
                match="MAV_CMD_NAV_LAND: no COMMAND_ACK from memory://vehicle after 3 tries",
            ) as info:
                started = asyncio.get_running_loop().time()
                await command_long(conn, R.MAV_CMD_NAV_LAND, timeout_s=0.5, retries=2)
            assert asyncio.get_running_loop().time() - started == pytest.approx(1.5)
            assert info.value.result is None and info.value.tries == 3
            assert len(commands_received(vehicle, R.MAV_CMD_NAV_LAND)) == 3

    in_virtual_time(scenario())


def test_command_int_sends_integer_coordinates() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            await command_int(
                conn,
                R.MAV_CMD_DO_REPOSITION,
                frame=R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                param1=-1,
                x=473977419,
                y=85455938,
                z=15.0,
            )
            sent = [m for m in vehicle.received if m.get_type() == "COMMAND_INT"]
            assert (sent[0].x, sent[0].y, sent[0].z, sent[0].frame) == (
                473977419,
                85455938,
                15.0,
                6,
            )

    in_virtual_time(scenario())


def test_arm_retries_while_not_ready_and_waits_for_the_heartbeat() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot", speedup=2.0)
        async with conn, vehicle:
            vehicle.refusal_text = "PreArm: Need Position Estimate"
            vehicle.command_script[R.MAV_CMD_COMPONENT_ARM_DISARM].extend(
                [(R.MAV_RESULT_FAILED,), (R.MAV_RESULT_TEMPORARILY_REJECTED,)]
            )
            await arm(conn, retry_interval_s=1.5)
            assert vehicle.armed and conn.last_heartbeat.base_mode & R.MAV_MODE_FLAG_SAFETY_ARMED
            times = command_times(vehicle, R.MAV_CMD_COMPONENT_ARM_DISARM)
            # Refused at once, retried 1.5 s of vehicle time later.
            assert gaps(times) == [pytest.approx(0.75)] * 2
            await disarm(conn)
            assert not vehicle.armed

    in_virtual_time(scenario())


def test_arm_with_every_ack_lost_is_settled_by_the_heartbeat() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("px4", speedup=10)  # vehicle time: short timeouts
        async with conn, vehicle:
            lost = vehicle.command_script[R.MAV_CMD_COMPONENT_ARM_DISARM]
            vehicle.on_command[R.MAV_CMD_COMPONENT_ARM_DISARM] = lambda msg: vehicle._apply(msg)
            lost.extend([()] * 4)
            await arm(conn, retry_interval_s=1.0)  # armed, though no ack ever came
            assert vehicle.armed
            lost.extend([()] * 4)
            await disarm(conn)
            assert not vehicle.armed
            vehicle.on_command.clear()
            lost.extend([()] * 4)  # nothing happens and nothing answers: an error
            with pytest.raises(CommandError, match="no COMMAND_ACK"):
                await arm(conn, retry_interval_s=1.0)

    in_virtual_time(scenario())


def test_arm_gives_up_at_its_timeout_and_denial_is_final() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot")
        async with conn, vehicle:
            vehicle.refusal_text = "PreArm: Need Position Estimate"
            vehicle.command_script[R.MAV_CMD_COMPONENT_ARM_DISARM].extend(
                [(R.MAV_RESULT_FAILED,)] * 100
            )
            loop = asyncio.get_running_loop()
            started = loop.time()
            with pytest.raises(CommandError, match="MAV_RESULT_FAILED .PreArm: Need Position"):
                await arm(conn, timeout_s=3.5, retry_interval_s=1.0)
            # Tried at 0, 1, 2 and 3 s; a fifth try would start after the 3.5 s timeout.
            assert loop.time() - started == pytest.approx(3.0)
            assert len(commands_received(vehicle, R.MAV_CMD_COMPONENT_ARM_DISARM)) == 4
            vehicle.command_script[R.MAV_CMD_COMPONENT_ARM_DISARM].clear()
            vehicle.command_script[R.MAV_CMD_COMPONENT_ARM_DISARM].append((R.MAV_RESULT_DENIED,))
            before = len(commands_received(vehicle, R.MAV_CMD_COMPONENT_ARM_DISARM))
            with pytest.raises(CommandError, match="MAV_RESULT_DENIED"):
                await arm(conn, timeout_s=5, retry_interval_s=1.0)
            assert len(commands_received(vehicle, R.MAV_CMD_COMPONENT_ARM_DISARM)) == before + 1

    in_virtual_time(scenario())


@pytest.mark.parametrize(
    "flavor, name, expected",
    [
        ("px4", "offboard", "OFFBOARD"),
        ("px4", "AUTO.MISSION", "AUTO.MISSION"),
        ("px4", "hold", "AUTO.LOITER"),
        ("ardupilot", "guided", "GUIDED"),
        ("ardupilot", "mission", "AUTO"),
        ("ardupilot", "hold", "BRAKE"),
        ("ardupilot", "offboard", "GUIDED"),
    ],
)
def test_set_mode_is_confirmed_by_heartbeat(flavor: str, name: str, expected: str) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(flavor)
        async with conn, vehicle:
            if flavor == "px4" and expected == "AUTO.LOITER":
                vehicle.custom_mode = custom_mode(PX4, "POSCTL")
            assert await set_mode(conn, name) == expected
            assert mode_name(conn.flavor, vehicle.custom_mode) == expected
            cmd = commands_received(vehicle, R.MAV_CMD_DO_SET_MODE)[-1]
            assert cmd.param1 == R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    in_virtual_time(scenario())


def test_set_mode_falls_back_to_set_mode_message_and_reports_refusals() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot")
        async with conn, vehicle:
            vehicle.command_script[R.MAV_CMD_DO_SET_MODE].append((R.MAV_RESULT_UNSUPPORTED,))
            assert await set_mode(conn, "LAND") == "LAND"
            assert any(m.get_type() == "SET_MODE" and m.custom_mode == 9 for m in vehicle.received)
            vehicle.command_script[R.MAV_CMD_DO_SET_MODE].append((R.MAV_RESULT_DENIED,))
            with pytest.raises(
                CommandError, match="MAV_CMD_DO_SET_MODE refused: MAV_RESULT_DENIED"
            ):
                await set_mode(conn, "AUTO")
            with pytest.raises(LinkError, match="unknown ardupilot mode 'OFFBOARDX'"):
                await set_mode(conn, "OFFBOARDX")
            vehicle._apply = lambda msg: None  # accepts but never switches
            with pytest.raises(
                LinkError, match="mode RTL not confirmed by HEARTBEAT within 0.3 s .mode: LAND"
            ):
                await set_mode(conn, "rtl", timeout_s=0.3)

    in_virtual_time(scenario())


def test_set_mode_messages_are_resent_every_half_second_of_vehicle_time() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot", speedup=2.0)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            vehicle.command_script[R.MAV_CMD_DO_SET_MODE].append((R.MAV_RESULT_UNSUPPORTED,))
            vehicle._on_set_mode = lambda msg: None  # never switches
            started = loop.time()
            with pytest.raises(LinkError, match="mode LAND not confirmed by HEARTBEAT within 3 s"):
                await set_mode(conn, "LAND", timeout_s=3.0)
            assert loop.time() - started == pytest.approx(1.5)
            times = [
                t
                for m, t in zip(vehicle.received, vehicle.arrival_times, strict=True)
                if m.get_type() == "SET_MODE"
            ]
            assert len(times) >= 3 and gaps(times)[:2] == [pytest.approx(0.25)] * 2

    in_virtual_time(scenario())


def test_mode_tables_round_trip() -> None:
    for name, (main, sub) in PX4_MODES.items():
        value = custom_mode(PX4, name)
        assert value == (main << 16) | (sub << 24) and mode_name(PX4, value) == name
    for name, number in ARDUPILOT_COPTER_MODES.items():
        assert custom_mode(ARDUPILOT, name) == number and mode_name(ARDUPILOT, number) == name
    assert custom_mode(PX4, "OFFBOARD") == 6 << 16 and custom_mode(PX4, "AUTO.LAND") == (
        4 << 16
    ) | (6 << 24)
    assert mode_name(PX4, 99 << 16) == "PX4_MODE_99_0" and mode_name(ARDUPILOT, 99) == "MODE_99"


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_takeoff_altitude_reference_per_flavor(flavor: str) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(flavor)
        async with conn, vehicle:
            await takeoff(conn, 10.0, home_amsl_m=488.0)
            cmd = commands_received(vehicle, R.MAV_CMD_NAV_TAKEOFF)[-1]
            if flavor == "px4":
                assert cmd.param7 == pytest.approx(498.0) and math.isnan(cmd.param5)
            else:
                assert cmd.param7 == pytest.approx(10.0) and cmd.param5 == 0
            if flavor == "px4":
                with pytest.raises(LinkError, match="PX4 takeoff needs the home altitude"):
                    await takeoff(conn, 10.0)

    in_virtual_time(scenario())


@pytest.mark.parametrize("climbs", [True, False])
def test_takeoff_refused_on_a_resend_trusts_the_vehicles_climb(climbs: bool) -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot", speedup=10)
        async with conn, vehicle:
            # First copy works but its ack is lost; the resend is refused as "already flying".
            vehicle.command_script[R.MAV_CMD_NAV_TAKEOFF].extend([(), (R.MAV_RESULT_FAILED,)])
            if climbs:

                async def stream_climb() -> None:
                    while True:
                        vehicle.send(
                            R.MAVLink_global_position_int_message(
                                100, 0, 0, 2500800, 800, 0, 0, -150, 0
                            )
                        )
                        await asyncio.sleep(0.01)  # a position stream at 100 Hz

                streams: list[asyncio.Task] = []
                vehicle.on_command[R.MAV_CMD_NAV_TAKEOFF] = lambda msg: (
                    streams
                    or streams.append(asyncio.get_running_loop().create_task(stream_climb()))
                )
                await takeoff(conn, 10.0)
                streams[0].cancel()
            else:
                with pytest.raises(CommandError, match="MAV_RESULT_FAILED") as info:
                    await takeoff(conn, 10.0)
                assert info.value.tries == 2
            assert len(commands_received(vehicle, R.MAV_CMD_NAV_TAKEOFF)) == 2

    in_virtual_time(scenario())


def test_start_mission_retries_until_the_vehicle_has_the_mission() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            vehicle.command_script[R.MAV_CMD_MISSION_START].extend([(R.MAV_RESULT_DENIED,)] * 3)
            await start_mission(conn, retry_interval_s=0.02)
            assert len(commands_received(vehicle, R.MAV_CMD_MISSION_START)) == 4

    in_virtual_time(scenario())


def test_parameters_read_set_and_clamped() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected()
        async with conn, vehicle:
            assert await get_param(conn, "FENCE_ALT_MAX") == (100.0, R.MAV_PARAM_TYPE_REAL32)
            assert await set_param(conn, "GF_MAX_VER_DIST", 80.0) == 80.0
            assert vehicle.params["GF_MAX_VER_DIST"][0] == 80.0
            with pytest.raises(LinkError, match="set 900, vehicle kept 500"):
                await set_param(conn, "GF_MAX_VER_DIST", 900.0)
            with pytest.raises(LinkError, match="parameter NOPE: no PARAM_VALUE"):
                await get_param(conn, "NOPE", timeout_s=0.05, retries=1)

    in_virtual_time(scenario())


def test_param_encoding_px4_bytewise_ardupilot_cast() -> None:
    for kind, value in (
        (R.MAV_PARAM_TYPE_INT32, -7),
        (R.MAV_PARAM_TYPE_UINT8, 200),
        (R.MAV_PARAM_TYPE_INT16, -300),
        (R.MAV_PARAM_TYPE_REAL32, 2.5),
    ):
        wire = encode_param(PX4, value, kind)
        assert decode_param(PX4, wire, kind) == value
        assert encode_param(ARDUPILOT, value, kind) == float(value)
    assert encode_param(PX4, 1, R.MAV_PARAM_TYPE_INT32) != 1.0  # bits, not the number
    assert fence_altitude_params(PX4, 60.0) == {"GF_MAX_VER_DIST": 60.0}
    assert fence_altitude_params(ARDUPILOT, 60.0)["FENCE_ALT_MAX"] == 60.0


def test_telemetry_decodes_units_and_waits_for_updates() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("px4")
        async with conn, vehicle:
            with Telemetry(conn) as telemetry, conn.subscribe("STATUSTEXT") as texts:
                waiter = asyncio.create_task(telemetry.next("global_position", timeout=3))
                await asyncio.sleep(0)
                vehicle.send(
                    R.MAVLink_global_position_int_message(
                        1500, 473977419, 85455938, 498000, 10000, 150, -250, -50, 9000
                    )
                )
                position = await waiter
                assert (
                    position.lat_deg == pytest.approx(47.3977419) and position.alt_amsl_m == 498.0
                )
                assert position.relative_alt_m == 10.0 and position.north_m_s == 1.5
                assert position.east_m_s == -2.5 and position.heading_deg == 90.0
                assert telemetry.vehicle_time_s == 1.5
                for msg in (
                    R.MAVLink_local_position_ned_message(2000, 1.0, 2.0, -10.0, 0.5, 0, -0.1),
                    R.MAVLink_attitude_message(2000, 0.01, 0.02, 1.5, 0, 0, 0.3),
                    R.MAVLink_home_position_message(
                        473977419, 85455938, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                    ),
                    R.MAVLink_gps_raw_int_message(0, 3, 0, 0, 0, 0, 0, 0, 0, 12),
                    R.MAVLink_extended_sys_state_message(0, R.MAV_LANDED_STATE_IN_AIR),
                    R.MAVLink_mission_current_message(3, 7, 3, 0),
                    R.MAVLink_mission_item_reached_message(1),
                    R.MAVLink_mission_item_reached_message(1),
                    R.MAVLink_mission_item_reached_message(2),
                    R.MAVLink_sys_status_message(0, 0, 0, 0, 16000, 1000, 80, 0, 0, 0, 0, 0, 0),
                    R.MAVLink_local_position_ned_message(4000, 1.0, 2.0, -10.0, 0.5, 0, -0.1),
                    R.MAVLink_sys_status_message(0, 0, 0, 0, 16000, 1000, 79, 0, 0, 0, 0, 0, 0),
                    R.MAVLink_statustext_message(6, b"Takeoff detected", 0, 0),
                ):
                    vehicle.send(msg)
                # Listeners run before queues get a message, so once the last one is queued
                # the telemetry has seen them all.
                assert await texts.get(3) is not None
                assert (
                    telemetry.local_position.down_m == -10.0
                    and telemetry.attitude.yaw_rad == pytest.approx(1.5)
                )
                assert telemetry.home.alt_amsl_m == 488.0 and telemetry.gps_fix_ok
                assert telemetry.landed_state == R.MAV_LANDED_STATE_IN_AIR
                assert telemetry.mission.seq == 3 and telemetry.mission.total == 7
                assert telemetry.reached == [1, 2]
                assert telemetry.battery.voltage_v == 16.0 and telemetry.battery.current_a == 10.0
                assert telemetry.battery.remaining_fraction == 0.79
                assert telemetry.energy_used_j == pytest.approx(160.0 * 2.0)  # 160 W for 2 s
                assert telemetry.armed is False and telemetry.mode == "AUTO.LOITER"
                assert telemetry.system_status == R.MAV_STATE_STANDBY
                assert telemetry.statustexts[-1] == (6, "Takeoff detected")
                vehicle.armed = True
                assert await telemetry.next("armed", timeout=3) is True
                with pytest.raises(LinkError, match="no home update"):
                    await telemetry.next("home", timeout=0.05)

    in_virtual_time(scenario())


def test_request_intervals_reports_refusals_and_continues() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected("ardupilot")
        async with conn, vehicle:
            vehicle.command_script[R.MAV_CMD_SET_MESSAGE_INTERVAL].extend(
                [(R.MAV_RESULT_ACCEPTED,), (R.MAV_RESULT_UNSUPPORTED,)]
            )
            refused = await request_intervals(
                conn, {"GLOBAL_POSITION_INT": 50, "HOME_POSITION": 0.5, "ATTITUDE": 20}
            )
            assert refused == {"HOME_POSITION": "MAV_RESULT_UNSUPPORTED"}
            sent = commands_received(vehicle, R.MAV_CMD_SET_MESSAGE_INTERVAL)
            assert [(m.param1, m.param2) for m in sent] == [
                (R.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20000.0),
                (R.MAVLINK_MSG_ID_HOME_POSITION, 2e6),
                (R.MAVLINK_MSG_ID_ATTITUDE, 50000.0),
            ]

    in_virtual_time(scenario())


def test_setpoint_packing() -> None:
    body = setpoint_message(VelocityBody(2.0, -1.0, 0.5, 0.2), 1, 1, 1234)
    assert (body.coordinate_frame, body.type_mask) == (R.MAV_FRAME_BODY_NED, 1479)
    assert (body.vx, body.vy, body.vz, body.yaw_rate, body.time_boot_ms) == (
        2.0,
        -1.0,
        0.5,
        0.2,
        1234,
    )
    ned = setpoint_message(VelocityNed(1.0, 2.0, 3.0), 1, 1, 0)
    assert (ned.coordinate_frame, ned.type_mask) == (R.MAV_FRAME_LOCAL_NED, 3527)
    hold = setpoint_message(PositionNed(5.0, 6.0, -7.0), 1, 1, 0)
    assert (hold.type_mask, hold.x, hold.y, hold.z) == (3576, 5.0, 6.0, -7.0)
    assert setpoint_message(PositionNed(5.0, 6.0, -7.0, 1.0), 1, 1, 0).type_mask == 2552
    with pytest.raises(ValueError, match="finite"):
        setpoint_message(VelocityNed(math.nan, 0, 0), 1, 1, 0)


def test_streamer_resends_at_its_rate_and_sends_updates_at_once() -> None:
    async def scenario() -> None:
        conn, vehicle = await connected(speedup=4.0)
        async with conn, vehicle:
            loop = asyncio.get_running_loop()
            period_s = 1.0 / 20 / 4.0  # 20 Hz of vehicle time at speedup 4, in loop seconds
            async with OffboardStreamer(
                conn, rate_hz=20, initial=VelocityNed(0, 0, 0, 0)
            ) as stream:
                started = loop.time()
                await asyncio.sleep(0.25 + period_s / 2)  # 1 s of vehicle time and a bit
                assert len(setpoint_times(vehicle)) == 21  # the first and 20 re-sends
                await asyncio.sleep(period_s / 4)
                updated_at = loop.time()
                stream.update(VelocityBody(3.0, 0, 0, 0.1))
                await vehicle.wait_for("SET_POSITION_TARGET_LOCAL_NED", 22)
                await asyncio.sleep(0.1)
            stopped_at = loop.time()
            times = setpoint_times(vehicle)
            assert times[0] == started and updated_at in times  # sent at once, both
            assert max(gaps(times)) <= period_s + 1e-9
            resent = times[times.index(updated_at) + 1]
            assert resent == pytest.approx(updated_at + period_s)  # the period restarts
            last = [m for m in vehicle.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
            assert last[-1].vx == 3.0 and last[-1].coordinate_frame == R.MAV_FRAME_BODY_NED
            await asyncio.sleep(0.1)
            assert setpoint_times(vehicle)[-1] <= stopped_at  # nothing after stop

    with pytest.raises(ValueError, match="10 Hz"):
        OffboardStreamer(None, rate_hz=5)  # type: ignore[arg-type]
    in_virtual_time(scenario())


def setpoint_times(vehicle: FakeVehicle) -> list[float]:
    return list(vehicle.arrivals["SET_POSITION_TARGET_LOCAL_NED"])
