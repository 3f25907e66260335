"""One ground station per vehicle (issue 19 item 4): before changing anything on the vehicle
the agent listens for another ground station commanding it and refuses to take off; two agents
started together on one vehicle: one flies, the other refuses. On virtual time, the stub in
this process with one in-memory link per ground station (it routes between them as PX4 and
ArduPilot do: heartbeats forwarded, PX4's acks on every link)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import re
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import MISSIONS
from helpers.virtual_flight import position, until_status, world_and_plan
from pymavlink.dialects.v20 import ardupilotmega as M

from gcs_planner.errors import FlightError
from gcs_planner.flight import FlyOptions, sequencer
from gcs_planner.flight.channel import LocalChannel
from gcs_planner.flight.mavlink_backend import connect_mavlink
from gcs_planner.flight.vehicles import free_udp_port, sitl_settings
from gcs_planner.link.clock import VehicleClock, run_virtual
from gcs_planner.link.transport import MemoryTransport
from gcs_planner.mission import Mission
from gcs_planner.mqtt.protocol import Resume
from sitl_stub import Sitl

REFUSAL = re.compile(r"^another ground station, system (\d+), commands this vehicle")


@contextlib.asynccontextmanager
async def _stub_for(mission: Mission, flavor: str) -> AsyncIterator[Sitl]:
    settings = sitl_settings(mission, FlyOptions(in_process=True), VehicleClock())
    settings = dataclasses.replace(settings, flavor=flavor, urls=())
    async with Sitl(settings.to_config()) as sitl:
        yield sitl


def _share(monkeypatch: pytest.MonkeyPatch, sitl: Sitl) -> None:
    """Every flight's backend on its own memory link into `sitl`."""
    count = 0

    @contextlib.asynccontextmanager
    async def open_backend(mission: Mission, options: FlyOptions, clock: VehicleClock,
                           say: Any) -> AsyncIterator[Any]:
        nonlocal count
        count += 1
        transport = MemoryTransport(name=f"gcs{count}")
        transport.to_peer = sitl.attach_memory_link(transport.feed, name=f"gcs{count}")
        async with connect_mavlink(transport, mission, clock, say) as backend:
            yield backend

    monkeypatch.setattr(sequencer, "open_backend", open_backend)


async def _intruder(sitl: Sitl, system: int, component: int, flavor: str,
                    command_after_s: float | None) -> None:
    """Another ground station: heartbeats at 1 Hz, and from `command_after_s` on, a mode
    command every 0.2 s (as one retrying until the vehicle takes it: ArduPilot refuses GUIDED
    before its estimator is ready)."""
    feed = sitl.attach_memory_link(lambda data: None, name="intruder")
    codec = M.MAVLink(None, system, component)
    heartbeat = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                            M.MAV_STATE_ACTIVE, 3)
    custom = (3, 0) if flavor == "px4" else (4, 0)  # POSCTL / GUIDED: a change on the ground
    loop = asyncio.get_running_loop()
    started = loop.time()
    beat = -1.0
    while True:
        if loop.time() - beat >= 1.0:
            beat = loop.time()
            feed(heartbeat.pack(codec))
        if command_after_s is not None and loop.time() - started >= command_after_s:
            feed(M.MAVLink_command_long_message(
                1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *custom,
                0, 0, 0, 0).pack(codec))
        await asyncio.sleep(0.2)


def _fly_beside(monkeypatch: pytest.MonkeyPatch, flavor: str, intruder: tuple | None,
                seeds: tuple[int, ...], mode: str = "offboard",
                ) -> tuple[list[Any], list[list[str]], Sitl]:
    """Flights (one per seed) on one stub, beside an optional intruder (system, component,
    command_after_s); each flight's outcome or exception, its lines, and the stub."""
    world, plan = world_and_plan("env1", mode)
    world = dataclasses.replace(world, mission=world.mission.with_overrides(
        link={"flavor": flavor}))
    lines: list[list[str]] = [[] for _ in seeds]
    holder: list[Sitl] = []

    async def main() -> list[Any]:
        async with _stub_for(world.mission, flavor) as sitl:
            holder.append(sitl)
            _share(monkeypatch, sitl)
            helper = None if intruder is None else asyncio.create_task(
                _intruder(sitl, *intruder[:2], flavor, intruder[2]))
            flights = [sequencer.fly(world, FlyOptions(plan=plan, in_process=True, seed=seed),
                                     out.append, channel=LocalChannel())
                       for seed, out in zip(seeds, lines, strict=True)]
            try:
                return list(await asyncio.gather(*flights, return_exceptions=True))
            finally:
                if helper is not None:
                    helper.cancel()

    return run_virtual(main), lines, holder[0]


@pytest.mark.parametrize(("flavor", "system"), [("px4", 66), ("px4", 255), ("ardupilot", 66),
                                                ("ardupilot", 255)])
def test_another_station_commanding_before_the_take_off_is_refused(
        monkeypatch: pytest.MonkeyPatch, flavor: str, system: int) -> None:
    (result,), (lines,), sitl = _fly_beside(monkeypatch, flavor, (system, 190, 1.0), (1,))
    assert isinstance(result, FlightError), (result, lines)
    match = REFUSAL.match(str(result))
    assert match and int(match.group(1)) == system, str(result)
    assert "\n" not in str(result)
    assert not sitl.armed and sitl.autopilot.core.flew_since_arm is False
    fence = sitl.autopilot.missions.items(M.MAV_MISSION_TYPE_FENCE)
    assert not fence  # refused before anything on the vehicle was changed


def test_a_watching_station_is_reported_and_the_flight_flies(
        monkeypatch: pytest.MonkeyPatch) -> None:
    (result,), (lines,), sitl = _fly_beside(monkeypatch, "px4", (66, 190, None), (1,))
    assert not isinstance(result, BaseException), (result, lines)
    assert result.report.reached_goal
    assert any("another ground station is on the link (system 66, component 190)" in line
               for line in lines)
    assert not any("commands this vehicle" in line for line in lines)


# One combination in the fast tier, the rest in e2e (each is two flights on sockets, ~5 s).
@pytest.mark.parametrize(("flavor", "mode"), [
    ("px4", "offboard"), pytest.param("ardupilot", "offboard", marks=pytest.mark.e2e),
    pytest.param("px4", "mission", marks=pytest.mark.e2e),
    pytest.param("ardupilot", "mission", marks=pytest.mark.e2e)])
def test_two_agents_on_one_vehicle_one_flies_the_other_refuses(
        monkeypatch: pytest.MonkeyPatch, flavor: str, mode: str) -> None:
    results, lines, sitl = _fly_beside(monkeypatch, flavor, None, (1, 2), mode)
    refused = [r for r in results if isinstance(r, FlightError)]
    flown = [r for r in results if not isinstance(r, BaseException)]
    assert len(refused) == 1 and len(flown) == 1, (results, lines)
    assert REFUSAL.match(str(refused[0])) and "system 255" in str(refused[0])
    assert flown[0].report.reached_goal and sitl.collisions == 0
    winner = lines[results.index(flown[0])]
    assert not any("commands this vehicle" in line for line in winner), winner


def test_another_station_commanding_in_flight_is_warned_and_held(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A flight command acknowledged for another system mid-flight (PX4 acks on every link):
    warn, hold on the path (paused) until a resume, then fly on to the goal."""
    world, plan = world_and_plan("env1", "offboard")
    lines: list[str] = []
    channel = LocalChannel()
    held: list[np.ndarray] = []

    async def intrude(sitl: Sitl) -> None:
        await until_status(channel, "fly", 0.3)
        feed = sitl.attach_memory_link(lambda data: None, name="intruder")
        feed(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 5, -1, 0,
                                            0, 0, 0).pack(M.MAVLink(None, 66, 190)))
        await until_status(channel, "paused")
        await asyncio.sleep(8.0)
        held.append(position(channel))
        await asyncio.sleep(3.0)
        held.append(position(channel))
        await channel.commands.put(Resume())

    async def main() -> Any:
        async with _stub_for(world.mission, "px4") as sitl:
            _share(monkeypatch, sitl)
            helper = asyncio.create_task(intrude(sitl))
            try:
                return await sequencer.fly(world, FlyOptions(plan=plan, in_process=True),
                                           lines.append, channel=channel)
            finally:
                helper.cancel()

    outcome = run_virtual(main)
    warned = [line for line in lines if "commands this vehicle" in line]
    assert len(warned) == 1 and warned[0].startswith(
        "WARNING: another ground station, system 66, commands this vehicle: the vehicle "
        "acknowledged its MAV_CMD_DO_CHANGE_SPEED") and warned[0].endswith(
        "holding (resume to fly on)"), lines
    assert len(held) == 2 and np.linalg.norm(held[1] - held[0]) < 0.5, held
    assert outcome.report.reached_goal and outcome.report.collisions == 0
    assert [(a["command"], a["accepted"]) for a in channel.acks] == [("resume", True)]


@pytest.mark.e2e
def test_two_fly_processes_on_one_stub_one_flies_the_other_refuses(tmp_path: Path) -> None:
    """The issue's case: a stub on udpin and two `fly --connect udpout` 0.2 s apart."""
    port = free_udp_port()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    mission = MISSIONS / "env1.yaml"
    stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--mavlink",
                             f"udpin://127.0.0.1:{port}", "--mission", str(mission),
                             "--speedup", "5"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        agents = []
        for i in range(2):
            agents.append(subprocess.Popen(
                [sys.executable, "-m", "gcs_planner", "fly", "-m", str(mission), "--connect",
                 f"udpout://127.0.0.1:{port}", "--speedup", "5", "--report",
                 str(tmp_path / f"r{i}")], env=env, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True))
            time.sleep(0.2)
        outs = [agent.communicate(timeout=400)[0] for agent in agents]
    finally:
        stub.terminate()
        stub.wait(10)
    codes = sorted(agent.returncode for agent in agents)
    assert codes == [0, 5], outs
    loser = outs[[a.returncode for a in agents].index(5)]
    assert "another ground station, system 255, commands this vehicle" in loser, loser
