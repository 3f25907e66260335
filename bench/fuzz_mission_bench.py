"""Fuzz the mission loader, `gcs-planner check`, the MQTT command parser and the bridge's command
path with the strategies of tests/fuzz_inputs.py, for longer than the suite does and with a
random seed (or --seed). Prints cases / accepted / refused / crashes / hangs per target.

    .venv/bin/python bench/fuzz_mission_bench.py [--cases 5000] [--seed N] [--hang-s 5]

A crash is any exception the oracle does not allow (a traceback a user would see, or a broken
oracle); a hang is a case still running after --hang-s (interrupted by SIGALRM). Exit 1 if any.
"""

from __future__ import annotations

import argparse
import logging
import random
import resource
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from helpers import write_png  # noqa: E402
from helpers.fuzz_inputs import (  # noqa: E402
    check_cli,
    check_command,
    check_loader,
    command_payloads,
    mission_texts,
)
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402

from gcs_planner.mission.model import MqttSettings  # noqa: E402
from gcs_planner.mqtt import MqttBridge  # noqa: E402

logging.getLogger("gcs_planner.mqtt").setLevel(logging.ERROR)  # one warning per rejected case


class Hang(Exception):
    pass


def _alarm(_signum: int, _frame: object) -> None:
    raise Hang


def fuzz(name: str, strategy, oracle: Callable[[object], object], cases: int, run_seed: int,
         hang_s: float) -> dict:
    tally = {"target": name, "cases": 0, "accepted": 0, "refused": 0, "crashes": 0, "hangs": 0,
             "slowest_ms": 0.0, "first_crash": ""}

    @seed(run_seed)
    @settings(max_examples=cases, database=None, deadline=None, phases=["generate"],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def run(case: object) -> None:
        tally["cases"] += 1
        started = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, hang_s)
        try:
            result = oracle(case)
            tally["accepted" if result not in (None, 2) else "refused"] += 1
        except Hang:
            tally["hangs"] += 1
        except Exception:  # noqa: BLE001 - counting them is the point
            tally["crashes"] += 1
            if not tally["first_crash"]:
                tally["first_crash"] = f"{case!r:.300}\n{traceback.format_exc(limit=-3)}"
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        tally["slowest_ms"] = max(tally["slowest_ms"], 1000 * (time.perf_counter() - started))

    run()
    return tally


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=5000, help="cases per parser target")
    parser.add_argument("--check-cases", type=int, default=500,
                        help="cases for `gcs-planner check` (it reads the map: slower)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--hang-s", type=float, default=5.0)
    parser.add_argument("--memory-gb", type=float, default=6.0,
                        help="address-space cap: a runaway allocation is a crash, not the "
                             "machine's out-of-memory killer")
    args = parser.parse_args()
    cap = int(args.memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    run_seed = random.randrange(2**32) if args.seed is None else args.seed
    signal.signal(signal.SIGALRM, _alarm)
    folder = Path(tempfile.mkdtemp(prefix="fuzz_mission_"))
    image = write_png(folder / "map.png", np.pad(np.full((20, 28), 255, np.uint8), 2))
    bridge = MqttBridge(MqttSettings(vehicle="fuzz"))

    def load(text: str) -> object:
        path = folder / "loader.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        return check_loader(path)

    def check(text: str) -> int:
        path = folder / "check.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        return check_cli(path)

    def through_bridge(payload: bytes) -> object:
        expected = check_command(payload) if payload else None
        before = bridge.commands.qsize()
        bridge._accept_command(payload, retained=False)
        if expected is None:
            assert bridge.commands.qsize() == before
            assert not payload or bridge.status["error"]
        else:
            assert bridge.commands.get_nowait() == expected
        bridge.publish_status("fly", 0.5, "")
        return expected

    targets = [
        ("mission loader", mission_texts(image), load, args.cases),
        ("gcs-planner check", mission_texts(image), check, args.check_cases),
        ("MQTT command parser", command_payloads(), check_command, args.cases),
        ("bridge command path", command_payloads(), through_bridge, args.cases),
    ]
    print(f"seed {run_seed}, hang after {args.hang_s:g} s")
    print(f"{'target':<22}{'cases':>8}{'accepted':>10}{'refused':>9}{'crashes':>9}"
          f"{'hangs':>7}{'slowest ms':>12}{'wall s':>8}")
    failed = []
    for name, strategy, oracle, cases in targets:
        started = time.perf_counter()
        t = fuzz(name, strategy, oracle, cases, run_seed, args.hang_s)
        print(f"{name:<22}{t['cases']:>8}{t['accepted']:>10}{t['refused']:>9}{t['crashes']:>9}"
              f"{t['hangs']:>7}{t['slowest_ms']:>12.1f}{time.perf_counter() - started:>8.1f}",
              flush=True)
        if t["crashes"] or t["hangs"]:
            failed.append(t)
    for t in failed:
        print(f"\n{t['target']}: first crash:\n{t['first_crash']}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
