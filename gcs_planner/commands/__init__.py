"""One module per CLI subcommand: `add_arguments(parser)` and `run(args) -> int`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def add_mission_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", "-m", required=True, type=Path, help="mission YAML file")


def seed_number(text: str) -> int:
    """--seed: a non-negative integer (numpy's generators take no negative seed)."""
    try:
        seed = int(text)
    except ValueError:
        seed = -1
    if seed < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return seed


def add_wind_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wind", type=wind_speed_and_bearing, metavar="SPEED,FROM_DEG",
                        help="plan in this steady wind, m/s from a compass bearing (0 north, 90 "
                             "east); the built-in SITL flies it too (default: the mission's "
                             "wind, else calm)")


def wind_speed_and_bearing(text: str) -> tuple[float, float]:
    """--wind SPEED,FROM_DEG: a speed >= 0 m/s and a bearing within 0..360 degrees."""
    try:
        speed, bearing = (float(part) for part in text.split(","))
    except ValueError:
        speed = bearing = math.nan
    if not (math.isfinite(speed) and speed >= 0 and 0 <= bearing <= 360):
        raise argparse.ArgumentTypeError(
            f"expected SPEED,FROM_DEG (m/s >= 0, a bearing within 0..360), got {text!r}")
    return speed, bearing


def with_wind(mission, wind: tuple[float, float] | None):
    """The mission with --wind's speed and bearing (its wind's height profile kept)."""
    if wind is None:
        return mission
    return mission.with_overrides(wind={"speed_m_s": wind[0], "from_deg": wind[1]})


def add_force_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true",
                        help="overwrite an output even where it is one of the inputs")


def check_outputs(inputs: dict[str, Path], outputs: dict[str, Path | None], *,
                  force: bool, directories: tuple[str, ...] = (),
                  figures: tuple[str, ...] = ()) -> None:
    """Before any work: refuse an output that would overwrite an input (the mission file, its
    map image) or another output of the same run, unless `force`; an output directory
    (`directories`) that is an existing file; a figure without a known suffix. One line each
    (MissionError: exit 2)."""
    from ..errors import MissionError

    def same(a: Path, b: Path) -> bool:
        return a.resolve() == b.resolve()

    given = {option: path for option, path in outputs.items() if path is not None}
    for option, path in given.items():
        if option in figures and path.suffix.lower() not in FIGURE_SUFFIXES:
            raise MissionError(f"{option} {path}: a figure needs a suffix among "
                               f"{', '.join(FIGURE_SUFFIXES)}")
        if option in directories and path.exists() and not path.is_dir():
            raise MissionError(f"{option} {path}: exists and is not a directory")
        if force:
            continue
        for what, source in inputs.items():
            if same(path, source):
                raise MissionError(f"{option} {path} would overwrite {what}; choose another "
                                   "path (or --force)")
        for other, other_path in given.items():
            if other != option and same(path, other_path):
                raise MissionError(f"{option} and {other} are the same file {path}: one would "
                                   "overwrite the other")


def check_secret_files(mission) -> None:
    """Refuse a bad signing key file or MQTT login file (password, CA, certificate, key) up
    front, before any planning: `check` and `fly` say the same."""
    if mission.link.signing_key_file is not None:
        from ..link.connection import read_signing_key

        read_signing_key(mission.link.signing_key_file)
    if mission.mqtt is not None:
        from ..mqtt.login import settings_login

        settings_login(mission.mqtt)
