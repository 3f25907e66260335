"""Longer fuzzing of the agent's and the stub's MAVLink parsers and handlers (issue 11, item 7).

The fast suite runs tests/test_fuzz_mavlink.py (one seed, 4000 cases); this runs more seeds and
cases and prints, per seed: cases run, crashes (an exception, or an error the link logged),
hangs (a case taking longer than --hang-s of wall time), the slowest case, and whether the
legitimate exchange (a command, a mission upload and readback) still worked afterwards.

    python bench/fuzz_bench.py                 # 5 seeds x 20000 cases
    python bench/fuzz_bench.py --seeds 2 --cases 5000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from helpers.fuzz_mavlink import SEED, fuzz_both  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--cases", type=int, default=20000)
    parser.add_argument("--hang-s", type=float, default=1.0)
    args = parser.parse_args()
    print(f"{'seed':>10} {'cases':>7} {'crashes':>7} {'hangs':>5} {'slowest ms':>10} "
          f"{'link ok':>7} {'wall s':>6}")
    totals = [0, 0, 0]
    ok = True
    for seed in range(SEED + 1, SEED + 1 + args.seeds):
        started = time.perf_counter()
        result = fuzz_both(seed, args.cases, hang_s=args.hang_s)
        totals[0] += result.cases
        totals[1] += len(result.crashes)
        totals[2] += len(result.hangs)
        ok &= result.exchange_ok and not result.crashes and not result.hangs
        print(f"{seed:>10} {result.cases:>7} {len(result.crashes):>7} {len(result.hangs):>5} "
              f"{result.slowest_s * 1000:>10.1f} {'yes' if result.exchange_ok else 'NO':>7} "
              f"{time.perf_counter() - started:>6.1f}")
        for line in (result.crashes + result.hangs)[:3]:
            print(f"    {line[:160]}")
    print(f"{'total':>10} {totals[0]:>7} {totals[1]:>7} {totals[2]:>5}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
