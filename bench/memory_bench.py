#!/usr/bin/env python3
"""Peak memory of the commands on a big map: `map`, `plan` and `plan --plot` at 8000 x 8000 px.

Generates a seeded 8000 x 8000 city (blocks of random height between streets), runs each
command in a child process as a user would (`python -m gcs_planner ...`) and prints a
Markdown table of the child's peak RSS (ru_maxrss from wait4, the child alone) and its wall
time. Target (issue 12): peak RSS under 1.5 GB for each.

    python bench/memory_bench.py [--size PX] [--commands map,plan,plot]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
TARGET_GB = 1.5


def write_city(folder: Path, size: int) -> Path:
    """A size x size px city at 1 m/px: 40 m blocks of 0-60 m matter between 12 m streets;
    start and goal at two street corners. Returns the mission file."""
    rng = np.random.default_rng(12)
    image = np.full((size, size), 255, np.uint8)
    pitch, street = 52, 12
    for row in range(street, size - pitch, pitch):
        for col in range(street, size - pitch, pitch):
            image[row:row + pitch - street, col:col + pitch - street] = rng.integers(0, 256)
    cv2.imwrite(str(folder / "city.png"), image)
    far = size - 1 - street // 2
    mission = folder / "city.yaml"
    mission.write_text(f"name: city{size}\nmap: {{image: city.png}}\n"
                       f"start: [{street // 2}, {street // 2}, 5]\n"
                       f"goal: [{far}, {far}, 5]\n")
    return mission


def run_child(args: list[str]) -> tuple[float, float, int, str]:
    """(peak RSS in GB, wall seconds, exit code, last stderr line) of one CLI run."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "gcs_planner", *args], cwd=REPO, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stderr = child.stderr.read() if child.stderr else ""
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    seconds = time.perf_counter() - start
    last = stderr.strip().splitlines()[-1] if stderr.strip() else ""
    return usage.ru_maxrss / 1024**2, seconds, child.returncode, last  # ru_maxrss is KiB


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=8000, help="map side in px (default 8000)")
    parser.add_argument("--commands", default="map,plan,plot",
                        help="comma-separated subset of map, plan, plot")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        mission = write_city(folder, args.size)
        runs = {
            "map": ["map", "--mission", str(mission), "--out", str(folder / "map.png")],
            "plan": ["plan", "--mission", str(mission), "--out", str(folder / "plan.json")],
            "plot": ["plan", "--mission", str(mission), "--plot", str(folder / "plan.png")],
        }
        print(f"{args.size} x {args.size} px, target peak RSS < {TARGET_GB} GB\n")
        print("| command | peak RSS (GB) | time (s) | exit | under target |")
        print("|---|---|---|---|---|")
        failed = False
        for name in args.commands.split(","):
            rss, seconds, code, last = run_child(runs[name])
            label = " ".join(runs[name][:1] + (["--plot"] if name == "plot" else []))
            ok = rss < TARGET_GB and code == 0
            failed |= not ok
            print(f"| `{label}` | {rss:.2f} | {seconds:.1f} | {code} | {'yes' if ok else 'NO'} |",
                  flush=True)
            if code:
                print(f"  ({last})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
