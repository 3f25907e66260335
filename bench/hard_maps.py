"""Seeded hard maps for the planner (issue 10): images and missions it was never tuned on.

Each family makes a colour top-view image (thesis convention: white ground, dark tall;
tinted, so the grey conversion counts) and a mission around it. Passages are sized in
cells from what the clearance needs: at r / res = c a street stays open from 2 c + 1 cells
(one free cell after inflation), so "one cell wider than needed" is 2 c + 1 cells.

    maps = hard_maps(range(24))      # [(name, image BGR uint8, mission dict, expect_path)]

Families (by seed % 6): slits (rotated thin walls with slits 1-3 cells wider than needed),
canyon (a ridge near the ceiling with a winding canyon through it), maze (corridors 1-3
cells wider than needed), district (dense blocks, 5-6 m gaps, varied heights), enclosed
(a walled courtyard round the goal, sealed or with one gate exactly wide enough), big
(a 2000-4000 px city). Resolutions 0.25-2 m/px, 200-4000 px.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

FAMILIES = ("slits", "canyon", "maze", "district", "enclosed", "big")
MAX_HEIGHT_M = 60.0


def _needed(clearance_m: float, res: float) -> int:
    return 2 * math.ceil(clearance_m / res - 1e-9) + 1


def _image(heights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Heights (m) -> a tinted BGR image whose OpenCV grey reads back as those heights."""
    grey = np.clip(np.round(255.0 * (1.0 - heights / MAX_HEIGHT_M)), 0, 255).astype(np.float64)
    # A tint: per-channel offsets that cancel in 0.299 R + 0.587 G + 0.114 B.
    tint_r, tint_b = rng.uniform(-30, 30), rng.uniform(-60, 60)
    tint_g = -(0.299 * tint_r + 0.114 * tint_b) / 0.587
    bgr = np.stack([grey + tint_b, grey + tint_g, grey + tint_r], axis=-1)
    # Keep channels in range; where clipping would shift the grey, fall back to plain grey.
    ok = np.all((bgr >= 0) & (bgr <= 255), axis=-1)
    bgr[~ok] = grey[~ok, None]
    image = np.round(bgr).astype(np.uint8)
    back = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float64)
    bad = np.abs(back - grey) > 0
    image[bad] = grey[bad, None].astype(np.uint8)
    return image


def _mission(name: str, res: float, ceiling: float, clearance: float, start, goal) -> dict:
    return {"name": name, "map": {"image": f"{name}.png", "resolution_m": res,
                                  "max_height_m": MAX_HEIGHT_M, "ceiling_m": ceiling},
            "vehicle": {"clearance_m": clearance},
            "start": [float(v) for v in start], "goal": [float(v) for v in goal]}


def _slits(rng, k):
    res = float(rng.choice([0.25, 0.5, 1.0]))
    clearance = 2.0
    size = int(rng.integers(300, 700))
    rows, cols = size, int(size * 1.4)
    h = np.zeros((rows, cols), np.float32)
    need = _needed(clearance, res)
    walls = 3 + k % 3
    for w in range(walls):
        angle = rng.uniform(-35, 35)
        x0 = cols * (w + 1) / (walls + 1)
        thick = max(1, int(round(0.6 / res)))
        wall = np.zeros_like(h, np.uint8)
        dx = math.tan(math.radians(angle)) * rows
        cv2.line(wall, (int(x0 - dx / 2), rows + 5), (int(x0 + dx / 2), -5), 1, thick)
        gap = need + int(rng.integers(0, 3))  # 1-3 cells wider than needed
        # The slit: the wall's cells in a band of `gap` rows (>= gap cells along the wall).
        lo_row = int(rng.uniform(0.15, 0.85) * rows) - gap // 2
        wall[lo_row: lo_row + gap] = 0
        h[wall > 0] = 100.0
    h = np.minimum(h, MAX_HEIGHT_M)
    ceiling = MAX_HEIGHT_M - 5.0  # the walls are above it: only the slits lead through
    start = (4 * res * need, 0.5 * rows * res, 6.0)
    goal = ((cols - 1 - 4 * need) * res, 0.5 * rows * res, 6.0)
    return res, ceiling, clearance, h, start, goal, True


def _canyon(rng, k):
    res = float(rng.choice([0.5, 1.0, 2.0]))
    clearance = 2.0
    rows, cols = int(rng.integers(300, 500)), int(rng.integers(600, 800))
    need = _needed(clearance, res)
    ceiling = 120.0
    h = np.zeros((rows, cols), np.float32)
    # A ridge across the map, near the ceiling (some of it above).
    x = np.arange(cols)
    centre = cols // 2
    half = int(rng.integers(60, 120) / res) // 2 + 10
    profile = np.clip(1.0 - np.abs(x - centre) / half, 0, 1)
    ridge = (ceiling - rng.uniform(2.0, 6.0)) * np.minimum(profile * 1.6, 1.0)
    h[:, :] = ridge[None, :]
    # The winding canyon through it, 10 m-ish at the floor: need + 1..3 cells.
    width = need + int(rng.integers(1, 4)) + int(round(6.0 / res))
    ys = np.arange(rows)
    path_y = rows / 2 + (rows / 4) * np.sin(np.linspace(0, (2 + k % 3) * math.pi, cols))
    canyon = np.zeros((rows, cols), np.uint8)
    pts = np.stack([x, path_y], axis=1).astype(np.int32)
    cv2.polylines(canyon, [pts[max(centre - half - 5, 0):centre + half + 5]], False, 1, width)
    h[canyon > 0] = 0.0
    h[:, : max(centre - half - 5, 0)] = np.minimum(h[:, : max(centre - half - 5, 0)], 0)
    del ys
    h = np.minimum(h, MAX_HEIGHT_M * 2)
    start = (10 * res, rows * res / 2 + rng.uniform(-0.2, 0.2) * rows * res, 10.0)
    goal = ((cols - 11) * res, rows * res / 2 + rng.uniform(-0.2, 0.2) * rows * res, 10.0)
    # max_height 60 m: scale ridge heights to the image's range via the mission.
    return res, ceiling, clearance, h, start, goal, True


def _maze(rng, k):
    res = float(rng.choice([0.5, 1.0]))
    clearance = 2.0
    need = _needed(clearance, res)
    corridor = need + int(rng.integers(0, 3))
    wall = max(1, int(round(1.0 / res)))
    cells_x, cells_y = int(rng.integers(24, 40)), int(rng.integers(16, 26))
    pitch = corridor + wall
    rows, cols = cells_y * pitch + wall, cells_x * pitch + wall
    h = np.full((rows, cols), 100.0, np.float32)
    seen = np.zeros((cells_y, cells_x), bool)
    stack = [(0, 0)]
    seen[0, 0] = True

    def carve(cy, cx):
        h[wall + cy * pitch: wall + cy * pitch + corridor,
          wall + cx * pitch: wall + cx * pitch + corridor] = 0.0

    carve(0, 0)
    while stack:
        cy, cx = stack[-1]
        options = [(cy + dy, cx + dx) for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0))
                   if 0 <= cy + dy < cells_y and 0 <= cx + dx < cells_x
                   and not seen[cy + dy, cx + dx]]
        if not options:
            stack.pop()
            continue
        ny, nx = options[int(rng.integers(len(options)))]
        seen[ny, nx] = True
        carve(ny, nx)
        y0 = wall + min(cy, ny) * pitch
        x0 = wall + min(cx, nx) * pitch
        if ny != cy:
            h[y0: y0 + 2 * pitch - wall, wall + cx * pitch: wall + cx * pitch + corridor] = 0.0
        else:
            h[wall + cy * pitch: wall + cy * pitch + corridor, x0: x0 + 2 * pitch - wall] = 0.0
        stack.append((ny, nx))
    h = np.minimum(h, MAX_HEIGHT_M)
    ceiling = MAX_HEIGHT_M - 5.0
    centre = wall + corridor / 2 - 0.5
    # Image row 0 is north: cell (0, 0) is the north-west corner.
    start = (centre * res, (rows - 1 - centre) * res, 6.0)
    goal = ((cols - 1 - centre) * res, centre * res, 6.0)
    return res, ceiling, clearance, h, start, goal, True


def _district(rng, k, size=None):
    res = 1.0 if size else float(rng.choice([0.5, 1.0]))
    clearance = 2.0
    rows, cols = (size, size) if size else (450, 700)
    h = np.zeros((rows, cols), np.float32)
    gap_cells = int(round(rng.uniform(5.0, 6.0) / res))
    y = 0
    while y < rows:
        depth = int(rng.integers(15, 60) / res)
        x = 0
        while x < cols:
            width = int(rng.integers(12, 70) / res)
            h[y: y + depth, x: x + width] = rng.choice([rng.uniform(8, 30), rng.uniform(30, 60),
                                                        MAX_HEIGHT_M])
            x += width + (gap_cells if rng.random() < 0.8 else int(rng.integers(8, 20) / res))
        y += depth + (gap_cells if rng.random() < 0.8 else int(rng.integers(8, 20) / res))
    margin = int(12 / res)
    h[:, :margin] = 0.0
    h[:, -margin:] = 0.0
    ceiling = 120.0 if size is None else 80.0
    start = (5.0, rng.uniform(0.1, 0.9) * (rows - 1) * res, 10.0)
    goal = ((cols - 1) * res - 5.0, rng.uniform(0.1, 0.9) * (rows - 1) * res, 10.0)
    return res, ceiling, clearance, h, start, goal, True


def _enclosed(rng, k):
    res = float(rng.choice([0.5, 1.0, 2.0]))
    clearance = 2.0
    need = _needed(clearance, res)
    rows, cols = int(rng.integers(200, 400)), int(rng.integers(300, 600))
    h = np.zeros((rows, cols), np.float32)
    # Some low blocks around, then the courtyard.
    for _ in range(12):
        r, c = int(rng.integers(0, rows - 30)), int(rng.integers(20, cols - 30))
        h[r: r + int(rng.integers(8, 30)), c: c + int(rng.integers(8, 30))] = rng.uniform(5, 40)
    wall = max(2, int(round(2.0 / res)))
    r0, c0 = rows // 3, cols // 2
    r1, c1 = r0 + rows // 3, c0 + cols // 3
    h[r0 - wall: r1 + wall, c0 - wall: c1 + wall] = 100.0
    h[r0: r1, c0: c1] = 0.0
    sealed = k % 2 == 0
    if not sealed:  # one gate exactly as wide as needed, on the far side
        g0 = (r0 + r1) // 2 - need // 2
        h[g0: g0 + need, c1: c1 + wall] = 0.0
    h = np.minimum(h, MAX_HEIGHT_M)
    ceiling = MAX_HEIGHT_M - 5.0
    start = (10 * res, (rows - 1) * res / 2, 8.0)
    goal = ((c0 + c1) / 2 * res, (rows - 1 - (r0 + r1) / 2) * res, 8.0)
    return res, ceiling, clearance, h, start, goal, not sealed


def hard_map(seed: int) -> tuple[str, np.ndarray, dict, bool]:
    """(name, BGR image, mission dict, a path exists) for one seed."""
    rng = np.random.default_rng(1000 + seed)
    family = FAMILIES[seed % len(FAMILIES)]
    k = seed // len(FAMILIES)
    if family == "big":
        size = (2000, 4000)[k % 2]
        res, ceiling, clearance, h, start, goal, exists = _district(rng, k, size=size)
    else:
        make = {"slits": _slits, "canyon": _canyon, "maze": _maze, "district": _district,
                "enclosed": _enclosed}[family]
        res, ceiling, clearance, h, start, goal, exists = make(rng, k)
    name = f"{family}-{seed}"
    mission = _mission(name, res, ceiling, clearance, start, goal)
    scale = 1.0
    if h.max() > MAX_HEIGHT_M:  # the canyon's ridge: its own height scale
        scale = float(h.max())
        mission["map"]["max_height_m"] = scale
        grey_heights = h * (MAX_HEIGHT_M / scale)
    else:
        grey_heights = h
    return name, _image(np.asarray(grey_heights, np.float64), rng), mission, exists


def hard_maps(seeds) -> list[tuple[str, np.ndarray, dict, bool]]:
    return [hard_map(int(s)) for s in seeds]
