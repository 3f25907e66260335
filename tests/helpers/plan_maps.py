"""Small worlds for the planner tests, built from numpy arrays (1 m cells unless told)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs_planner.core.heightmap import HeightMap
from gcs_planner.core.shortcut import path_length
from gcs_planner.mission.model import Mission
from gcs_planner.plan.world import World

from . import write_png

CEILING_M = 40.0
WALL_M = 100.0  # above the ceiling: nothing flies over it

FAST = {
    "planner": {"max_iterations": 1500, "time_budget_s": 0.3},
    "ga": {"population": 16, "generations": 15, "local_search_iterations": 60},
}


def world_of(heights: np.ndarray, start, goal, resolution_m: float = 1.0,
             ceiling_m: float = CEILING_M, clearance_m: float = 2.0, **sections) -> World:
    """A World over the given heights (image row order) with a fast planner configuration."""
    data = {"name": "test", "map": {"image": "unused.png", "resolution_m": resolution_m,
                                    "ceiling_m": ceiling_m},
            "vehicle": {"clearance_m": clearance_m}, "start": list(start), "goal": list(goal)}
    for key, fields in FAST.items():
        data[key] = {**fields, **sections.pop(key, {})}
    data.update(sections)
    mission = Mission.model_validate(data)
    height_map = HeightMap(np.asarray(heights, dtype=np.float32), resolution_m, ceiling_m)
    return World(mission, height_map, height_map.inflate(clearance_m))


def wall_with_gap(gap_cells: int, rows: int = 41, cols: int = 70) -> np.ndarray:
    """A full-height wall across the map (east of x = 33 m) with one gap of gap_cells rows
    centred on y = 20 m: the only way from west to east."""
    h = np.zeros((rows, cols), np.float32)
    h[:, 33:36] = WALL_M
    centre = rows // 2
    h[centre - gap_cells // 2 : centre - gap_cells // 2 + gap_cells, 33:36] = 0.0
    return h


def enclosed(rows: int = 40, cols: int = 60) -> np.ndarray:
    """A full-height box (walls 2 cells thick) around the cell at y = 20 m, x = 45 m."""
    h = np.zeros((rows, cols), np.float32)
    h[10:31, 35:56] = WALL_M
    h[12:29, 37:54] = 0.0
    return h


def blocks(seed: int, rows: int = 90, cols: int = 140, count: int = 18) -> np.ndarray:
    """Random buildings 6..30 m tall, the west and east 12 m left open for start and goal."""
    rng = np.random.default_rng(seed)
    h = np.zeros((rows, cols), np.float32)
    for _ in range(count):
        r, c = rng.integers(0, rows - 10), rng.integers(12, cols - 22)
        h[r : r + rng.integers(6, 20), c : c + rng.integers(6, 20)] = rng.uniform(6, 30)
    return h


def dense_clearance(world: World, path: np.ndarray) -> float:
    """Independent check: least HeightMap.distance over the path sampled every 5 cm."""
    path = np.asarray(path, dtype=np.float64)
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        k = max(int(np.ceil(np.linalg.norm(b - a) / 0.05)), 1)
        pieces.append(a + (b - a) * (np.arange(1, k + 1)[:, None] / k))
    dense = np.concatenate(pieces)
    return float(world.height_map.distance(dense, max_distance_m=20.0).min())


__all__ = ["FAST", "blocks", "dense_clearance", "enclosed", "path_length", "wall_with_gap",
           "world_of"]


def mission_file(folder: Path, heights: np.ndarray, start: str, goal: str, extra: str = "") -> str:
    """A mission YAML and its map image (heights to WALL_M as grey levels) in folder, with a
    fast planner configuration; `extra` is more YAML. Returns the mission's path."""
    grey = np.round(255 * (1 - np.asarray(heights) / WALL_M)).astype(np.uint8)
    write_png(folder / "map.png", grey)
    text = f"""
map:
  image: map.png
  resolution_m: 1.0
  max_height_m: {WALL_M}
  ceiling_m: {CEILING_M:g}
vehicle:
  clearance_m: 2.0
start: {start}
goal: {goal}
planner:
  max_iterations: {FAST["planner"]["max_iterations"]}
  time_budget_s: {FAST["planner"]["time_budget_s"]}
ga:
  population: {FAST["ga"]["population"]}
  generations: {FAST["ga"]["generations"]}
{extra}"""
    path = folder / "mission.yaml"
    path.write_text(text)
    return str(path)
