"""`gcs-planner sitl`: the built-in SITL stub, same options as `python -m sitl_stub`."""

from __future__ import annotations

import argparse

from sitl_stub import cli as sitl_cli

from ..errors import GcsPlannerError, LinkError, MissionError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sitl_cli.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from sitl_stub.world import SitlError

    try:
        return sitl_cli.run(args)
    except SitlError as exc:
        error = {2: MissionError, 4: LinkError}.get(exc.exit_code, GcsPlannerError)
        raise error(str(exc)) from None
