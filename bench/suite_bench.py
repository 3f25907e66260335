#!/usr/bin/env python3
"""The test suite's wall time per tier, each from a fresh interpreter on this machine.

    python bench/suite_bench.py [--tier fast|e2e|autopilots ...]

Tiers (pytest markers, see pyproject.toml): fast = `make test`, the README's test command
(target: under 3 min on 2 cores); e2e = `make test-e2e`, flights over real sockets and
processes, MAVSDK, MQTT against a real Mosquitto; autopilots = `make test-autopilots`, flights
on the real PX4 and ArduPilot SITL (skipped where ../shared/autopilots is absent). Prints a
Markdown table: tier, tests passed / failed / skipped, wall time.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIERS = {
    "fast": "not e2e and not autopilots",
    "e2e": "e2e",
    "autopilots": "autopilots",
}
WORKERS = {"fast": ["-n", "2", "--dist", "worksteal"]}
"""Per tier, the pytest-xdist options its make target runs it with."""


def run_tier(marker: str, extra: list[str]) -> tuple[float, dict[str, int]]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "-m", marker, *extra], cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""
    counts = {word: int(n) for n, word in re.findall(r"(\d+) (passed|failed|skipped|error)", tail)}
    return wall, counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tier", action="append", choices=tuple(TIERS),
                        help="tiers to run (default: all)")
    tiers = parser.parse_args().tier or list(TIERS)
    print("| tier | marker | passed | failed | skipped | wall |")
    print("|---|---|---|---|---|---|")
    for tier in tiers:
        wall, counts = run_tier(TIERS[tier], WORKERS.get(tier, []))
        print(f"| {tier} | `{TIERS[tier]}` | {counts.get('passed', 0)} | "
              f"{counts.get('failed', 0) + counts.get('error', 0)} | {counts.get('skipped', 0)} | "
              f"{wall:.0f} s |", flush=True)


if __name__ == "__main__":
    main()
