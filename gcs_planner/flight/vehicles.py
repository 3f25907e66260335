"""Where the vehicle is and which client talks to it: `open_backend` yields a connected
`VehicleBackend` for `--connect URL`, the built-in SITL as a child process (over loopback
UDP, as PX4 SITL sends to its ground station), or the built-in SITL in this process (over an
in-memory link: on a VirtualTimeLoop the whole flight runs on virtual time)."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import AsyncIterator, Callable

from ..link.clock import VehicleClock
from ..mission import Mission
from .backend import VehicleBackend
from .options import FlyOptions

Say = Callable[[str], None]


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
    sitl = builtin_sitl(["--mavlink", f"udpout://127.0.0.1:{port}",
                         *sitl_arguments(mission, options, clock)])
    async with connect(f"udpin://127.0.0.1:{port}", mission, clock, say,
                       after_bind=sitl) as backend:
        yield backend


def sitl_arguments(mission: Mission, options: FlyOptions, clock: VehicleClock) -> list[str]:
    """The built-in SITL's command line (a child process's, or parsed for one in process)."""
    args = ["--flavor", mission.link.flavor, "--speedup", f"{clock.speedup:g}",
            "--seed", str(options.seed or 0), *options.sitl_args]
    if mission.link.signing_key_file is not None:  # the stub reads the same key file
        args += ["--signing-key-file", str(mission.link.signing_key_file)]
    return args + ([] if mission.source is None else ["--mission", str(mission.source)])


@contextlib.asynccontextmanager
async def _in_process_sitl(mission: Mission, options: FlyOptions, clock: VehicleClock,
                           say: Say) -> AsyncIterator[VehicleBackend]:
    import argparse
    import dataclasses

    from sitl_stub.cli import add_arguments, config_from_args
    from sitl_stub.server import Sitl

    from ..errors import MissionError
    from ..link.transport import MemoryTransport
    from .mavlink_backend import connect_mavlink

    if mission.link.backend != "pymavlink":
        raise MissionError("the in-process SITL talks to link.backend pymavlink only")
    parser = argparse.ArgumentParser(prog="built-in SITL")
    add_arguments(parser)
    config = config_from_args(parser.parse_args(sitl_arguments(mission, options, clock)))
    sitl = Sitl(dataclasses.replace(config, urls=()))
    transport = MemoryTransport(name="sitl")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    say(f"built-in SITL in process ({sitl.settings.flavor})")
    async with sitl:
        async with connect_mavlink(transport, mission, clock, say) as backend:
            yield backend
