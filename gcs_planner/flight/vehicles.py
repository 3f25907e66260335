"""Where the vehicle is and which client talks to it: `open_backend` yields a connected
`VehicleBackend` for `--connect URL`, the built-in SITL as a child process (over loopback
UDP, as PX4 SITL sends to its ground station), or the built-in SITL in this process (over an
in-memory link: on a VirtualTimeLoop the whole flight runs on virtual time)."""

from __future__ import annotations

import contextlib
import dataclasses
import socket
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, Protocol

from sitl_stub import SitlSettings
from sitl_stub.cli import argv_of

from ..link.clock import VehicleClock
from ..link.connection import ARDUPILOT
from ..mission import Mission
from ..plan.world import World
from .backend import VehicleBackend
from .options import FlyOptions

Say = Callable[[str], None]


class Connect(Protocol):
    """connect_mavlink or connect_mavsdk."""

    def __call__(self, url: str, mission: Mission, clock: VehicleClock, say: Say, /,
                 after_bind: Any = None) -> contextlib.AbstractAsyncContextManager[VehicleBackend]:
        ...


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def open_backend(mission: Mission, options: FlyOptions, clock: VehicleClock,
                       say: Say) -> AsyncIterator[VehicleBackend]:
    """A connected backend for the mission's vehicle ."""
    link = mission.link
    url = options.connect or link.url
    connect: Connect
    if link.backend == "mavsdk":
        from .mavsdk_backend import connect_mavsdk as connect
    else:
        from .mavlink_backend import connect_mavlink as connect
    if url is not None:
        async with connect(url, mission, clock, say) as backend:
            yield backend
        return
    if options.in_process:
        async with _in_process_sitl(mission, options, clock, say) as backend:
            yield backend
        return
    from .sitl_process import builtin_sitl

    port = free_udp_port()
    say(f"starting the built-in SITL ({link.flavor}, speedup {clock.speedup:g}) on udp "
        f"127.0.0.1:{port}")
    # The client binds first (it is a listening URL); the stub starts sending after.
    sitl = builtin_sitl(argv_of(dataclasses.replace(
        sitl_settings(mission, options, clock), urls=(f"udpout://127.0.0.1:{port}",))))
    async with connect(f"udpin://127.0.0.1:{port}", mission, clock, say,
                       after_bind=sitl) as backend:
        yield backend


def sitl_settings(mission: Mission, options: FlyOptions, clock: VehicleClock) -> SitlSettings:
    """The built-in SITL's settings (a child process's or one in process): `options.sitl`, with
    the mission's flavor, file and signing key file, the clock's speedup and `options.seed`."""
    settings = dataclasses.replace(options.sitl or SitlSettings(), flavor=mission.link.flavor,
                                   speedup=clock.speedup, seed=options.seed or 0,
                                   mission=Path(mission.source))
    if mission.link.signing_key_file is not None:  # the stub reads the same key file
        settings = dataclasses.replace(settings, signing_key_file=mission.link.signing_key_file)
    wind = mission.wind
    if wind is not None and wind != "autopilot" and settings.wind[0] == 0.0:  # the plan's
        params = dict(settings.params)
        if mission.link.flavor == ARDUPILOT:  # its height profile (SIH's wind is uniform)
            params.setdefault("SIM_WIND_T", 0.0 if wind.profile == "sqrt" else 1.0)
            params.setdefault("SIM_WIND_T_ALT", wind.reference_height_m)
        settings = dataclasses.replace(settings, wind=(wind.speed_m_s, wind.from_deg, 0.0),
                                       params=params)
    return settings


def sitl_on_a_real_map(world: World, options: FlyOptions, directory: Path) -> FlyOptions:
    """A real map's built-in SITL (the stub reads picture maps only): its grid as a .npz in
    `directory`, the map's anchor as home and the start as the spawn, unless given."""
    import numpy as np

    hm, mission = world.height_map, world.mission
    path = directory / "heights.npz"
    np.savez(path, heights=np.asarray(hm.heights, dtype=np.float32),
             resolution_m=hm.resolution_m)
    sitl = options.sitl or SitlSettings()
    start = mission.start_m
    home = (mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_m)
    sitl = dataclasses.replace(
        sitl, heights=path, home=sitl.home or home,
        spawn=sitl.spawn or (None if start is None else (start[0], start[1])))
    return dataclasses.replace(options, sitl=sitl)


@contextlib.asynccontextmanager
async def _in_process_sitl(mission: Mission, options: FlyOptions, clock: VehicleClock,
                           say: Say) -> AsyncIterator[VehicleBackend]:
    from sitl_stub import Sitl

    from ..errors import MissionError
    from ..link.transport import MemoryTransport
    from .mavlink_backend import connect_mavlink

    if mission.link.backend != "pymavlink":
        raise MissionError("the in-process SITL talks to link.backend pymavlink only")
    settings = sitl_settings(mission, options, clock)
    sitl = Sitl(dataclasses.replace(settings, urls=()).to_config())
    transport = MemoryTransport(name="sitl")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    say(f"built-in SITL in process ({sitl.settings.flavor})")
    async with sitl:
        async with connect_mavlink(transport, mission, clock, say) as backend:
            yield backend
