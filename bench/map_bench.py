#!/usr/bin/env python3
"""Mapping layer speed: image -> all fields, segment / point / distance query rates.

Prints a Markdown table: median of several runs, after a warm-up (numba compiles or loads
its cache on the first call). Targets from issue 2: a 700 x 450 image to all fields in
< 100 ms, a 4000 x 4000 image in < 3 s, >= 1e6 segment checks per second.

    python bench/map_bench.py [--runs N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gcs_planner.core.heightmap import InflatedMap  # noqa: E402
from gcs_planner.plan.world import load_height_map  # noqa: E402

ENV_IMAGE = REPO / "missions" / "env1.png"
CLEARANCE_M = 2.0


def median_s(work: Callable[[], object], runs: int) -> float:
    work()  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        work()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def all_fields(path: Path) -> InflatedMap:
    """Everything a planner needs from an image: heights, inflated heights, query layout."""
    free = load_height_map(path, 1.0, 60.0, 120.0).inflate(CLEARANCE_M)
    _ = free.base._north_up  # the distance kernel's layout, built lazily otherwise
    return free


def synthetic_city(size: int, seed: int = 0) -> np.ndarray:
    """A size x size grey image of random blocks on a street grid."""
    rng = np.random.default_rng(seed)
    heights = np.zeros((size, size), np.float32)
    for y in range(0, size, 60):
        for x in range(0, size, 60):
            heights[y + 6:y + 54, x + 6:x + 54] = rng.uniform(0, 60)
    return np.round(255 * (1 - heights / 60)).astype(np.uint8)


def random_segments(free: InflatedMap, rng: np.random.Generator, n: int,
                    lo_m: float = 5.0, hi_m: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """RRT*-like edges: start anywhere in the box, 5-30 m in a random direction, clipped in."""
    a = rng.uniform(free.lo, free.hi, (n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    b = np.clip(a + direction * rng.uniform(lo_m, hi_m, (n, 1)), free.lo, free.hi)
    return a, b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    rows: list[tuple[str, str, str]] = []

    env_ms = median_s(lambda: all_fields(ENV_IMAGE), args.runs) * 1e3
    rows.append((f"{ENV_IMAGE.name} 700 x 450 -> heights -> inflated (r = 2 m)",
                 f"{env_ms:.1f} ms", "< 100 ms"))

    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "city4000.png"
        cv2.imwrite(str(big), synthetic_city(4000))
        big_s = median_s(lambda: all_fields(big), max(3, args.runs // 2))
    rows.append(("synthetic 4000 x 4000 -> heights -> inflated", f"{big_s:.2f} s", "< 3 s"))

    free = all_fields(ENV_IMAGE)
    rng = np.random.default_rng(1)
    n = 1_000_000
    a, b = random_segments(free, rng, n)
    seg_s = median_s(lambda: free.segments_free(a, b), args.runs)
    share = 100 * free.segments_free(a, b).mean()
    rows.append((f"segments_free, 5-30 m edges ({share:.0f}% free)", f"{n / seg_s / 1e6:.1f} M/s",
                 ">= 1 M/s"))
    a_long, b_long = random_segments(free, rng, n // 10, 100.0, 400.0)
    long_s = median_s(lambda: free.segments_free(a_long, b_long), args.runs)
    rows.append(("segments_free, 100-400 m edges", f"{n / 10 / long_s / 1e6:.2f} M/s", ""))

    p = rng.uniform(free.lo, free.hi, (n, 3))
    pts_s = median_s(lambda: free.points_free(p), args.runs)
    rows.append(("points_free", f"{n / pts_s / 1e6:.1f} M/s", ""))

    q = p[:20_000]
    near = free.sample_free(rng, 20_000)
    near[:, 2] = free.base.height_at(near) + rng.uniform(2, 20, len(near))
    for label, pts in (("distance(), uniform in the box (cap 50 m)", q),
                       ("distance(), 2-20 m above ground or roofs", near)):
        d_s = median_s(lambda pts=pts: free.base.distance(pts), args.runs)
        rows.append((label, f"{len(pts) / d_s / 1e3:.0f} k/s", ""))
    ns = 100_000
    samp_s = median_s(lambda: free.sample_free(rng, ns), args.runs)
    rows.append(("sample_free", f"{ns / samp_s / 1e6:.1f} M/s", ""))

    width = max(len(r[0]) for r in rows)
    print(f"| {f'map_bench (median of {args.runs} runs)':{width}} | result | target |")
    print(f"|{'-' * (width + 2)}|--------|--------|")
    for what, result, target in rows:
        print(f"| {what:{width}} | {result} | {target} |")


if __name__ == "__main__":
    main()
