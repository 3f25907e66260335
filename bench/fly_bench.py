#!/usr/bin/env python3
"""Flight agent speed: CPU while streaming, position -> setpoint latency, `fly` wall time.

Targets from issue 5 (Targets), all measured in one run:

1. The agent flying env3 in offboard mode against the built-in SITL stub at --speedup 1
   (GLOBAL_POSITION_INT at 50 Hz, a setpoint on each), run in this process; over a window
   of the path-following phase, CPU of one core used by this process (time.process_time:
   the agent and the probes below) and by the stub (a child process, /proc/PID/stat).
   Target: agent < 10 %.
2. Latency inside the agent from the arrival of the datagram carrying GLOBAL_POSITION_INT
   (the UDP transport's datagram callback) to the return of the transport's send of the
   SET_POSITION_TARGET_LOCAL_NED it causes (sent synchronously while that message is
   dispatched). Target: median < 2 ms.
3. `gcs-planner fly --mission missions/env3.yaml --speedup 20` as a user runs it
   (subprocess, process start to exit), offboard and mission mode, after a warm-up run;
   plus the first run with an empty numba cache. Target: offboard < 60 s.
4. The same offboard flight with `--backend mavsdk`, as a ratio to ours, when
   gcs_planner/mavsdk_backend.py exists and the flight succeeds; else n/a.

    .venv/bin/python bench/fly_bench.py [--quick] [--window-s 20]

--quick: a 5 s window, no cold-cache run, no separate warm-up (the in-process flight loads
the numba caches first), no mission mode.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gcs_planner.flight import FlightSequencer, FlyOptions  # noqa: E402
from gcs_planner.link.connection import MavlinkConnection  # noqa: E402
from gcs_planner.link.framing import FrameParser  # noqa: E402
from gcs_planner.link.transport import UdpTransport  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.plan.world import load_world  # noqa: E402

MISSION = REPO / "missions" / "env3.yaml"
FOLLOWING = "following the path in"
"""The agent's progress line when the path-following phase starts."""
SETTLE_S = 0.5
"""Skip this much of the following phase before the window (mode switch, first updates)."""
FLY_TIMEOUT_S = 240.0
SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


def sent_message_id(frame: bytes) -> int:
    """Message id of one packed frame as the codec hands it to the transport."""
    if frame[:1] == bytes((mavlink.PROTOCOL_MARKER_V2,)) and len(frame) >= 10:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5] if len(frame) >= 6 else -1


@dataclass
class Probe:
    """Class-level wraps of the agent's link (only the agent's link lives in this process):
    stamps each datagram on arrival, marks the dispatch of a GLOBAL_POSITION_INT, and takes
    the first setpoint sent during that dispatch as the one it caused."""

    counting: bool = False
    latencies_ns: list[int] = field(default_factory=list)
    positions: int = 0
    setpoints: int = 0
    _arrivals: deque[tuple[bytes, int]] = field(default_factory=deque)
    _chunk_arrival_ns: int | None = None
    _cause_ns: int | None = None

    @contextlib.contextmanager
    def installed(self):
        probe = self
        on_datagram, send = UdpTransport._on_datagram, UdpTransport.send
        feed, dispatch = FrameParser.feed, MavlinkConnection._dispatch

        def on_datagram_stamped(transport, data, addr):
            probe._arrivals.append((data, time.perf_counter_ns()))
            on_datagram(transport, data, addr)

        def feed_stamped(parser, data, datagram=False):
            # The inbox is FIFO: the chunk fed is the oldest stamped datagram still waiting.
            probe._chunk_arrival_ns = None
            while probe._arrivals:
                chunk, t = probe._arrivals.popleft()
                if chunk is data or chunk == data:
                    probe._chunk_arrival_ns = t
                    break
            return feed(parser, data, datagram)

        def dispatch_marked(conn, msg):
            if msg.get_type() != "GLOBAL_POSITION_INT" or probe._chunk_arrival_ns is None:
                dispatch(conn, msg)
                return
            probe.positions += probe.counting
            probe._cause_ns = probe._chunk_arrival_ns
            try:
                dispatch(conn, msg)
            finally:
                probe._cause_ns = None

        def send_timed(transport, data):
            send(transport, data)
            if sent_message_id(data) != SETPOINT_ID:
                return
            probe.setpoints += probe.counting
            if probe._cause_ns is not None:
                if probe.counting:
                    probe.latencies_ns.append(time.perf_counter_ns() - probe._cause_ns)
                probe._cause_ns = None

        UdpTransport._on_datagram, UdpTransport.send = on_datagram_stamped, send_timed
        FrameParser.feed, MavlinkConnection._dispatch = feed_stamped, dispatch_marked
        try:
            yield self
        finally:
            UdpTransport._on_datagram, UdpTransport.send = on_datagram, send
            FrameParser.feed, MavlinkConnection._dispatch = feed, dispatch


def children_cpu_s() -> float:
    """User + system CPU seconds of this process's live children (the SITL stub)."""
    me, total = str(os.getpid()), 0.0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == me:  # ppid
            total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


@dataclass
class Streaming:
    window_s: float
    agent_cpu: float
    stub_cpu: float
    positions_hz: float
    setpoints_hz: float
    latencies_ms: np.ndarray
    positions: int


async def measure_streaming(window_s: float) -> Streaming:
    """Fly env3 offboard at speedup 1 in this process, measure a window of the following
    phase, then cancel the flight (its context managers stop the link and the stub)."""
    world = load_world(load_mission(MISSION))
    lines: list[str] = []
    following = asyncio.Event()

    def say(line: str) -> None:
        lines.append(line)
        if line.startswith(FOLLOWING):
            following.set()

    probe = Probe()
    with probe.installed():
        flight = asyncio.create_task(FlightSequencer(world, FlyOptions(speedup=1.0), say).run())
        started = asyncio.create_task(following.wait())
        await asyncio.wait({flight, started}, timeout=FLY_TIMEOUT_S,
                           return_when=asyncio.FIRST_COMPLETED)
        started.cancel()
        if not following.is_set():
            flight.cancel()
            with contextlib.suppress(BaseException):
                await flight
            raise RuntimeError("the agent never reached the path-following phase: "
                               + (lines[-1] if lines else "no output"))
        await asyncio.sleep(SETTLE_S)  # a measurement window, not synchronisation
        cpu0, stub0, wall0 = time.process_time(), children_cpu_s(), time.perf_counter()
        probe.counting = True
        await asyncio.sleep(window_s)
        probe.counting = False
        cpu1, stub1, wall1 = time.process_time(), children_cpu_s(), time.perf_counter()
        finished_early = flight.done()
        flight.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await flight
    if finished_early:
        raise RuntimeError("the flight ended inside the window: " + lines[-1])
    wall = wall1 - wall0
    return Streaming(wall, 100 * (cpu1 - cpu0) / wall, 100 * (stub1 - stub0) / wall,
                     probe.positions / wall, probe.setpoints / wall,
                     np.asarray(probe.latencies_ns, dtype=np.float64) / 1e6, probe.positions)


@dataclass
class Run:
    wall_s: float
    ok: bool
    summary: str


def fly_cli(*extra: str, env: dict | None = None) -> Run:
    """`gcs-planner fly` on env3 at speedup 20 in a fresh process, start to exit."""
    script = Path(sys.executable).with_name("gcs-planner")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "gcs_planner"]
    cmd += ["fly", "--mission", str(MISSION.relative_to(REPO)), "--speedup", "20", *extra]
    env = {**(env or os.environ), "COLUMNS": "300"}  # one summary line, unwrapped
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env,
                             timeout=FLY_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return Run(time.perf_counter() - t0, False, f"timed out after {FLY_TIMEOUT_S:g} s")
    wall = time.perf_counter() - t0
    text = (out.stdout + out.stderr).strip().splitlines()
    summary = next((line for line in reversed(text) if " flight on " in line),
                   text[-1] if text else "no output")
    return Run(wall, out.returncode == 0, summary.strip())


def pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run_cell(run: Run | None) -> str:
    if run is None:
        return "not run"
    return f"{run.wall_s:.1f} s" if run.ok else f"{run.wall_s:.1f} s, FAILED: {run.summary}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="5 s window, no cold-cache run, no warm-up, no mission mode")
    parser.add_argument("--window-s", type=float, default=None,
                        help="length of the streaming window (default 20, 5 with --quick)")
    args = parser.parse_args()
    window_s = args.window_s or (5.0 if args.quick else 20.0)
    t_start = time.perf_counter()

    def step(what: str) -> None:
        print(f"[{time.perf_counter() - t_start:5.0f} s] {what} ...", file=sys.stderr, flush=True)

    cold = None
    if not args.quick:
        step("fly offboard, empty numba cache")
        with tempfile.TemporaryDirectory() as cache:
            cold = fly_cli(env={**os.environ, "NUMBA_CACHE_DIR": cache})
        step("fly offboard, warm-up")
        fly_cli()
    step(f"in-process offboard flight at speedup 1, {window_s:g} s window")
    stream = asyncio.run(measure_streaming(window_s))
    step("fly offboard")
    offboard = fly_cli()
    mission = None
    if not args.quick:
        step("fly mission mode")
        mission = fly_cli("--mode", "mission")
    peer, mavsdk = "n/a (gcs_planner/mavsdk_backend.py does not exist)", None
    if (REPO / "gcs_planner" / "mavsdk_backend.py").exists():
        step("fly offboard --backend mavsdk")
        mavsdk = fly_cli("--backend", "mavsdk")
        if mavsdk.ok and offboard.ok:
            peer = f"{mavsdk.wall_s:.1f} s, {mavsdk.wall_s / offboard.wall_s:.2f} x ours"
        else:
            peer = f"n/a ({run_cell(mavsdk)})"

    lat = stream.latencies_ms
    caused = f"{len(lat)} of {stream.positions} positions caused a setpoint"
    rows = [
        (f"agent CPU, offboard streaming at speedup 1 ({stream.window_s:.0f} s window)",
         f"{stream.agent_cpu:.1f} % of a core", "< 10 %"),
        ("  position rate in / setpoint rate out",
         f"{stream.positions_hz:.1f} Hz / {stream.setpoints_hz:.1f} Hz", "50 Hz"),
        ("  SITL stub CPU, same window (child process, excluded above)",
         f"{stream.stub_cpu:.1f} % of a core", ""),
        (f"position -> setpoint latency, median ({caused})", f"{pct(lat, 50):.3f} ms", "< 2 ms"),
        ("  p95 / max", f"{pct(lat, 95):.3f} ms / {lat.max() if len(lat) else float('nan'):.3f} ms",
         ""),
        ("`fly` env3 --speedup 20 offboard, warm cache (start to exit)", run_cell(offboard),
         "< 60 s"),
        ("  same, first run with an empty numba cache", run_cell(cold), ""),
        ("`fly` env3 --speedup 20 --mode mission, warm cache", run_cell(mission), ""),
        ("`fly` env3 --speedup 20 offboard --backend mavsdk", peer, ""),
    ]
    width = max(len(r[0]) for r in rows)
    rwidth = max(len(r[1]) for r in rows)
    print(f"\n| {'fly_bench' + (' --quick' if args.quick else ''):{width}} | "
          f"{'result':{rwidth}} | target |")
    print(f"|{'-' * (width + 2)}|{'-' * (rwidth + 2)}|--------|")
    for what, result, target in rows:
        print(f"| {what:{width}} | {result:{rwidth}} | {target:6} |")
    load = os.getloadavg()
    print(f"\n{os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
          f"bench took {time.perf_counter() - t_start:.0f} s")
    if offboard.ok:
        print(f"offboard: {offboard.summary}")
    for label, run in (("mission", mission), ("mavsdk", mavsdk)):
        if run is not None and run.ok:
            print(f"{label + ':':9} {run.summary}")
    return 0 if len(lat) and offboard.ok else 1


if __name__ == "__main__":
    sys.exit(main())
