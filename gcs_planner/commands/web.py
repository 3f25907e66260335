"""`gcs-planner web`: the live view of every vehicle publishing to an MQTT broker."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..mission.model import MqttFileField, MqttFiles
    from ..mqtt.login import BrokerLogin
    from ..web import MapImage

DEFAULT_LISTEN = "127.0.0.1:8080"


def listen_address(text: str) -> tuple[str, int]:
    """argparse type of --listen / --web: HOST:PORT (IPv6 as [::1]:PORT); port 0 picks one."""
    host, sep, port = text.strip().rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return host, int(port)


MQTT_LOGIN_OPTIONS: dict[str, MqttFileField] = {
    "mqtt_password_file": "password_file", "mqtt_ca": "ca_file", "mqtt_cert": "cert_file",
    "mqtt_key": "key_file"}
"""Command-line option (argparse dest) -> the mqtt section's field it sets."""


def add_mqtt_login_arguments(parser: argparse.ArgumentParser) -> None:
    """--mqtt-password-file, --mqtt-ca, --mqtt-cert, --mqtt-key (see docs/mqtt.md)."""
    parser.add_argument("--mqtt-password-file", type=Path, metavar="FILE",
                        help="the broker password of the URL's user, on one line, in a file "
                             "private to its owner (default: $GCS_PLANNER_MQTT_PASSWORD)")
    parser.add_argument("--mqtt-ca", type=Path, metavar="FILE",
                        help="mqtts: PEM CA certificate(s) the broker's must chain to "
                             "(default: the system's)")
    parser.add_argument("--mqtt-cert", type=Path, metavar="FILE",
                        help="mqtts: PEM client certificate (with --mqtt-key, or a key inside)")
    parser.add_argument("--mqtt-key", type=Path, metavar="FILE",
                        help="mqtts: PEM private key of --mqtt-cert, unencrypted, private")


def mqtt_login_fields(args: argparse.Namespace) -> MqttFiles:
    """The mqtt section's file fields given on the command line, as absolute paths."""
    files: MqttFiles = {}
    for dest, field in MQTT_LOGIN_OPTIONS.items():
        if getattr(args, dest) is not None:
            files[field] = getattr(args, dest).absolute()
    return files


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mqtt", metavar="URL", default="mqtt://127.0.0.1:1883",
                        help="broker to follow: mqtt://[user@]host[:port] or mqtts:// "
                             "(default mqtt://127.0.0.1:1883)")
    add_mqtt_login_arguments(parser)
    parser.add_argument("--prefix", default="gcs",
                        help="topic prefix: vehicles publish PREFIX/VEHICLE/{status,plan,"
                             "telemetry} (default gcs)")
    parser.add_argument("--listen", type=listen_address, default=DEFAULT_LISTEN,
                        metavar="HOST:PORT",
                        help=f"address to serve the page on (default {DEFAULT_LISTEN}, this "
                             "machine only; 0.0.0.0:8080 for every interface)")
    parser.add_argument("--mission", "-m", type=Path,
                        help="mission file whose height map is drawn under every vehicle "
                             "(MQTT carries no map)")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from ..errors import MissionError
    from ..mission.model import check_topic_levels, parse_broker_url
    from ..mqtt.login import broker_login

    try:
        address = parse_broker_url(args.mqtt)
        prefix = check_topic_levels(args.prefix, several=True)
    except ValueError as exc:
        raise MissionError(f"--mqtt/--prefix: {exc}") from None
    login = broker_login(address, **mqtt_login_fields(args))
    image = None
    if args.mission is not None:
        from ..mission import load_mission
        from ..plan.world import load_world, mission_height_map
        from ..web import height_map_image

        mission = load_mission(args.mission)
        if mission.map.source is not None:  # a real place is drawn as its relief
            world = load_world(mission)  # the zones: drawn from each plan, not in the map
            image = height_map_image(world.bare_height_map, world.place)
        else:
            image = height_map_image(mission_height_map(mission))
    host, port = args.listen
    asyncio.run(_serve(login, prefix, host, port, image))
    return 0


async def _serve(login: BrokerLogin, prefix: str, host: str, port: int,
                 image: MapImage | None) -> None:
    import asyncio
    import signal
    import sys

    from ..web import LiveServer, LiveState
    from ..web.mqtt_feed import MqttFeed

    def warn(line: str) -> None:
        print(f"gcs-planner web: {line}", file=sys.stderr, flush=True)

    state = LiveState()
    if image is not None:
        state.set_map(image)
    # Ctrl-C stops it even when a shell started it with SIGINT ignored (a script's `&`).
    interrupted = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGINT, interrupted.set)
    async with MqttFeed(state, login, prefix, warn), LiveServer(state, host, port) as server:
        print(f"live view: {server.url} (vehicles under {prefix or '(no prefix)'}/ on "
              f"{login.address.display}; Ctrl-C stops)", flush=True)
        await interrupted.wait()
    raise KeyboardInterrupt  # the CLI says "interrupted", exit 130
