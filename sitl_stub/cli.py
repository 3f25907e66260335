"""Command line of the stub: `python -m sitl_stub` and `gcs-planner sitl` share this parser.

Prints one line when listening, e.g.
`sitl_stub ready: udpin://127.0.0.1:14540 flavor=px4 sysid=1 speedup=20`, and exits 0 on
SIGTERM / SIGINT. Bad input: one line on stderr, exit 2; a port that cannot be bound: exit 4.
Heavy imports wait until `run`, so building the parser stays cheap. Parsed arguments become a
`SitlSettings` (`settings_from_args`), which builds the server's config; `argv_of` turns
settings back into a command line (for a stub process), next to the parser it must match.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from .settings import DEFAULT_URL, MAX_SPEEDUP, OFFBOARD_LOSS, SitlSettings

if TYPE_CHECKING:
    from collections.abc import Callable

    from .server import Sitl, SitlConfig

__all__ = ["MAX_SPEEDUP", "OFFBOARD_LOSS", "add_arguments", "argv_of", "config_from_args",
           "main", "run", "settings_from_args"]


def _floats(count: tuple[int, ...], what: str) -> Callable[[str], tuple[float, ...]]:
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) not in count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return values
    return parse


def _number(low: float, high: float, what: str,
            low_open: bool = False) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (low < value if low_open else low <= value) or not value <= high:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value
    return parse


_probability = _number(0.0, 1.0, "a probability 0..1")
_non_negative = _number(0.0, 1e12, "a number >= 0")
_positive = _number(0.0, 1e12, "a positive number", low_open=True)
_speedup = _number(0.0, MAX_SPEEDUP, f"a positive number up to {MAX_SPEEDUP:g} (the fastest the "
                   "stub keeps up with)", low_open=True)


def _home(text: str) -> tuple[float, ...]:
    """--home LAT,LON,ALT: finite, latitude within +-90 and longitude within +-180 degrees."""
    lat, lon, alt = _floats((3,), "LAT,LON,ALT")(text)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(
            f"latitude must be within -90..90 and longitude within -180..180 degrees, got {text!r}")
    return lat, lon, alt


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        sep = ""
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name, number


def _outage(text: str) -> tuple[float, float, bool]:
    fields = text.split(":")
    down = fields[2:] == ["down"]
    try:
        start, length = float(fields[0]), float(fields[1])
        valid = (len(fields) == 2 or down) and math.isfinite(start + length) \
            and start >= 0 and length > 0
    except (ValueError, IndexError):
        valid = False
    if not valid:
        raise argparse.ArgumentTypeError(
            f"expected START:SECONDS[:down] (simulated seconds), got {text!r}")
    return start, length, down


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The stub's options (shared by `python -m sitl_stub` and `gcs-planner sitl`)."""
    parser.add_argument("--mavlink", action="append", metavar="URL",
                        help="udpin://HOST:PORT (bind, answer every sender), udpout://HOST:PORT "
                             "(send to a ground station), tcpin://HOST:PORT (TCP server); "
                             "repeatable; port 0 picks a free port "
                             "(default udpin://127.0.0.1:14540)")
    parser.add_argument("--flavor", choices=("px4", "ardupilot"),
                        help="autopilot to imitate (default: the mission's link.flavor, or px4)")
    parser.add_argument("--home", type=_home, metavar="LAT,LON,ALT",
                        help="map origin in degrees and metres AMSL (write --home=-0.93,-78.6,2800 "
                             "for southern or western coordinates)")
    parser.add_argument("--mission", type=Path, metavar="YAML",
                        help="mission file: its map (collisions), home, flavor, start, limits")
    parser.add_argument("--heights", type=Path, metavar="NPZ",
                        help="a real map's grid (numpy .npz: heights in map metres, image row "
                             "order, and resolution_m), as gcs-planner fly writes it; it "
                             "replaces the mission's map")
    parser.add_argument("--spawn", type=_floats((2, 3), "X,Y[,Z]"), metavar="X,Y[,Z]",
                        help="boot position in map metres (default: under the mission's start)")
    parser.add_argument("--speedup", type=_speedup, default=1.0,
                        help="simulated time runs this many times faster than wall time "
                             f"(at most {MAX_SPEEDUP:g})")
    parser.add_argument("--seed", type=int, default=0, help="seed of faults and gusts")
    parser.add_argument("--loss", type=_probability, default=0.0, help="packet loss, each way")
    parser.add_argument("--duplicate", type=_probability, default=0.0,
                        help="packet duplication probability, each way")
    parser.add_argument("--reorder", type=_probability, default=0.0,
                        help="probability that a packet is swapped with the next, each way")
    parser.add_argument("--latency-ms", type=_non_negative, default=0.0,
                        help="one-way latency (simulated milliseconds)")
    parser.add_argument("--wind", type=_floats((2, 3), "SPEED,FROM_DEG[,TURB]"),
                        metavar="SPEED,FROM_DEG[,TURB]",
                        help="wind in m/s from a compass bearing (where it comes from), and "
                             "its turbulence in m/s: the flavor's simulator parameters "
                             "(ardupilot SIM_WIND_SPD/_DIR/_TURB, px4 SIH_WIND_N/_E)")
    parser.add_argument("--gust", type=_non_negative, default=0.0, metavar="STD",
                        help="slow gusts (3 s correlation), standard deviation in m/s")
    parser.add_argument("--log", type=Path, metavar="CSV", help="write the true state as CSV")
    parser.add_argument("--log-hz", type=_positive, default=20.0, help="CSV rows per sim second")
    parser.add_argument("--physics-hz", type=_positive, default=100.0,
                        help="physics rate in simulated Hz (>= 100)")
    parser.add_argument("--sysid", type=int, default=1, choices=range(1, 256), metavar="N",
                        help="MAVLink system id")
    parser.add_argument("--estimator-delay", type=_non_negative, metavar="S",
                        help="seconds until the position estimate is ready "
                             "(default px4 5, ardupilot 10)")
    parser.add_argument("--gcs-loss", choices=("rtl", "land", "hold", "none"),
                        help="action when GCS heartbeats stop (default none, as PX4 and "
                             "ArduPilot ship; sets NAV_DLL_ACT or FS_GCS_ENABLE)")
    parser.add_argument("--offboard-loss", choices=tuple(OFFBOARD_LOSS),
                        help="px4: action when offboard setpoints stop (COM_OBL_RC_ACT, "
                             "default hold)")
    parser.add_argument("--param", type=_param, action="append", default=[],
                        metavar="NAME=VALUE", help="set a parameter at boot (repeatable)")
    parser.add_argument("--signing-key-file", type=Path, metavar="FILE",
                        help="MAVLink 2 signing: the 32-byte key in FILE (64 hex digits or 32 "
                             "raw bytes, readable by its owner only); sign everything sent, "
                             "obey only correctly signed frames")
    parser.add_argument("--battery-wh", type=_positive, metavar="WH",
                        help="battery capacity in Wh (default 75: about nine env3 flights)")
    parser.add_argument("--link-outage", type=_outage, action="append", default=[],
                        metavar="START:SECONDS[:down]",
                        help="drop everything both ways (down: only what the vehicle sends) "
                             "on every link from simulated time START for SECONDS "
                             "(repeatable): a ground station losing its link")


def settings_from_args(args: argparse.Namespace) -> SitlSettings:
    """The SitlSettings of parsed arguments (`argv_of` is the way back)."""
    wind: tuple[float, ...] = args.wind or (0.0, 0.0)
    return SitlSettings(
        urls=tuple(args.mavlink or (DEFAULT_URL,)), flavor=args.flavor, home=args.home,
        mission=args.mission, heights=args.heights, spawn=args.spawn, speedup=args.speedup,
        seed=args.seed,
        loss=args.loss, duplicate=args.duplicate, reorder=args.reorder,
        latency_ms=args.latency_ms,
        wind=(wind[0], wind[1], wind[2] if len(wind) > 2 else 0.0), gust_m_s=args.gust,
        log=args.log, log_hz=args.log_hz,
        physics_hz=args.physics_hz, system_id=args.sysid,
        estimator_delay_s=args.estimator_delay, gcs_loss=args.gcs_loss,
        offboard_loss=args.offboard_loss, params=dict(args.param),
        signing_key_file=args.signing_key_file, battery_wh=args.battery_wh,
        link_outages=tuple(args.link_outage))


def argv_of(settings: SitlSettings) -> list[str]:
    """The command line that `add_arguments` parses back into `settings` (options left at their
    defaults are left out; `--flag=VALUE` so a negative number is not taken for a flag).
    Numbers as repr, so they come back exactly. A stub process needs a URL: settings without
    one raise SitlError."""
    s, default = settings, SitlSettings()
    if not s.urls:
        from .world import SitlError

        raise SitlError("a stub process needs at least one --mavlink URL")

    def number(value: float) -> str:
        return repr(float(value))  # exact, and plain for numpy floats too

    def numbers(values: tuple[float, ...]) -> str:
        return ",".join(number(v) for v in values)

    argv = [] if s.urls == default.urls else [f"--mavlink={url}" for url in s.urls]
    for flag, text in (
            ("flavor", s.flavor), ("home", None if s.home is None else numbers(s.home)),
            ("mission", None if s.mission is None else str(s.mission)),
            ("heights", None if s.heights is None else str(s.heights)),
            ("spawn", None if s.spawn is None else numbers(s.spawn))):
        if text is not None:
            argv.append(f"--{flag}={text}")
    if s.speedup != default.speedup:
        argv.append(f"--speedup={number(s.speedup)}")
    if s.seed != default.seed:
        argv.append(f"--seed={int(s.seed)}")
    for flag, value, at_default in (
            ("loss", s.loss, default.loss), ("duplicate", s.duplicate, default.duplicate),
            ("reorder", s.reorder, default.reorder),
            ("latency-ms", s.latency_ms, default.latency_ms)):
        if value != at_default:
            argv.append(f"--{flag}={number(value)}")
    if s.wind != default.wind:
        argv.append(f"--wind={numbers(s.wind)}")
    if s.gust_m_s != default.gust_m_s:
        argv.append(f"--gust={number(s.gust_m_s)}")
    if s.log is not None:
        argv.append(f"--log={s.log}")
    if s.log_hz != default.log_hz:
        argv.append(f"--log-hz={number(s.log_hz)}")
    if s.physics_hz != default.physics_hz:
        argv.append(f"--physics-hz={number(s.physics_hz)}")
    if s.system_id != default.system_id:
        argv.append(f"--sysid={int(s.system_id)}")
    for flag, text in (
            ("estimator-delay",
             None if s.estimator_delay_s is None else number(s.estimator_delay_s)),
            ("gcs-loss", s.gcs_loss), ("offboard-loss", s.offboard_loss)):
        if text is not None:
            argv.append(f"--{flag}={text}")
    argv += [f"--param={name}={number(value)}" for name, value in s.params.items()]
    if s.signing_key_file is not None:
        argv.append(f"--signing-key-file={s.signing_key_file}")
    if s.battery_wh is not None:
        argv.append(f"--battery-wh={number(s.battery_wh)}")
    argv += [f"--link-outage={number(start)}:{number(length)}" + (":down" if down else "")
             for start, length, down in s.link_outages]
    return argv


def config_from_args(args: argparse.Namespace) -> SitlConfig:
    """The SitlConfig of parsed arguments (through SitlSettings, as a stub in process)."""
    return settings_from_args(args).to_config()


def ready_line(sitl: Sitl) -> str:
    c = sitl.config
    return (f"sitl_stub ready: {' '.join(sitl.bound_urls)} flavor={sitl.settings.flavor} "
            f"sysid={c.system_id} speedup={c.speedup:g}"
            + (" signing=on" if c.signing_key is not None else ""))


async def _serve(config: SitlConfig) -> None:
    import asyncio
    import signal

    from .server import Sitl

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with Sitl(config) as sitl:
        print(ready_line(sitl), flush=True)
        stopper = asyncio.create_task(stop.wait())
        runner = asyncio.create_task(sitl.wait())
        done, _ = await asyncio.wait({stopper, runner}, return_when=asyncio.FIRST_COMPLETED)
        stopper.cancel()
        if runner in done:
            runner.result()  # the main loop ended by itself: surface why
        runner.cancel()


def run(args: argparse.Namespace) -> int:
    """Run until SIGTERM / SIGINT. Raises SitlError on bad input or an unbindable port."""
    import asyncio

    config = config_from_args(args)
    try:
        asyncio.run(_serve(config))
    except KeyboardInterrupt:
        pass
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl_stub",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    from .world import SitlError

    try:
        return run(args)
    except SitlError as exc:
        print(f"sitl_stub: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        return 0
