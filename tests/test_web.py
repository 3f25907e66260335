"""The live view's state, JSON API and WebSocket (aiohttp's test client, no browser), the
`web` and `fly --web` command lines, and a virtual-time flight feeding the view. The browser
tests are the e2e tier (test_web_browser.py)."""

from __future__ import annotations

import asyncio
import json
import socket
import threading

import cv2
import numpy as np
import pytest
from aiohttp.test_utils import TestClient, TestServer
from helpers import MISSIONS, run_cli

from gcs_planner.cli import main
from gcs_planner.commands.web import listen_address
from gcs_planner.core.heightmap import HeightMap
from gcs_planner.flight import FlyOptions, fly
from gcs_planner.flight.channel import LocalChannel, TeeChannel
from gcs_planner.link.clock import run_virtual
from gcs_planner.mission import load_mission
from gcs_planner.mqtt import Abort, telemetry_sample
from gcs_planner.plan.world import load_world
from gcs_planner.web import ListenError, LiveServer, LiveState, height_map_image
from gcs_planner.web.flight import live_channel
from gcs_planner.web.mqtt_feed import vehicle_and_kind

PLAN = {"waypoints": [[0, 0, 5], [100, 0, 5], [100, 50, 5]], "chosen": "evolution",
        "length_m": 150.0, "candidates": [
            {"name": n, "length_m": 150.0, "cost": 150.0, "path": [[0, 0, 5], [100, 50, 5]]}
            for n in ("mutation", "evolution", "reproduction")]}


def sample(x: float, y: float, z: float = 5.0, battery_remaining: float = 0.8) -> dict:
    return telemetry_sample(position_m=[x, y, z], velocity_m_s=[1.0, 0.0, 0.0], yaw_deg=0.0,
                            battery_remaining=battery_remaining, battery_voltage_v=16.1,
                            mode="OFFBOARD", armed=True)


def fed_state() -> LiveState:
    state = LiveState()
    state.feed("uav1", "status", {"phase": "fly", "progress": 0.25, "error": None})
    state.feed("uav1", "plan", PLAN)
    state.feed("uav1", "telemetry", sample(50.0, 2.0))
    return state


# --- state --------------------------------------------------------------------------------------


def test_a_vehicle_shows_phase_position_plan_cross_track_and_battery() -> None:
    vehicle = fed_state().vehicle("uav1")
    assert vehicle is not None
    assert vehicle["id"] == "uav1" and vehicle["phase"] == "fly"
    assert vehicle["position"] == [50.0, 2.0, 5.0]
    assert vehicle["cross_track_m"] == pytest.approx(2.0)
    assert vehicle["battery"] == {"remaining": 0.8, "voltage_v": 16.1}
    assert vehicle["plan"]["waypoints"] == PLAN["waypoints"]
    assert [c["name"] for c in vehicle["plan"]["candidates"]] == ["mutation", "evolution",
                                                                  "reproduction"]
    assert vehicle["plan"]["chosen"] == "evolution" and vehicle["plan_version"] == 1


def test_the_trail_keeps_a_point_every_half_metre_not_every_sample() -> None:
    state = LiveState()
    for k in range(1000):  # 10 m in 1 cm steps
        state.feed("uav1", "telemetry", sample(k * 0.01, 0.0))
    trail = state.vehicle("uav1")["trail"]
    assert 19 <= len(trail) <= 21
    assert trail[0] == [0.0, 0.0, 5.0] and trail[-1][0] == pytest.approx(9.5, abs=0.02)


def test_bad_payloads_leave_a_vehicle_without_a_position_instead_of_failing() -> None:
    state = LiveState()
    state.feed("uav1", "telemetry", {"local": {"x_m": float("nan"), "y_m": 0, "z_m": 0}})
    state.feed("uav1", "telemetry", {"local": "here"})
    state.feed("uav1", "plan", {"waypoints": [[1, 2]]})
    state.feed("uav1", "nonsense", {"a": 1})
    vehicle = state.vehicle("uav1")
    assert vehicle["position"] is None and vehicle["trail"] == []
    assert vehicle["cross_track_m"] is None and vehicle["plan"]["waypoints"] == [[1, 2]]


ZONES = [
    {"id": "crane-3", "polygon": [[10, 10], [40, 10], [40, 30]], "polygon_wgs84": [],
     "floor_m": 0.0, "ceiling_m": None},
    {"id": "bridge", "polygon": [[50, 5], [60, 5], [60, 15], [50, 15]], "floor_m": 8.0,
     "ceiling_m": 20.0, "circle": None},
]


def test_the_plan_brings_its_zones_and_a_new_plan_replaces_them() -> None:
    state = fed_state()
    assert state.vehicle("uav1")["plan"]["zones"] == []  # a plan without zones
    state.feed("uav1", "plan", {**PLAN, "zones": ZONES})
    zones = state.vehicle("uav1")["plan"]["zones"]
    assert zones == [
        {"id": "crane-3", "polygon": [[10.0, 10.0], [40.0, 10.0], [40.0, 30.0]], "floor_m": 0.0,
         "ceiling_m": None},
        {"id": "bridge", "polygon": [[50.0, 5.0], [60.0, 5.0], [60.0, 15.0], [50.0, 15.0]],
         "floor_m": 8.0, "ceiling_m": 20.0}]
    state.feed("uav1", "plan", {**PLAN, "zones": ZONES[1:]})  # clear_zone crane-3
    assert [z["id"] for z in state.vehicle("uav1")["plan"]["zones"]] == ["bridge"]
    assert state.vehicle("uav1")["plan_version"] == 3


@pytest.mark.parametrize("zone", [
    "crane-3", {"polygon": [[0, 0], [1, 0], [1, 1]]},
    {"id": 3, "polygon": [[0, 0], [1, 0], [1, 1]]},
    {"id": "a", "polygon": [[0, 0], [1, 0]]}, {"id": "a", "polygon": [[0, 0], [1, 0], [1, "x"]]},
    {"id": "a", "polygon": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]},
    {"id": "a", "polygon": [[0, 0], [1, 0], [1, float("nan")]]}, {"id": "a"}])
def test_a_zone_the_page_could_not_draw_is_left_out(zone: object) -> None:
    state = fed_state()
    state.feed("uav1", "plan", {**PLAN, "zones": [zone, ZONES[0]]})
    assert [z["id"] for z in state.vehicle("uav1")["plan"]["zones"]] == ["crane-3"]
    state.feed("uav1", "plan", {**PLAN, "zones": {"id": "not a list"}})
    assert state.vehicle("uav1")["plan"]["zones"] == []


def test_a_feed_from_another_thread_wakes_the_servers_loop() -> None:
    async def main() -> bool:
        state = LiveState()
        state.bind(asyncio.get_running_loop())
        state.changed.clear()
        thread = threading.Thread(target=state.feed, args=("uav1", "status", {"phase": "plan"}))
        thread.start()
        await asyncio.wait_for(state.changed.wait(), 2)
        thread.join()
        return state.vehicle("uav1")["phase"] == "plan"

    assert asyncio.run(main())


def test_the_map_image_covers_the_map_frame_cells_north_up() -> None:
    heights = np.zeros((30, 50), np.float32)
    heights[0, 0] = 60.0  # the north-west corner: image row 0, column 0
    image = height_map_image(HeightMap(heights, 2.0, 120.0))
    assert image.extent_m == (-1.0, 99.0, -1.0, 59.0)
    pixels = cv2.imdecode(np.frombuffer(image.png, np.uint8), cv2.IMREAD_COLOR)
    assert pixels.shape == (30, 50, 3)
    assert pixels[0, 0].tolist() != pixels[29, 49].tolist()
    assert pixels[0, 0, 1] > 200  # viridis' top is yellow: green and red high


def test_a_huge_map_is_drawn_at_most_2000_px_a_side_keeping_one_cell_towers() -> None:
    heights = np.zeros((4500, 300), np.float32)
    heights[4499, 299] = 50.0
    image = height_map_image(HeightMap(heights, 1.0, 120.0))
    pixels = cv2.imdecode(np.frombuffer(image.png, np.uint8), cv2.IMREAD_COLOR)
    assert pixels.shape[:2] == (1500, 100)
    assert image.extent_m == (-0.5, 299.5, -0.5, 4499.5)
    assert pixels[-1, -1, 1] > 200


# --- the server ---------------------------------------------------------------------------------


async def _client(state: LiveState) -> TestClient:
    server = LiveServer(state)
    client = TestClient(TestServer(server.app))
    await client.start_server()
    state.bind(asyncio.get_running_loop())
    return client


def test_api_vehicles_is_strict_json_one_object_per_vehicle() -> None:
    async def main() -> None:
        state = fed_state()
        state.feed("uav2", "telemetry", sample(1.0, 1.0, battery_remaining=float("nan")))
        client = await _client(state)
        try:
            response = await client.get("/api/vehicles")
            assert response.status == 200 and response.content_type == "application/json"
            text = await response.text()
            vehicles = json.loads(text, parse_constant=pytest.fail)  # NaN is not JSON
            assert [v["id"] for v in vehicles] == ["uav1", "uav2"]
            assert {"id", "phase", "position", "plan", "trail", "cross_track_m",
                    "battery"} <= set(vehicles[0])
            assert vehicles[1]["battery"]["remaining"] is None and vehicles[1]["plan"] is None
            assert (await client.get("/api/vehicles/uav1")).status == 200
            missing = await client.get("/api/vehicles/uav9")
            assert missing.status == 404 and "uav9" in (await missing.json())["error"]
        finally:
            await client.close()

    asyncio.run(main())


def test_the_page_its_files_and_the_map_are_served() -> None:
    async def main() -> None:
        state = fed_state()
        client = await _client(state)
        try:
            page = await client.get("/")
            html = await page.text()
            assert page.status == 200 and '<canvas id="map"' in html
            assert '<i class="swatch zone"></i>keep-out zone' in html
            for name, kind in (("live.js", "javascript"), ("live.css", "css")):
                response = await client.get(f"/static/{name}")
                assert response.status == 200 and kind in response.content_type
            assert (await client.get("/api/vehicles/uav1/map.png")).status == 404
            state.set_map(height_map_image(HeightMap(np.zeros((4, 6), np.float32), 1.0, 50.0)))
            png = await client.get("/api/vehicles/uav1/map.png")
            assert png.status == 200 and png.content_type == "image/png"
            assert (await png.read()).startswith(b"\x89PNG")
            summary = (await (await client.get("/api/vehicles")).json())[0]
            assert summary["map"] == {"url": "/api/vehicles/uav1/map.png",
                                      "extent_m": [-0.5, 5.5, -0.5, 3.5]}
        finally:
            await client.close()

    asyncio.run(main())


def test_a_vehicle_id_that_is_not_url_safe_still_has_its_map() -> None:
    async def main() -> None:
        state = LiveState()
        state.set_map(height_map_image(HeightMap(np.zeros((4, 6), np.float32), 1.0, 50.0)))
        state.feed("drone #2?", "status", {"phase": "plan"})
        client = await _client(state)
        try:
            url = (await (await client.get("/api/vehicles")).json())[0]["map"]["url"]
            assert url == "/api/vehicles/drone%20%232%3F/map.png"
            assert (await client.get(url)).status == 200
        finally:
            await client.close()

    asyncio.run(main())


def test_the_websocket_sends_the_vehicles_then_each_change() -> None:
    async def main() -> None:
        state = fed_state()
        client = await _client(state)
        try:
            socket_ = await client.ws_connect("/api/live")
            first = await asyncio.wait_for(socket_.receive_json(), 5)
            assert first["type"] == "vehicles" and first["vehicles"][0]["position"][0] == 50.0
            assert "plan" not in first["vehicles"][0]  # summaries only: the page fetches plans
            state.feed("uav1", "telemetry", sample(60.0, 3.0))
            while True:  # the first push may still carry the old sample
                message = await asyncio.wait_for(socket_.receive_json(), 5)
                if message["vehicles"][0]["position"][0] == 60.0:
                    break
            assert message["vehicles"][0]["cross_track_m"] == pytest.approx(3.0)
            await socket_.close()
        finally:
            await client.close()

    asyncio.run(main())


def test_a_port_in_use_is_one_line_and_port_0_gets_a_free_one() -> None:
    async def main() -> None:
        with socket.socket() as taken:
            taken.bind(("127.0.0.1", 0))
            taken.listen()
            port = taken.getsockname()[1]
            with pytest.raises(ListenError, match=f"cannot listen on 127.0.0.1:{port}: "
                                                  "address already in use"):
                async with LiveServer(LiveState(), "127.0.0.1", port):
                    pass
        async with LiveServer(LiveState(), "127.0.0.1", 0) as server:
            assert server.port != 0 and server.url == f"http://127.0.0.1:{server.port}/"

    asyncio.run(main())


# --- command lines ------------------------------------------------------------------------------


@pytest.mark.parametrize("text, expected", [
    ("127.0.0.1:8080", ("127.0.0.1", 8080)), ("0.0.0.0:80", ("0.0.0.0", 80)),
    ("[::1]:8080", ("::1", 8080)), ("localhost:0", ("localhost", 0))])
def test_listen_addresses(text: str, expected: tuple[str, int]) -> None:
    assert listen_address(text) == expected


@pytest.mark.parametrize("argv", [
    ["web", "--listen", "8080"], ["web", "--listen", "host:99999"], ["web", "--listen", ":80"],
    ["fly", "--mission", "m.yaml", "--web", "localhost"]])
def test_a_bad_listen_address_is_usage_exit_2(argv: list[str],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert "expected HOST:PORT" in capsys.readouterr().err.splitlines()[-1]


@pytest.mark.parametrize("argv, message", [
    (["web", "--mqtt", "http://127.0.0.1"], "--mqtt/--prefix: expected mqtt://"),
    (["web", "--prefix", "gcs/#"], "--mqtt/--prefix: 'gcs/#': MQTT wildcards")])
def test_a_bad_broker_url_or_prefix_is_one_line_exit_2(
        argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_a_broker_that_is_down_is_one_line_exit_4() -> None:
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = run_cli("web", "--mqtt", f"mqtt://127.0.0.1:{port}", "--listen", "127.0.0.1:0",
                     timeout_s=60)
    assert result.returncode == 4, result.stderr
    assert result.stderr.startswith(f"gcs-planner web: error: MQTT broker mqtt://127.0.0.1:{port} "
                                    "unreachable")
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


# --- feeds --------------------------------------------------------------------------------------


def test_mqtt_topics_name_the_vehicle_and_kind() -> None:
    assert vehicle_and_kind("gcs", "gcs/uav1/telemetry") == ("uav1", "telemetry")
    assert vehicle_and_kind("site/a", "site/a/uav2/plan") == ("uav2", "plan")
    assert vehicle_and_kind("", "uav3/status") == ("uav3", "status")
    for topic in ("gcs/uav1/command", "other/uav1/status", "gcs/uav1", "gcsx/uav1/status",
                  "gcs/uav1/extra/status"):
        assert vehicle_and_kind("gcs", topic) is None, topic


def test_a_tee_channel_publishes_to_all_and_takes_commands_from_the_first() -> None:
    first, second = LocalChannel(), LocalChannel()
    tee = TeeChannel(first, second)
    tee.publish_status("fly", 0.5)
    tee.publish_plan(PLAN)
    tee.publish_telemetry(sample(1.0, 2.0))
    for channel in (first, second):
        assert channel.statuses[-1]["phase"] == "fly" and channel.plans == [PLAN]
        assert channel.telemetry_count == 1
    first.commands.put_nowait(Abort())
    assert tee.commands.get_nowait() == Abort()


def test_a_flight_on_virtual_time_fills_the_view() -> None:
    world = load_world(load_mission(MISSIONS / "env3.yaml"))
    state = LiveState()
    outcome = run_virtual(lambda: fly(world, FlyOptions(in_process=True), lambda line: None,
                                      channel=live_channel(state, "uav1")))
    assert outcome.report.reached_goal
    vehicle = state.vehicle("uav1")
    assert vehicle["phase"] == "done"
    assert vehicle["plan"]["waypoints"] == outcome.plan.to_json_dict()["waypoints"]
    assert len(vehicle["plan"]["candidates"]) == 3 and vehicle["plan"]["zones"] == []
    # The trail is the flight: half-metre steps over the flown length, ending at the goal.
    assert len(vehicle["trail"]) >= 0.8 * outcome.report.flown_length_m / 0.5
    # Within the goal tolerance when it was reached, then braked and landed: 0.2-1.1 m off on
    # seeds 0-3 (1.12 m since the take-off waits for the listening for other ground stations).
    assert np.linalg.norm(np.subtract(vehicle["position"], world.mission.goal)[:2]) < \
        world.mission.controller.goal_tolerance_m + 0.5
    assert vehicle["cross_track_m"] is not None and vehicle["battery"]["remaining"] < 1.0


def test_fly_web_on_a_port_in_use_fails_in_one_line_before_flying() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = run_cli("fly", "--mission", str(MISSIONS / "env3.yaml"), "--web",
                         f"127.0.0.1:{port}", timeout_s=60)
    assert result.returncode == 1, result.stderr
    # (the blank line before it is the planning progress bar's, as for any error of fly)
    assert result.stderr.strip() == (f"gcs-planner fly: error: cannot listen on 127.0.0.1:{port}: "
                                     "address already in use")
