#!/usr/bin/env python3
"""Generate the four shipped environments: missions/envN.png and missions/envN.yaml.

Seeded and deterministic: running it again rewrites identical files. Each image is 700 x 450
px at 1 m/px, grey by the DESIGN.md convention (white ground, black = MAX_HEIGHT_M,
`invert: true`). Starts and goals mirror the thesis's four (x, y in its pixels = metres;
its z, pixels of a ~400 px tall volume, times 0.3 so they fit under the 120 m ceiling, and
never below 5 m).

    python scripts/make_envs.py            # write into missions/ and print a summary
    python scripts/make_envs.py --out DIR  # write elsewhere (the tests compare the two)
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT = 700, 450
MAX_HEIGHT_M = 60.0
CEILING_M = 120.0
CLEARANCE_M = 2.0    # the mission default; gaps below are sized against it
OPEN_GAP = 5         # 2 * clearance + 1 cell: the narrowest street the inflated map keeps open
CLOSED_GAP = 4       # one cell less: closed in the inflated map
THESIS_Z_SCALE = 0.3  # metres per thesis z pixel: its ~400 px volume -> our 120 m ceiling
MISSIONS = Path(__file__).resolve().parents[1] / "missions"


class Canvas:
    """Heights in metres, indexed [y, x] north-up (y = 0 is the southern edge)."""

    def __init__(self) -> None:
        self.h = np.zeros((HEIGHT, WIDTH), np.float32)

    def rect(self, x0: int, y0: int, x1: int, y1: int, height: float) -> None:
        """Fill x0 <= x < x1, y0 <= y < y1 (exact widths: gaps are cell counts)."""
        self.h[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = height

    def box(self, cx: float, cy: float, length: float, width: float, angle_deg: float,
            height: float) -> None:
        """A rotated rectangular building centred on (cx, cy)."""
        corners = cv2.boxPoints(((cx, cy), (length, width), angle_deg))
        cv2.fillPoly(self.h, [np.round(corners).astype(np.int32)], float(height))

    def disc(self, cx: int, cy: int, radius: int, height: float) -> None:
        cv2.circle(self.h, (cx, cy), radius, float(height), thickness=-1)

    def lots(self, rng: np.random.Generator, x0: int, y0: int, x1: int, y1: int,
             lo: float, hi: float, min_lot: int = 18) -> None:
        """Split a block into lots of random heights (binary partition, seeded)."""
        w, d = x1 - x0, y1 - y0
        if max(w, d) < 2 * min_lot or (max(w, d) < 3 * min_lot and rng.random() < 0.4):
            self.rect(x0, y0, x1, y1, rng.uniform(lo, hi))
            return
        if w >= d:
            cut = int(rng.integers(x0 + min_lot, x1 - min_lot + 1))
            self.lots(rng, x0, y0, cut, y1, lo, hi, min_lot)
            self.lots(rng, cut, y0, x1, y1, lo, hi, min_lot)
        else:
            cut = int(rng.integers(y0 + min_lot, y1 - min_lot + 1))
            self.lots(rng, x0, y0, x1, cut, lo, hi, min_lot)
            self.lots(rng, x0, cut, x1, y1, lo, hi, min_lot)

    def clear(self, x: float, y: float, radius: int) -> None:
        """Open ground (a plaza) around a low start or goal."""
        self.disc(round(x), round(y), radius, 0.0)

    def grey(self) -> np.ndarray:
        """Image rows top (north) to bottom; white ground, black MAX_HEIGHT_M."""
        level = np.clip(self.h / MAX_HEIGHT_M, 0.0, 1.0)
        return np.round(255.0 * (1.0 - level[::-1])).astype(np.uint8)


def downtown(rng: np.random.Generator) -> Canvas:
    """env1: a regular downtown grid, lots of mixed height, towers, alleys and a canyon."""
    c = Canvas()
    xs = [(15 + 99 * k, 15 + 99 * k + 85) for k in range(7)]
    ys = [(14, 84), (96, 166), (178, 250), (258, 330), (342, 412), (424, 450)]
    for x0, x1 in xs:
        for y0, y1 in ys:
            c.lots(rng, x0, y0, min(x1, WIDTH - 6), y1, 8.0, 38.0)
    # The canyon: an 8 m street between two rows of tall blocks, 280 m long.
    for k, (x0, x1) in enumerate(xs[2:5]):
        c.lots(rng, x0, 178, x1, 250, 48.0, 58.0, min_lot=25)
        c.lots(rng, x0, 258, x1, 330, 48.0, 58.0, min_lot=25)
        if k < 2:  # built over the avenues too: one unbroken pair of walls
            c.rect(x1, 178, x1 + 14, 250, 50.0)
            c.rect(x1, 258, x1 + 14, 330, 50.0)
    # Alleys through blocks: some just open, some one cell too narrow.
    for (x0, x1), (y0, y1), width in (
        (xs[0], ys[1], OPEN_GAP), (xs[1], ys[3], CLOSED_GAP), (xs[5], ys[2], OPEN_GAP),
        (xs[6], ys[1], CLOSED_GAP), (xs[4], ys[4], OPEN_GAP), (xs[3], ys[0], CLOSED_GAP),
    ):
        mid = (x0 + x1) // 2
        c.rect(mid, y0, mid + width, y1, 0.0)
    for x, y in ((263, 120), (560, 300), (70, 200), (460, 380)):
        c.rect(x - 6, y - 6, x + 6, y + 6, 60.0)          # towers
    c.clear(100, 300, 22)                                  # a square around the goal
    return c


def campus(rng: np.random.Generator) -> Canvas:
    """env2: open campus with scattered rotated halls and poles, cut by a tall ridge."""
    c = Canvas()
    for cx, cy in ((200, 250), (520, 330)):               # two quads: halls round a lawn
        for dx, dy, length, width in ((0, 32, 70, 16), (0, -32, 70, 16),
                                      (-40, 0, 16, 48), (40, 0, 16, 48)):
            c.box(cx + dx, cy + dy, length, width, 0.0, rng.uniform(14, 26))
    c.disc(470, 170, 9, 42.0)                             # the library tower
    c.disc(160, 120, 7, 38.0)                             # the water tower
    placed = 0
    while placed < 36:
        cx, cy = rng.uniform(20, WIDTH - 20), rng.uniform(20, HEIGHT - 20)
        if min(math.hypot(cx - 100, cy - 400), math.hypot(cx - 650, cy - 50)) < 60:
            continue
        if 290 < cx < 390 or any(abs(cx - qx) < 75 and abs(cy - qy) < 60
                                 for qx, qy in ((200, 250), (520, 330))):
            continue
        c.box(cx, cy, rng.uniform(20, 60), rng.uniform(12, 28), rng.uniform(0, 180),
              rng.uniform(8, 32))
        placed += 1
    for _ in range(40):                                    # poles and trees
        cx, cy = int(rng.integers(10, WIDTH - 10)), int(rng.integers(10, HEIGHT - 10))
        c.disc(cx, cy, int(rng.integers(1, 4)), rng.uniform(10, 22))
    # The ridge: a 30 m thick row of tall halls from the southern to the northern edge.
    # Passages through it, 30 m long canyons: 3 m and 4 m (closed), 5 m (just open).
    c.lots(rng, 325, 0, 355, HEIGHT, 44.0, 56.0, min_lot=30)
    for y, width in ((95, 3), (205, CLOSED_GAP), (330, OPEN_GAP)):
        c.rect(325, y, 355, y + width, 0.0)
    c.clear(100, 400, 25)
    c.clear(650, 50, 25)
    return c


def industrial(rng: np.random.Generator) -> Canvas:
    """env3: walled compounds with gates, warehouses, tanks, chimneys and a silo canyon."""
    c = Canvas()

    def compound(x0: int, y0: int, x1: int, y1: int, gates: list[tuple[str, int, int]]) -> None:
        wall, thick = 12.0, 2
        c.lots(rng, x0 + 12, y0 + 12, x1 - 12, y1 - 12, 8.0, 16.0, min_lot=35)
        c.rect(x0 + 30, y0 + 12, x1 - 30, y0 + 24, 0.0)   # a yard road inside
        c.rect(x0, y0, x1, y0 + thick, wall)
        c.rect(x0, y1 - thick, x1, y1, wall)
        c.rect(x0, y0, x0 + thick, y1, wall)
        c.rect(x1 - thick, y0, x1, y1, wall)
        for side, at, width in gates:
            if side in "sn":
                y = y0 if side == "s" else y1 - thick
                c.rect(at, y, at + width, y + thick, 0.0)
            else:
                x = x0 if side == "w" else x1 - thick
                c.rect(x, at, x + thick, at + width, 0.0)

    compound(70, 110, 300, 390, [("w", 240, 7), ("e", 200, CLOSED_GAP), ("s", 180, OPEN_GAP)])
    compound(390, 60, 660, 290, [("w", 150, CLOSED_GAP), ("n", 500, 8), ("s", 430, 3)])
    for cx, cy in ((160, 60), (215, 55), (260, 70)):      # tanks south of compound A
        c.disc(cx, cy, int(rng.integers(12, 17)), rng.uniform(15, 20))
    for _ in range(14):                                   # sheds on the open ground
        cx, cy = rng.uniform(20, WIDTH - 20), rng.uniform(400, 440)
        c.box(cx, cy, rng.uniform(15, 35), rng.uniform(8, 14), rng.choice([0.0, 90.0]),
              rng.uniform(5, 12))
    c.rect(300, 180, 390, 186, 18.0)                      # a pipe bridge between the compounds

    for cx, cy in ((120, 300), (470, 200), (600, 120), (330, 40)):
        c.disc(cx, cy, 3, 60.0)                           # chimneys
    # The silo canyon: two rows of 50 m silos 8 m apart, 230 m long, north of compound B.
    for x in range(370, 600, 23):
        c.rect(x, 318, x + 21, 340, rng.uniform(46, 54))
        c.rect(x, 348, x + 21, 370, rng.uniform(46, 54))
    c.clear(550, 10, 12)
    c.clear(5, 250, 15)
    return c


def highrise(rng: np.random.Generator) -> Canvas:
    """env4: dense high-rise blocks, narrow streets, a canyon; the goal is on the tallest tower."""
    c = Canvas()
    x = 8
    while x < WIDTH - 20:
        bw = int(rng.integers(30, 48))
        y = 8
        while y < HEIGHT - 20:
            bd = int(rng.integers(30, 48))
            c.lots(rng, x, y, min(x + bw, WIDTH - 8), min(y + bd, HEIGHT - 8), 22.0, 52.0,
                   min_lot=14)
            y += bd + int(rng.choice([CLOSED_GAP, OPEN_GAP, 6, 8, 10]))
        x += bw + int(rng.choice([CLOSED_GAP, OPEN_GAP, 7, 9, 12]))
    # Two avenues so the district can be entered at street level.
    c.rect(0, 228, WIDTH, 240, 0.0)
    c.rect(250, 0, 262, HEIGHT, 0.0)
    # The canyon: a 7 m street between two walls of 55 m towers, 240 m long.
    c.rect(300, 300, 540, 318, 55.0)
    c.rect(300, 325, 540, 343, 55.0)
    c.rect(300, 318, 540, 325, 0.0)
    c.rect(480, 110, 522, 152, 45.0)                      # the podium ...
    c.rect(486, 116, 516, 146, 60.0)                      # ... and the tallest tower: goal on top
    c.clear(80, 400, 25)
    return c


@dataclass(frozen=True)
class Env:
    name: str
    build: Callable[[np.random.Generator], Canvas]
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    home: tuple[float, float, float]
    """A real place for the map origin: lat_deg, lon_deg, alt_m."""
    flavor: str
    about: str


def thesis(x: float, y: float, z_px: float) -> tuple[float, float, float]:
    return (float(x), float(y), max(5.0, round(THESIS_Z_SCALE * z_px, 1)))


ENVS = [
    Env("env1", downtown, thesis(600, 10, 310), thesis(100, 300, 10),
        (47.397742, 8.545594, 488.0), "px4",
        "downtown grid: start high in the south-east, goal on a square in the west"),
    Env("env2", campus, thesis(100, 400, 10), thesis(650, 50, 10),
        (-35.363261, 149.165230, 584.0), "ardupilot",
        "open campus cut north-south by a tall ridge with narrow passages"),
    # The thesis's env3 goal sits on the western edge (x = 0); ours is 5 m inside it.
    Env("env3", industrial, thesis(550, 10, 10), thesis(5, 250, 10),
        (-0.3142, -78.4437, 2500.0), "px4",
        "walled industrial compounds with gates, tanks, chimneys and a silo canyon"),
    Env("env4", highrise, thesis(80, 400, 10), thesis(500, 130, 245),
        (-0.1807, -78.4847, 2800.0), "ardupilot",
        "dense high-rise district; the goal is above the roof of the tallest tower"),
]


def mission_yaml(env: Env) -> str:
    def xyz(p: tuple[float, float, float]) -> str:
        return "[" + ", ".join(f"{v:g}" for v in p) + "]"

    lat, lon, alt = env.home
    return (
        f"# {env.about}.\n"
        "# Generated by scripts/make_envs.py (edit there, then run it again).\n"
        f"name: {env.name}\n"
        "map:\n"
        f"  image: {env.name}.png\n"
        "  resolution_m: 1.0\n"
        f"  max_height_m: {MAX_HEIGHT_M:.1f}\n"
        f"  ceiling_m: {CEILING_M:.1f}\n"
        "  invert: true\n"
        "vehicle:\n"
        f"  clearance_m: {CLEARANCE_M:.1f}\n"
        f"start: {xyz(env.start)}\n"
        f"goal: {xyz(env.goal)}\n"
        "home:\n"
        f"  lat_deg: {lat}\n"
        f"  lon_deg: {lon}\n"
        f"  alt_m: {alt:g}\n"
        "link:\n"
        f"  flavor: {env.flavor}\n"
    )


def street_route_m(inflated: np.ndarray, start: tuple, goal: tuple, altitude_m: float) -> float:
    """Length of the shortest 4-connected route below `altitude_m` (inf if none): BFS."""
    rows = inflated.shape[0]
    open_ = inflated < altitude_m
    src = (rows - 1 - round(start[1]), round(start[0]))
    dst = (rows - 1 - round(goal[1]), round(goal[0]))
    if not (open_[src] and open_[dst]):
        return math.inf
    dist = np.full(inflated.shape, -1, np.int32)
    dist[src] = 0
    queue = deque([src])
    while queue:
        r, col = queue.popleft()
        if (r, col) == dst:
            return float(dist[r, col])
        for nr, nc in ((r + 1, col), (r - 1, col), (r, col + 1), (r, col - 1)):
            if (0 <= nr < rows and 0 <= nc < inflated.shape[1] and open_[nr, nc]
                    and dist[nr, nc] < 0):
                dist[nr, nc] = dist[r, col] + 1
                queue.append((nr, nc))
    return math.inf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MISSIONS, help="folder for the files")
    parser.add_argument("--quiet", action="store_true", help="no summary table")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from gcs_planner.core.heightmap import HeightMap, heights_from_image

    rows = []
    for index, env in enumerate(ENVS):
        grey = env.build(np.random.default_rng(2019 + index)).grey()
        cv2.imwrite(str(args.out / f"{env.name}.png"), grey)
        (args.out / f"{env.name}.yaml").write_text(mission_yaml(env))
        height_map = HeightMap(heights_from_image(grey, MAX_HEIGHT_M), 1.0, CEILING_M)
        free = height_map.inflate(CLEARANCE_M)
        ends = np.array([env.start, env.goal])
        # Solvable for sure: all matter is under the ceiling less clearance, so climbing
        # straight up from start and goal reaches one open layer above everything.
        above = np.column_stack([ends[:, :2], np.full(2, free.hi[2])])
        climb = bool(free.heights.max() < free.hi[2] and free.segments_free(ends, above).all())
        straight = bool(free.segments_free(ends[:1], ends[1:])[0])
        street = street_route_m(free.heights, env.start, env.goal, 12.0)
        rows.append((env.name, bool(free.points_free(ends).all()), climb, straight,
                     float(np.linalg.norm(ends[1] - ends[0])), street))
    if not args.quiet:
        print("| env | start, goal free | solvable over the top | straight line free "
              "| straight m | street route below 12 m, m |")
        print("|---|---|---|---|---|---|")
        for name, ends_free, climb, straight, length, street in rows:
            print(f"| {name} | {ends_free} | {climb} | {straight} | {length:.0f} | {street:.0f} |")


if __name__ == "__main__":
    main()
