"""`gcs-planner sitl` (not built yet)."""

from __future__ import annotations

import argparse

from ..errors import GcsPlannerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise GcsPlannerError("'sitl' is not built yet")
