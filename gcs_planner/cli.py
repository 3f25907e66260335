"""Plan and fly UAV paths through a city from a top-view picture of it, over MAVLink.

The command line is the only place that turns errors into exit codes.

Each subcommand lives in `gcs_planner/commands/<name>.py` with `add_arguments(parser)` and
`run(args) -> int`; those modules import their heavy dependencies inside `run`, so
`--help` stays fast.

Exit codes (each error class in gcs_planner/errors.py carries its own; docs/faults.md#exit-codes):
0 success; 1 other error; 2 bad mission (MissionError); 3 goal proven unreachable
(UnreachableGoalError); 4 link error (LinkError); 5 flight not completed (FlightError);
6 a path exists but none was found within the planning budget (PlanningBudgetError);
130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .errors import GcsPlannerError

COMMANDS = {
    "check": "validate a mission file and its map",
    "map": "draw the mission's height map (top and 3D view)",
    "plan": "plan, optimise, smooth and verify a path",
    "sitl": "run the built-in kinematic SITL stub",
    "fly": "plan and fly a mission over MAVLink",
    "web": "serve a live view of the vehicles publishing to an MQTT broker",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs-planner", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        module = importlib.import_module(f".commands.{name}", __package__)
        command = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except GcsPlannerError as exc:
        print(f"gcs-planner {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"gcs-planner {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
