"""`gcs-planner fly` (not built yet)."""

from __future__ import annotations

import argparse

from ..errors import GcsPlannerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("rest", nargs=argparse.REMAINDER)


def run(args: argparse.Namespace) -> int:
    raise GcsPlannerError("'fly' is not built yet")
