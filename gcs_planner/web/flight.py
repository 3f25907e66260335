"""`fly --web`: a flight in this process shown live, without a broker (and still mirrored to
the mission's broker when it has an mqtt section)."""

from __future__ import annotations

from ..flight import FlightOutcome, FlyOptions, fly
from ..flight.channel import LocalChannel, TeeChannel
from ..flight.context import Progress, Say
from ..mission.model import MqttSettings
from ..plan.world import World
from .maps import height_map_image
from .server import LiveServer
from .state import LiveState

DEFAULT_VEHICLE = MqttSettings().vehicle
"""The live view's name for a flight without an mqtt section: the name MQTT would give it."""


def live_channel(state: LiveState, vehicle: str) -> LocalChannel:
    """A LocalChannel whose every status, plan and telemetry sample feeds `state` as `vehicle`."""
    channel = LocalChannel()
    channel.on_publish.append(lambda kind, value: state.feed(vehicle, kind, value))
    return channel


async def fly_with_live_view(world: World, options: FlyOptions, say: Say, host: str, port: int,
                             progress: Progress | None = None) -> FlightOutcome:
    """Serve the live view on host:port (before anything flies: a port in use fails first),
    then fly as `flight.fly` does."""
    mqtt = world.mission.mqtt
    vehicle = mqtt.vehicle if mqtt is not None else DEFAULT_VEHICLE
    state = LiveState()
    # The map before the zones: the page draws the zones from each plan (they change in flight).
    state.set_map(height_map_image(world.bare_height_map, world.place))
    local = live_channel(state, vehicle)
    async with LiveServer(state, host, port) as server:
        say(f"live view: {server.url}")
        if mqtt is None:
            return await fly(world, options, say, progress, channel=local)
        from ..mqtt import MqttBridge

        async with MqttBridge(mqtt) as bridge:
            return await fly(world, options, say, progress, channel=TeeChannel(bridge, local))
