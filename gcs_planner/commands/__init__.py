"""One module per CLI subcommand: `add_arguments(parser)` and `run(args) -> int`."""

import argparse
from pathlib import Path


def add_mission_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", "-m", required=True, type=Path, help="mission YAML file")
