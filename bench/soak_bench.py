"""Soak (issue 11 item 8): many flights in a row at --speedup 20, both flavors, both modes:
every one must succeed, with no growth in memory (RSS, target < 10 %) or file descriptors
(/proc/PID/fd) of the agent or the stub.

The agent is this process flying through the public API (`gcs_planner.flight.fly` with
`FlyOptions(connect=URL)`: what `gcs-planner fly --connect` runs, kept in one process so that
a leak adds up); the vehicle is `python -m sitl_stub` on TCP (as ArduPilot SITL listens).

1. one stub per flavor (px4: env3, ardupilot: env2), `--count` flights alternating between
   them, there and back (a flight from the goal to the start follows every flight to the
   goal, so the vehicle is always at the next start), offboard and mission alternating in
   pairs (all four combinations); the stub's battery is sized for the soak (`--battery-wh`).
2. `--count` flights each against a fresh stub, flavors and modes alternating.

RSS and fds are read after every flight; growth counts from flight 8 (see WARM_FLIGHTS) to
the last.

    .venv/bin/python bench/soak_bench.py [--count 50] [--speedup 20] [--phases one,fresh]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gcs_planner.errors import GcsPlannerError  # noqa: E402
from gcs_planner.flight import FlyOptions, fly  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.plan.world import load_world  # noqa: E402

MISSIONS = REPO / "missions"
ENV = {"px4": "env3", "ardupilot": "env2"}
"""Routes with both ends on the ground (env4's goal is on a tower: a flight back from it takes
off from the roof)."""
MODES = ("offboard", "offboard", "mission", "mission")


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


class Stub:
    """`python -m sitl_stub` on a free TCP port; `url` is the agent's."""

    def __init__(self, flavor: str, speedup: float) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", "--mavlink", "tcpin://127.0.0.1:0",
             "--mission", str(MISSIONS / f"{ENV[flavor]}.yaml"), "--flavor", flavor,
             "--speedup", f"{speedup:g}", "--battery-wh", "5000"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=REPO)
        ready = self.proc.stdout.readline()
        if "ready" not in ready:
            self.close()
            raise RuntimeError(f"the stub did not start: {ready!r}")
        listen = next(word for word in ready.split() if word.startswith("tcpin://"))
        self.url = listen.replace("tcpin://", "tcpout://")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


def reversed_mission(env: str, directory: Path) -> Path:
    """The env's mission from its goal back to its start."""
    data = yaml.safe_load((MISSIONS / f"{env}.yaml").read_text())
    data["start"], data["goal"] = data["goal"], data["start"]
    data["map"]["image"] = str((MISSIONS / data["map"]["image"]).resolve())
    path = directory / f"{env}_back.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


WARM_FLIGHTS = 8
"""Growth is judged from the end of flight 8 (every flavor, mode and direction flown once:
imports, compiled kernels and caches are in) to the last."""


@dataclass
class Phase:
    name: str
    flights: int = 0
    ok: int = 0
    wall_s: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    outages: int = 0
    """Link outages the agent rode out (a loaded machine can delay heartbeats past the
    timeout's 0.1 s floor at speedup 20)."""
    agent: list[tuple[int, int]] = field(default_factory=list)
    """(RSS kB, fds) of this process after each flight."""
    stub: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    """The same of each long-lived stub, by flavor."""


def fly_once(mission_path: Path, mode: str, url: str,
             speedup: float) -> tuple[str | None, int]:
    """One flight: None if it reached its goal without collision, else why not; the link
    outages ridden out."""
    mission = load_mission(mission_path).with_overrides(link={"mode": mode})
    lines: list[str] = []
    try:
        outcome = asyncio.run(fly(load_world(mission), FlyOptions(connect=url, speedup=speedup),
                                  lines.append))
    except GcsPlannerError as exc:
        return f"{mission_path.stem} {mode}: {exc}", 0
    r = outcome.report
    if not r.reached_goal or r.collisions:
        return (f"{mission_path.stem} {mode}: goal {r.reached_goal}, collisions "
                f"{r.collisions}"), len(r.link_outages)
    return None, len(r.link_outages)


def record(phase: Phase, result: tuple[str | None, int], started: float,
           stubs: dict[str, Stub]) -> None:
    why, outages = result
    phase.flights += 1
    phase.outages += outages
    phase.wall_s.append(time.perf_counter() - started)
    if why is None:
        phase.ok += 1
    else:
        phase.failures.append(why)
        print(f"  FAILED: {why}", flush=True)
    phase.agent.append((rss_kb(os.getpid()), fds(os.getpid())))
    for flavor, stub in stubs.items():
        phase.stub.setdefault(flavor, []).append((rss_kb(stub.proc.pid), fds(stub.proc.pid)))


def one_stub(count: int, speedup: float, directory: Path) -> Phase:
    """Both stubs up at once, flights alternating between them. After a failed flight the
    vehicle is not at the next start: its stub is restarted (said; its figures then cover
    the new process only) and the route starts again from the mission's start."""
    phase = Phase("one stub per flavor")
    stubs: dict[str, Stub] = {}
    try:
        for flavor in ("px4", "ardupilot"):
            stubs[flavor] = Stub(flavor, speedup)
        routes = {f: (MISSIONS / f"{ENV[f]}.yaml", reversed_mission(ENV[f], directory))
                  for f in stubs}
        legs = {f: 0 for f in stubs}
        for i in range(count):
            flavor, j = ("px4", "ardupilot")[i % 2], i // 2
            started = time.perf_counter()
            result = fly_once(routes[flavor][legs[flavor] % 2], MODES[j % 4], stubs[flavor].url,
                              speedup)
            record(phase, result, started, stubs)
            legs[flavor] += 1
            if result[0] is not None:
                print(f"  restarting the {flavor} stub", flush=True)
                stubs[flavor].close()
                stubs[flavor] = Stub(flavor, speedup)
                phase.stub[f"{flavor} (restarted at flight {i + 1})"] = phase.stub.pop(flavor)
                legs[flavor] = 0
    finally:
        for stub in stubs.values():
            stub.close()
    return phase


def fresh_stubs(count: int, speedup: float) -> Phase:
    phase = Phase("a fresh stub each")
    for i in range(count):
        flavor = ("px4", "ardupilot")[i % 2]
        started = time.perf_counter()
        stub = Stub(flavor, speedup)
        try:
            result = fly_once(MISSIONS / f"{ENV[flavor]}.yaml", MODES[(i // 2) % 4], stub.url,
                              speedup)
        finally:
            stub.close()
        record(phase, result, started, {})
    return phase


def growth(samples: list[tuple[int, int]]) -> tuple[str, bool]:
    """The figures after flights 1, WARM_FLIGHTS and the last; whether growth from the warm
    point stays under 10 % of RSS and 0 fds."""
    if not samples:
        return "-", True
    warm = samples[min(WARM_FLIGHTS, len(samples)) - 1]
    last = samples[-1]
    rss = " -> ".join(f"{kb / 1024:.1f}" for kb, _ in (samples[0], warm, last))
    fd = " -> ".join(str(n) for _, n in (samples[0], warm, last))
    grown = 100.0 * (last[0] - warm[0]) / warm[0]
    ok = grown < 10.0 and last[1] <= warm[1]
    return f"RSS MB {rss} ({grown:+.1f} % from flight {WARM_FLIGHTS}), fds {fd}", ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=50, help="flights per phase")
    parser.add_argument("--speedup", type=float, default=20.0)
    parser.add_argument("--phases", default="one,fresh")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the stubs are closed on the way
    phases = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.phases.split(","):
            t0 = time.perf_counter()
            phase = (one_stub(args.count, args.speedup, Path(tmp)) if name == "one"
                     else fresh_stubs(args.count, args.speedup))
            phases.append(phase)
            print(f"{phase.name}: {phase.ok}/{phase.flights} flights succeeded in "
                  f"{time.perf_counter() - t0:.0f} s wall "
                  f"({sum(phase.wall_s) / max(len(phase.wall_s), 1):.1f} s a flight)", flush=True)
    bad = 0
    print(f"\n{'phase':22} {'ok':>7} {'outages':>7}  after flight 1 -> {WARM_FLIGHTS} -> last")
    for phase in phases:
        text, ok = growth(phase.agent)
        print(f"{phase.name:22} {phase.ok:3d}/{phase.flights:<3d} {phase.outages:7d}  agent: "
              f"{text}")
        bad += phase.flights - phase.ok + (not ok)
        for flavor, samples in phase.stub.items():
            text, ok = growth(samples)
            print(f"{'':42}stub {flavor}: {text}")
            bad += not ok
        for why in phase.failures:
            print(f"  failed: {why}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
