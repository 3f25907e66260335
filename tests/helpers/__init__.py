"""Helpers shared by the tests (and by bench/): imported as `helpers` with tests/ on sys.path,
as pytest puts it there for the tests. Test files import these, never each other.

Here: the repository's paths, a PNG writer, the CLI in a fresh interpreter (`run_cli`) and
the CLI's `main` in this process, reported the same way (`run_main`). Beside it:
`flight` (a stub process, an MQTT watcher, `fly` as a subprocess), `virtual_flight` (plans of
the shipped envs, computed once per session, and flights on virtual time), `link_peer` (a fake
autopilot for the link tests), `hostile` (an intruder's frames), `fuzz_mavlink` and
`fuzz_inputs` (fuzzers), `plan_maps` (small worlds), `mqtt_broker` (a real Mosquitto),
`autopilots` (the real PX4 / ArduPilot SITL), `mission_fields` (the mission's numeric fields).
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
MISSIONS = REPO / "missions"


def write_png(path: Path, image: np.ndarray) -> Path:
    """Write a grey (rows, cols) or BGR (rows, cols, 3) uint8 image; return its path."""
    if not cv2.imwrite(str(path), np.asarray(image, dtype=np.uint8)):
        raise OSError(f"could not write {path}")
    return path


def run_cli(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run `python -m gcs_planner ARGS` in a fresh interpreter, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "gcs_planner", *args],
        capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
    )


def run_main(*args: str) -> subprocess.CompletedProcess[str]:
    """`gcs_planner.cli.main(ARGS)` in this process, reported as `run_cli` reports a run: exit
    code (an argparse error's SystemExit gives its code), stdout, stderr. An exception that
    escapes main is raised, as the traceback a user would see. For the many cases of a command
    whose exit codes and one-line errors a fresh-interpreter test (`run_cli`) also covers: it
    saves the interpreter's start (numpy, numba, cv2, ...: most of a second) per case."""
    from gcs_planner.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                code = 1
    return subprocess.CompletedProcess(["gcs-planner", *args], code, out.getvalue(),
                                       err.getvalue())
