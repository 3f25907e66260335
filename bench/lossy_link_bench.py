"""Lossy links (issue 11 item 3): mission uploads and offboard flights through the stub's
fault injection (`--loss`, `--duplicate`, `--reorder`, each way), on virtual time in process.

1. Uploads: `--runs` missions per flavor (random waypoints, 5..40 items, seeded) uploaded,
   read back and compared by the pymavlink backend exactly as `fly` does
   (MavlinkBackend.upload_mission), over one link to one stub, at 30 % loss + 10 %
   duplication + 10 % reordering both ways. Each run is counted: succeeded (and the stub's
   stored mission is the one meant: checked on the stub itself, not through the link),
   reported failed (LinkError / FlightError: `fly` stops there, nothing is flown), or wrong
   or partial accepted (reported success but the stub stores something else): must be 0.
2. Offboard flights at 10 % loss both ways (both flavors): the targets the virtual flight
   tests assert (goal within 1 m, max cross-track <= 1.0 m, time ratio <= 1.15).

    .venv/bin/python bench/lossy_link_bench.py [--runs 100] [--loss 0.3] [--flights env3,env4]
"""

from __future__ import annotations

import argparse
import asyncio
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gcs_planner.errors import FlightError, LinkError  # noqa: E402
from gcs_planner.flight.mavlink_backend import connect_mavlink  # noqa: E402
from gcs_planner.link.clock import VehicleClock, run_virtual  # noqa: E402
from gcs_planner.link.mission import MissionItem, mission_differences  # noqa: E402
from gcs_planner.link.transport import MemoryTransport  # noqa: E402
from gcs_planner.mission import Mission, load_mission  # noqa: E402
from sitl_stub import SitlSettings  # noqa: E402
from sitl_stub.server import Sitl, SitlConfig  # noqa: E402
from sitl_stub.transport import FaultSettings  # noqa: E402

MISSIONS = REPO / "missions"
UPLOAD_BUDGET_S = 600.0
"""Vehicle seconds one upload may take before it counts as hung."""


@dataclass
class UploadCounts:
    tried: int = 0
    succeeded: int = 0
    reported_failed: int = 0
    wrong_accepted: int = 0
    hung: int = 0
    vehicle_s: list[float] = field(default_factory=list)
    failures: dict[str, int] = field(default_factory=dict)


def random_mission(rng: random.Random, mission: Mission, max_items: int) -> list[MissionItem]:
    """Take-off, waypoints near home, land (5..max_items items): the items `fly` uploads,
    random values."""
    lat0, lon0 = mission.home.lat_deg, mission.home.lon_deg
    count = rng.randint(5, max_items)
    items = [MissionItem.at(0, mavlink.MAV_CMD_NAV_TAKEOFF, lat0, lon0, rng.uniform(3, 20))]
    for seq in range(1, count - 1):
        items.append(MissionItem.at(
            seq, mavlink.MAV_CMD_NAV_WAYPOINT, lat0 + rng.uniform(-0.004, 0.004),
            lon0 + rng.uniform(-0.004, 0.004), rng.uniform(3, 60),
            params=(0.0, rng.choice((0.5, 1.0, 2.0)))))
    items.append(MissionItem.at(count - 1, mavlink.MAV_CMD_NAV_LAND, lat0, lon0, 0.0))
    return items


def stored(sitl: Sitl) -> list[MissionItem]:
    """What the stub really stores, as MISSION_ITEM_INT values."""
    return [MissionItem(it.seq, it.frame, it.command, 0, it.autocontinue, it.param1, it.param2,
                        it.param3, it.param4, round(it.x * 1e7), round(it.y * 1e7), it.z)
            for it in sitl.autopilot.missions.items()]


async def uploads(flavor: str, runs: int, faults: FaultSettings, seed: int,
                  max_items: int = 40, **link: object) -> UploadCounts:
    """`runs` uploads to one stub over one link; `link`: mission link settings to override."""
    mission = load_mission(MISSIONS / "env3.yaml").with_overrides(link=link)
    sitl = Sitl(SitlConfig(urls=(), flavor=flavor, mission=MISSIONS / "env3.yaml",
                           faults=faults, seed=seed))
    transport = MemoryTransport(name="sitl")
    transport.to_peer = sitl.attach_memory_link(transport.feed)
    counts = UploadCounts()
    rng = random.Random(f"{seed}:{flavor}")
    async with sitl, connect_mavlink(transport, mission, VehicleClock(), lambda _l: None) as b:
        for _ in range(runs):
            items = random_mission(rng, mission, max_items)
            before = stored(sitl)
            counts.tried += 1
            start = asyncio.get_running_loop().time()
            try:
                async with asyncio.timeout(UPLOAD_BUDGET_S):
                    await b.upload_mission(items)
            except (LinkError, FlightError) as exc:
                counts.reported_failed += 1
                why = str(exc)[:90]
                counts.failures[why] = counts.failures.get(why, 0) + 1
                continue
            except TimeoutError:
                counts.hung += 1
                continue
            finally:
                counts.vehicle_s.append(asyncio.get_running_loop().time() - start)
            if mission_differences(items, stored(sitl), flavor) or stored(sitl) == before:
                counts.wrong_accepted += 1
            else:
                counts.succeeded += 1
    return counts


def offboard_flight(env: str, loss: float, seed: int) -> tuple[str, dict]:
    sys.path.insert(0, str(REPO / "tests"))
    from helpers.virtual_flight import fly_virtual, world_and_plan

    try:
        outcome, _, _ = fly_virtual(*world_and_plan(env, "offboard"), seed=seed,
                                    sitl=SitlSettings(loss=loss))
    except (LinkError, FlightError) as exc:
        return outcome_flavor(env), {"error": str(exc)}
    r = outcome.report
    return outcome.flavor, {"goal_error_m": r.goal_error_m, "max_xt_m": r.max_cross_track_m,
                            "ratio": r.time_ratio, "collisions": r.collisions}


def outcome_flavor(env: str) -> str:
    return load_mission(MISSIONS / f"{env}.yaml").link.flavor


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100, help="uploads per flavor")
    parser.add_argument("--loss", type=float, default=0.3)
    parser.add_argument("--duplicate", type=float, default=0.1)
    parser.add_argument("--reorder", type=float, default=0.1)
    parser.add_argument("--flight-loss", type=float, default=0.1)
    parser.add_argument("--flights", default="env3,env4", help="envs flown offboard ('' none)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    faults = FaultSettings(args.loss, args.duplicate, args.reorder)
    print(f"mission uploads + read-back, loss {args.loss:g} dup {args.duplicate:g} reorder "
          f"{args.reorder:g} both ways, {args.runs} per flavor")
    print(f"{'flavor':10} {'tried':>6} {'ok':>5} {'failed':>7} {'WRONG':>6} {'hung':>5} "
          f"{'mean s':>7} {'max s':>7} {'wall s':>7}  failures")
    bad = 0
    for flavor in ("px4", "ardupilot"):
        t0 = time.perf_counter()
        c = run_virtual(uploads(flavor, args.runs, faults, args.seed))
        wall = time.perf_counter() - t0
        bad += c.wrong_accepted + c.hung
        mean = sum(c.vehicle_s) / max(len(c.vehicle_s), 1)
        print(f"{flavor:10} {c.tried:6d} {c.succeeded:5d} {c.reported_failed:7d} "
              f"{c.wrong_accepted:6d} {c.hung:5d} {mean:7.1f} {max(c.vehicle_s):7.1f} "
              f"{wall:7.1f}  {c.failures or ''}")
    envs = [e for e in args.flights.split(",") if e]
    if envs:
        print(f"\noffboard flights at {args.flight_loss:g} loss both ways "
              "(targets: goal <= 1 m, max cross-track <= 1.0 m, ratio <= 1.15)")
        print(f"{'env':6} {'flavor':10} {'goal m':>7} {'max xt m':>9} {'ratio':>6} {'ok':>4}")
    for env in envs:
        flavor, r = offboard_flight(env, args.flight_loss, args.seed)
        if "error" in r:
            bad += 1
            print(f"{env:6} {flavor:10} FAILED: {r['error']}")
            continue
        ok = r["goal_error_m"] <= 1.0 and r["max_xt_m"] <= 1.0 and r["ratio"] <= 1.15 \
            and r["collisions"] == 0
        bad += not ok
        print(f"{env:6} {flavor:10} {r['goal_error_m']:7.2f} {r['max_xt_m']:9.2f} "
              f"{r['ratio']:6.3f} {'yes' if ok else 'NO':>4}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
