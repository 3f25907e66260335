"""`gcs-planner web --mqtt` as a user runs it, against a real Mosquitto: vehicles published by
the agent's own MqttBridge show up in /api/vehicles, with the --mission map; a broker restart
is ridden out; Ctrl-C ends it."""

from __future__ import annotations

import asyncio
import re
import signal
import subprocess
import sys
import time

import aiohttp
import pytest
from helpers import MISSIONS, REPO

from gcs_planner.mission.model import MqttSettings
from gcs_planner.mqtt import MqttBridge, telemetry_sample

pytestmark = pytest.mark.e2e

PLAN = {"waypoints": [[10, 10, 5], [200, 10, 5]], "chosen": "mutation", "length_m": 190.0,
        "candidates": [{"name": "mutation", "length_m": 190.0, "path": [[10, 10, 5],
                                                                       [200, 10, 5]]}]}


def start_web(broker_url: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_planner", "web", "--mqtt", broker_url, "--listen",
         "127.0.0.1:0", "--mission", str(MISSIONS / "env3.yaml")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # the first line says where it serves
    found = re.match(r"live view: (http://127\.0\.0\.1:\d+/) ", line)
    if found is None:
        proc.kill()
        pytest.fail(f"no address in {line!r}: {proc.communicate()[1]}")
    return proc, found.group(1)


def test_web_shows_every_vehicle_publishing_under_the_prefix(broker) -> None:
    proc, base = start_web(broker.url)
    try:
        asyncio.run(_publish_and_watch(broker.url, base))
        broker.kill()
        broker.start()
        asyncio.run(_wait_for_position(broker.url, base, [42.0, 13.0, 5.0]))
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130
    lines = err.strip().splitlines()
    assert lines[-1] == "gcs-planner web: interrupted" and "Traceback" not in err
    # The broker's restart: retries with backoff, then back.
    assert "retrying in 0.5 s" in lines[0] and lines[-2].endswith(": reconnected"), err


async def _publish_and_watch(broker_url: str, base: str) -> None:
    bridges = [MqttBridge(MqttSettings(url=broker_url, vehicle=name, telemetry_hz=50))
               for name in ("uav1", "uav2")]
    other = MqttBridge(MqttSettings(url=broker_url, prefix="elsewhere", vehicle="uav3"))
    async with bridges[0], bridges[1], other, aiohttp.ClientSession() as http:
        for bridge in bridges:
            bridge.publish_status("fly", 0.5)
            bridge.publish_plan(PLAN)
        other.publish_status("fly", 0.5)
        deadline = time.monotonic() + 20
        while True:
            for k, bridge in enumerate(bridges):
                bridge.publish_telemetry(telemetry_sample(
                    position_m=[20.0 + k, 13.0, 5.0], velocity_m_s=[1, 0, 0], yaw_deg=0,
                    battery_remaining=0.9, battery_voltage_v=16.0, mode="OFFBOARD",
                    armed=True))
            async with http.get(f"{base}api/vehicles") as response:
                vehicles = await response.json()
            if [v["id"] for v in vehicles] == ["uav1", "uav2"] and all(
                    v["position"] and v["plan"] for v in vehicles):
                break
            assert time.monotonic() < deadline, vehicles
            await asyncio.sleep(0.1)
        for k, vehicle in enumerate(vehicles):
            assert vehicle["phase"] == "fly" and vehicle["position"] == [20.0 + k, 13.0, 5.0]
            assert vehicle["plan"]["waypoints"] == PLAN["waypoints"]
            assert vehicle["cross_track_m"] == pytest.approx(3.0)
            assert vehicle["battery"]["remaining"] == 0.9
            assert vehicle["map"]["extent_m"] == [-0.5, 699.5, -0.5, 449.5]  # env3: 700 x 450
        async with http.get(f"{base}api/vehicles/uav2/map.png") as response:
            assert response.status == 200 and (await response.read()).startswith(b"\x89PNG")
    # A bridge that closes publishes "offline": the view shows it, and keeps the vehicle.
    async with aiohttp.ClientSession() as http:
        deadline = time.monotonic() + 10
        while True:
            async with http.get(f"{base}api/vehicles/uav1") as response:
                if (await response.json())["phase"] == "offline":
                    break
            assert time.monotonic() < deadline
            await asyncio.sleep(0.1)


async def _wait_for_position(broker_url: str, base: str, position: list[float]) -> None:
    """Publish uav1 at `position` until the view shows it there (it reconnects with backoff)."""
    bridge = MqttBridge(MqttSettings(url=broker_url, vehicle="uav1"))
    async with bridge, aiohttp.ClientSession() as http:
        deadline = time.monotonic() + 30
        while True:
            bridge.publish_telemetry(telemetry_sample(position_m=position, velocity_m_s=[0, 0, 0],
                                                      yaw_deg=0))
            async with http.get(f"{base}api/vehicles/uav1") as response:
                if (await response.json())["position"] == position:
                    return
            assert time.monotonic() < deadline, "the view never came back"
            await asyncio.sleep(0.2)


def test_fly_web_feeds_both_the_live_view_and_the_missions_broker(broker, tmp_path) -> None:
    from helpers.flight import Watcher, finish, start_fly

    watcher = Watcher(broker.port)
    proc = start_fly(tmp_path, broker.url, "--web", "127.0.0.1:0")
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            found = re.match(r"live view: (http://127\.0\.0\.1:\d+/)$", line.strip())
            if found:
                break
        else:
            pytest.fail(f"fly exited without serving: {finish(proc)}")
        flying = asyncio.run(_wait_until_flying(found.group(1)))
        assert flying["id"] == "uav1" and flying["map"]["extent_m"] == [-0.5, 699.5, -0.5, 449.5]
        assert len(flying["plan"]["candidates"]) == 3
        watcher.wait_for("telemetry", lambda payload: payload["mode"] == "OFFBOARD", 30)
        code, out = finish(proc)
        assert code == 0, out
    finally:
        proc.kill()
        watcher.close()


async def _wait_until_flying(base: str) -> dict:
    async with aiohttp.ClientSession() as http:
        deadline = time.monotonic() + 90
        while True:
            async with http.get(f"{base}api/vehicles") as response:
                vehicles = await response.json()
            if vehicles and vehicles[0]["phase"] == "fly" and vehicles[0]["position"]:
                return vehicles[0]
            assert time.monotonic() < deadline, vehicles
            await asyncio.sleep(0.1)
