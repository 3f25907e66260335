"""Mapping layer against hand-computed values and brute-force references."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from helpers import write_png

from gcs_planner.core.heightmap import HeightMap, heights_from_image
from gcs_planner.plan.world import load_height_map

# --- image -> heights -> map frame -------------------------------------------------------

GREY = np.array(
    [
        [0, 255, 255, 128],
        [255, 255, 255, 255],
        [255, 51, 255, 255],
    ],
    dtype=np.uint8,
)


def test_known_image_gives_known_heights_at_map_coordinates(tmp_path):
    hm = load_height_map(write_png(tmp_path / "m.png", GREY), resolution_m=2.0,
                         max_height_m=50.0, ceiling_m=100.0)
    assert (hm.rows, hm.cols) == (3, 4)
    assert (hm.x_max, hm.y_max) == (6.0, 4.0)
    # Image row 0 is the northern edge (y = y_max), column 0 the western edge (x = 0).
    assert hm.height_at(np.array([0.0, 4.0])) == pytest.approx(50.0)
    # Image row 2 (southern edge, y = 0), column 1 (x = 2 m): grey 51 -> (1 - 0.2) * 50.
    assert hm.height_at(np.array([2.0, 0.0])) == pytest.approx(40.0)
    assert hm.height_at(np.array([6.0, 4.0])) == pytest.approx((1 - 128 / 255) * 50.0, abs=1e-4)
    # Cells are centred on their coordinates: +-half a cell (1 m) stays in the same cell.
    assert hm.height_at(np.array([0.99, 3.01])) == pytest.approx(50.0)
    assert hm.height_at(np.array([1.01, 4.0])) == 0.0
    assert hm.height_at(np.array([0.0, 2.99])) == 0.0
    assert hm.height_at(np.array([2.99, 0.99])) == pytest.approx(40.0)
    rows, cols = hm.cell_of(np.array([[0.0, 4.0], [2.0, 0.0], [6.0, 4.0]]))
    assert rows.tolist() == [0, 2, 0] and cols.tolist() == [0, 1, 3]


def test_invert_false_reads_white_as_tallest(tmp_path):
    hm = load_height_map(write_png(tmp_path / "m.png", GREY), 1.0, 50.0, 100.0, invert=False)
    assert hm.height_at(np.array([0.0, 2.0])) == 0.0
    assert hm.height_at(np.array([1.0, 2.0])) == pytest.approx(50.0)
    assert hm.height_at(np.array([1.0, 0.0])) == pytest.approx(10.0)


def test_colour_image_uses_luma_grey(tmp_path):
    bgr = np.full((2, 2, 3), 255, dtype=np.uint8)
    bgr[0, 0] = (0, 0, 255)  # pure red: grey = 0.299 * 255
    bgr[1, 1] = (255, 0, 0)  # pure blue: grey = 0.114 * 255
    hm = load_height_map(write_png(tmp_path / "c.png", bgr), 1.0, 100.0, 200.0)
    step = 100.0 / 255  # one grey level
    assert hm.height_at(np.array([0.0, 1.0])) == pytest.approx((1 - 0.299) * 100, abs=step)
    assert hm.height_at(np.array([1.0, 0.0])) == pytest.approx((1 - 0.114) * 100, abs=step)
    assert hm.height_at(np.array([1.0, 1.0])) == 0.0


def test_heights_from_bgra_and_grey_agree():
    grey = np.random.default_rng(1).integers(0, 256, (5, 7), dtype=np.uint8)
    bgra = np.dstack([grey, grey, grey, np.full_like(grey, 255)])
    np.testing.assert_allclose(heights_from_image(bgra, 30.0), heights_from_image(grey, 30.0))
    np.testing.assert_allclose(heights_from_image(grey, 30.0), (1 - grey / 255.0) * 30.0, atol=1e-4)


def test_unreadable_images_fail_with_one_line(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_height_map(tmp_path / "missing.png", 1.0, 10.0, 20.0)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="not a readable image"):
        load_height_map(tmp_path / "junk.png", 1.0, 10.0, 20.0)


def test_in_bounds_covers_extent_ground_and_ceiling():
    hm = HeightMap(np.zeros((3, 4), np.float32), 2.0, 10.0)
    p = np.array([[0, 0, 0], [6, 4, 10], [6.01, 1, 1], [1, -0.01, 1], [1, 1, 10.01], [1, 1, -0.1]])
    assert hm.in_bounds(p).tolist() == [True, True, False, False, False, False]


# --- inflation -----------------------------------------------------------------------------


def random_city(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """Blocks, one-cell walls and towers of random heights on open ground."""
    h = np.zeros((rows, cols), np.float32)
    for _ in range(rng.integers(3, 8)):
        r0, c0 = rng.integers(0, rows - 1), rng.integers(0, cols - 1)
        h[r0:r0 + rng.integers(1, 8), c0:c0 + rng.integers(1, 8)] = rng.uniform(1, 30)
    for _ in range(rng.integers(1, 4)):  # one cell thick walls, vertical and horizontal
        if rng.random() < 0.5:
            c = rng.integers(0, cols)
            h[rng.integers(0, rows // 2):rng.integers(rows // 2, rows), c] = rng.uniform(5, 30)
        else:
            r = rng.integers(0, rows)
            h[r, rng.integers(0, cols // 2):rng.integers(cols // 2, cols)] = rng.uniform(5, 30)
    towers = rng.integers(0, [rows, cols], size=(rng.integers(1, 6), 2))
    h[towers[:, 0], towers[:, 1]] = rng.uniform(10, 40, len(towers))
    return h


def brute_force_inflate(h: np.ndarray, res: float, r: float) -> np.ndarray:
    """Per-cell loop: max over cells whose square footprint comes closer than r, plus r."""
    rows, cols = h.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    out = np.empty_like(h)
    for i in range(rows):
        for j in range(cols):
            gap = np.hypot(np.maximum(np.abs(rr - i) - 1, 0),
                           np.maximum(np.abs(cc - j) - 1, 0)) * res
            near = (gap < r) | ((rr == i) & (cc == j))
            out[i, j] = h[near].max() + np.float32(r)
    return out


@pytest.mark.parametrize("seed", range(8))
def test_inflation_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    h = random_city(rng, int(rng.integers(8, 20)), int(rng.integers(8, 20)))
    res = float(rng.choice([0.5, 1.0, 1.5, 2.0]))
    for r in (0.0, 0.3, res, 1.7, 2.0, 3.3):
        inflated = HeightMap(h, res, 100.0).inflate(r)
        np.testing.assert_array_equal(inflated.heights, brute_force_inflate(h, res, r))
        np.testing.assert_array_equal(inflated.lo, [0, 0, r])
        np.testing.assert_array_equal(
            inflated.hi, [(h.shape[1] - 1) * res, (h.shape[0] - 1) * res, 100 - r])


@pytest.mark.parametrize("clearance, res", [(2.0, 1.0), (2.5, 1.0), (3.0, 1.5), (1.0, 0.4)])
def test_street_opens_at_two_clearances_plus_one_cell(clearance, res):
    # A street between two blocks stays open in the inflated map from 2 ceil(r / res) + 1 cells.
    narrowest = 2 * math.ceil(clearance / res) + 1
    for width in (narrowest - 1, narrowest):
        h = np.full((9, 40), 30.0, np.float32)
        h[:, 10:10 + width] = 0.0
        inflated = HeightMap(h, res, 100.0).inflate(clearance)
        assert bool((inflated.heights[:, 10:10 + width] < 30).any()) == (width == narrowest)


def test_free_points_keep_the_clearance_from_all_matter():
    rng = np.random.default_rng(7)
    hm = HeightMap(random_city(rng, 25, 30), 1.0, 40.0)
    for r in (0.5, 2.0, 3.5):
        free = hm.inflate(r)
        p = free.sample_free(rng, 3000)
        assert hm.distance(p).min() >= r - 1e-9


# --- point and segment queries ----------------------------------------------------------


def test_points_free_rules():
    h = np.zeros((5, 5), np.float32)
    h[2, 2] = 10.0  # the centre cell, x = y = 2
    free = HeightMap(h, 1.0, 20.0).inflate(1.0)
    p = np.array([
        [2.0, 2.0, 11.01],  # above the tower + clearance
        [2.0, 2.0, 11.0],   # exactly at inflated height: collides
        [0.0, 0.0, 1.01],   # just above the ground clearance, far from the tower
        [0.0, 0.0, 1.0],    # at the ground clearance: collides
        [4.0, 4.0, 19.0],   # at the ceiling less clearance
        [4.0, 4.0, 19.01],
        [4.01, 2.0, 5.0],   # off the map
        [3.0, 2.0, 5.0],    # next to the tower, inside its inflation
    ])
    assert free.points_free(p).tolist() == [True, False, True, False, True, False, False, False]


def exact_reference(free, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-cell slab intersection: the parameter interval each cell holds, its lowest z."""
    h = free.heights[::-1]  # [north, east]
    res = free.resolution_m
    out = np.empty(len(a), bool)
    for k, (p, q) in enumerate(zip(a, b, strict=True)):
        if not (np.all((p >= free.lo) & (p <= free.hi))
                and np.all((q >= free.lo) & (q <= free.hi))):
            out[k] = False
            continue
        u0, du = p[:2] / res + 0.5, (q[:2] - p[:2]) / res
        lo_c = np.floor(np.minimum(u0, u0 + du)).astype(int) - 1
        hi_c = np.floor(np.maximum(u0, u0 + du)).astype(int) + 1
        ii, jj = np.meshgrid(np.arange(max(lo_c[0], 0), min(hi_c[0], h.shape[1] - 1) + 1),
                             np.arange(max(lo_c[1], 0), min(hi_c[1], h.shape[0] - 1) + 1))
        t_lo, t_hi = np.zeros(ii.shape), np.ones(ii.shape)
        for cell, start, delta in ((ii, u0[0], du[0]), (jj, u0[1], du[1])):
            if delta == 0:
                inside = (cell <= start) & (start < cell + 1)
                t_hi = np.where(inside, t_hi, -1.0)
            else:
                t1, t2 = (cell - start) / delta, (cell + 1 - start) / delta
                t_lo = np.maximum(t_lo, np.minimum(t1, t2))
                t_hi = np.minimum(t_hi, np.maximum(t1, t2))
        hit = t_lo <= t_hi
        z_low = np.minimum(p[2] + (q[2] - p[2]) * t_lo, p[2] + (q[2] - p[2]) * t_hi)
        out[k] = not np.any(hit & (z_low <= h[jj, ii]))
    return out


def dense_reference(free, a: np.ndarray, b: np.ndarray, step_cells: float = 0.02) -> np.ndarray:
    """Point checks every `step_cells` along each segment."""
    out = np.empty(len(a), bool)
    for k, (p, q) in enumerate(zip(a, b, strict=True)):
        n = int(np.linalg.norm(q[:2] - p[:2]) / free.resolution_m / step_cells) + 2
        t = np.linspace(0.0, 1.0, n)[:, None]
        out[k] = free.points_free(p + t * (q - p)).all()
    return out


def random_segments(rng: np.random.Generator, free, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A mix of general, axis-aligned, diagonal, vertical, short and map-leaving segments."""
    span = free.hi - free.lo
    a = free.lo + rng.random((n, 3)) * span
    length = rng.choice([0.7, 3.0, 10.0, 40.0], n)[:, None] * free.resolution_m
    direction = rng.normal(size=(n, 3))
    direction[:, 2] *= 0.3
    kind = rng.integers(0, 6, n)
    direction[kind == 1, 1] = 0.0                        # along x
    direction[kind == 2, 0] = 0.0                        # along y
    direction[kind == 3, 1] = direction[kind == 3, 0] * rng.choice([-1, 1], (kind == 3).sum())
    direction[kind == 4, :2] = 0.0                       # vertical
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    b = a + direction * length
    leaving = kind == 5                                  # half of these cross the map edge
    b[leaving] = a[leaving] + direction[leaving] * span.max() * rng.random((leaving.sum(), 1))
    return a, b


@pytest.mark.parametrize("clearance", [0.0, 1.2])
def test_segments_agree_with_exact_and_dense_references(clearance):
    rng = np.random.default_rng(int(clearance * 10) + 3)
    totals = np.zeros(3, int)  # segments, blocked, dense-missed
    for res in (1.0, 0.5, 2.0):
        free = HeightMap(random_city(rng, 30, 40), res, 35.0).inflate(clearance)
        a, b = random_segments(rng, free, 1000)
        fast = free.segments_free(a, b)
        np.testing.assert_array_equal(fast, exact_reference(free, a, b))
        dense = dense_reference(free, a, b)
        # Never misses what dense sampling sees; more than it only by grazing a cell corner.
        assert not np.any(fast & ~dense)
        totals += (len(a), (~fast).sum(), (dense & ~fast).sum())
    assert 0.25 * totals[0] < totals[1] < 0.85 * totals[0]
    assert totals[2] < 0.01 * totals[0]


def corner_map() -> HeightMap:
    h = np.zeros((12, 12), np.float32)
    h[4:8, 4:8] = 20.0           # a block, x and y 4..7
    h[:, 10] = 20.0              # a one-cell wall at x = 10, the whole height of the map
    return HeightMap(h, 1.0, 50.0)


def test_segment_grazing_a_corner_is_caught():
    free = corner_map().inflate(0.0)
    # The block's footprint is x, y in [3.5, 7.5]; its north-west corner is (3.5, 7.5).
    # y = x + 3.98 crosses the corner cell for 0.02 m (a half-cell sampler can step over
    # that); y = x + 4.02 passes 0.014 m outside the block.
    offset = np.array([3.98, 4.02])
    a = np.column_stack([np.zeros(2), offset, np.full(2, 10.0)])
    b = np.column_stack([np.full(2, 6.5), 6.5 + offset, np.full(2, 10.0)])
    assert free.segments_free(a, b).tolist() == [False, True]
    assert free.segments_free(a + [0, 0, 10.5], b + [0, 0, 10.5]).tolist() == [True, True]


def test_thin_wall_and_diagonal_corners():
    free = corner_map().inflate(0.0)
    wall = free.segments_free(np.array([[8.0, 1.0, 5.0], [8.0, 1.0, 21.0], [9.4, 0.0, 5.0]]),
                              np.array([[11.0, 3.0, 5.0], [11.0, 3.0, 21.0], [9.4, 11.0, 5.0]]))
    assert wall.tolist() == [False, True, True]  # through the wall, over it, along its side
    # Two blocks touching only at a corner, cells (x, y) = (3, 3) and (4, 4): the corner
    # point (3.5, 3.5) is matter, so squeezing through it is blocked either way round.
    h = np.zeros((8, 8), np.float32)
    h[7 - 3, 3] = h[7 - 4, 4] = 10.0  # image row = rows - 1 - y
    free = HeightMap(h, 1.0, 20.0).inflate(0.0)
    a = np.array([[5.0, 2.0, 5.0], [2.0, 5.0, 5.0], [5.0, 2.0, 10.5]])
    b = np.array([[2.0, 5.0, 5.0], [5.0, 2.0, 5.0], [2.0, 5.0, 10.5]])
    assert free.segments_free(a, b).tolist() == [False, False, True]
    assert free.points_free(np.array([[3.5, 3.5, 5.0], [3.5, 2.5, 5.0]])).tolist() == [False, True]


def test_segments_leaving_the_map_or_altitudes_are_not_free():
    free = corner_map().inflate(1.0)
    a = np.tile([1.0, 1.0, 5.0], (5, 1))
    b = np.array([[1.0, 1.0, 5.0], [-0.5, 1.0, 5.0], [1.0, 11.5, 5.0], [1.0, 1.0, 49.5],
                  [1.0, 1.0, 0.5]])
    assert free.segments_free(a, b).tolist() == [True, False, False, False, False]


def test_path_free_checks_every_segment():
    free = corner_map().inflate(0.0)
    around = np.array([[1.0, 1.0, 5.0], [1.0, 9.0, 5.0], [9.0, 9.0, 5.0]])
    through = np.array([[1.0, 1.0, 5.0], [9.0, 9.0, 5.0], [9.0, 1.0, 5.0]])
    assert free.path_free(around) and not free.path_free(through)
    assert free.path_free(around[:1]) and not free.path_free(np.array([[5.0, 5.0, 5.0]]))


# --- distance and sampling -----------------------------------------------------------------


def brute_force_distance(hm: HeightMap, p: np.ndarray, cap: float) -> np.ndarray:
    h = hm.heights[::-1]
    jj, ii = np.mgrid[0:hm.rows, 0:hm.cols]
    half = hm.resolution_m / 2
    out = np.empty(len(p))
    for k, (x, y, z) in enumerate(p):
        dx = np.maximum(np.abs(x - ii * hm.resolution_m) - half, 0)
        dy = np.maximum(np.abs(y - jj * hm.resolution_m) - half, 0)
        dz = np.maximum(z - h, 0)
        out[k] = min(cap, float(np.sqrt(dx * dx + dy * dy + dz * dz).min()))
    return out


@pytest.mark.parametrize("cap", [6.0, 100.0])
def test_distance_equals_brute_force(cap):
    rng = np.random.default_rng(int(cap))
    for res in (1.0, 0.7):
        hm = HeightMap(random_city(rng, 25, 35), res, 60.0)
        p = rng.uniform([-5, -5, 0], [hm.x_max + 5, hm.y_max + 5, 90], (1500, 3))
        d = hm.distance(p, max_distance_m=cap)
        np.testing.assert_allclose(d, brute_force_distance(hm, p, cap), rtol=1e-12, atol=1e-12)
        assert (d == 0).any() and (d > 0).any()


def test_distance_known_values():
    h = np.zeros((5, 5), np.float32)
    h[2, 2] = 10.0
    hm = HeightMap(h, 1.0, 50.0)
    d = hm.distance(np.array([[2.0, 2.0, 5.0], [2.0, 2.0, 13.0], [4.5, 2.0, 20.0],
                              [2.0, 2.0, 3.0]]))
    assert d == pytest.approx([0.0, 3.0, math.hypot(4.5 - 2.5, 10.0), 0.0])
    assert hm.distance(np.array([4.0, 4.0, 30.0]))[0] == pytest.approx(math.hypot(1.5, 1.5, 20.0))


def test_sample_free_returns_only_free_points_and_is_seeded():
    free = HeightMap(random_city(np.random.default_rng(2), 30, 30), 1.0, 30.0).inflate(2.0)
    p = free.sample_free(np.random.default_rng(5), 5000)
    assert p.shape == (5000, 3) and free.points_free(p).all()
    np.testing.assert_array_equal(p, free.sample_free(np.random.default_rng(5), 5000))
    # Uniform over free space: the free fraction matches a plain Monte-Carlo estimate.
    box = np.random.default_rng(6).uniform(free.lo, free.hi, (200_000, 3))
    assert free.free_fraction() == pytest.approx(free.points_free(box).mean(), abs=0.01)


def test_sample_free_on_a_full_map_raises():
    free = HeightMap(np.full((4, 4), 30.0, np.float32), 1.0, 30.0).inflate(1.0)
    assert free.free_fraction() == 0.0
    with pytest.raises(ValueError, match="free space is empty"):
        free.sample_free(np.random.default_rng(0), 10)


def test_block_max_equals_a_loop():
    from gcs_planner.core.heightmap import block_max

    h = np.random.default_rng(3).uniform(0, 50, (19, 30)).astype(np.float32)
    for factor in (1, 4, 7, 40):
        coarse = block_max(h, factor)
        assert coarse.shape == (-(-19 // factor), -(-30 // factor))
        for j, i in np.ndindex(*coarse.shape):
            assert coarse[j, i] == h[j * factor:(j + 1) * factor, i * factor:(i + 1) * factor].max()


def test_transparent_pixels_are_ground_and_tiny_maps_are_refused(tmp_path) -> None:
    from gcs_planner.plan.world import read_image

    rgba = np.zeros((4, 5, 4), dtype=np.uint8)  # black (tallest with invert) ...
    rgba[:, :, 3] = 255
    rgba[1, 2, 3] = 0  # ... except one fully transparent pixel
    rgba[2, 2, 3] = 128  # and one half transparent
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    with_invert = read_image(tmp_path / "rgba.png", invert=True)
    assert with_invert.shape == (4, 5, 3)
    assert (with_invert[1, 2] == 255).all() and (with_invert[0, 0] == 0).all()
    assert abs(int(with_invert[2, 2, 0]) - 127) <= 1
    assert (read_image(tmp_path / "rgba.png", invert=False)[1, 2] == 0).all()
    grey16 = np.full((3, 3), 65535, dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "grey16.png"), grey16)
    assert (read_image(tmp_path / "grey16.png") == 255).all()
    cv2.imwrite(str(tmp_path / "dot.png"), np.zeros((1, 1), dtype=np.uint8))
    with pytest.raises(ValueError, match="at least 2 x 2 pixels"):
        read_image(tmp_path / "dot.png")
