"""RRT* in 3D over the inflated map (thesis 3.1.2, PseudoCode1, completed with rewiring).

Per iteration: sample (goal with probability goal_bias; uniform in the free box; inside the
informed prolate spheroid {x : |x - start| + |x - goal| <= c_best} once a solution exists),
find the nearest node, steer at most step_m towards the sample, choose as parent the
neighbour inside the radius with the least cost-to-come whose edge is free (the thesis's
"cost value"), rewire neighbours through the new node when that shortens them, and offer the
goal to the new node. Cost is Euclidean length.

The radius is the mission's radius_m, or RRT* theory (Karaman & Frazzoli 2011):
r_n = min(step, gamma (log n / n)^(1/3)) with gamma from the free volume (`rrt_star_gamma`).
Nearest-neighbour and radius queries are brute force over contiguous arrays inside one numba
kernel (a few ns per node; the tree stays below ~10^5 nodes).

Determinism: every random number is drawn up front, per chunk of iterations, from one
numpy Generator seeded by the caller, and the kernel itself is deterministic. The time
budget is only a safety cap checked between chunks: for a fixed max_iterations the result
is identical for a seed unless the budget runs out, which the stats report (budget_hit).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numba import njit

from .checker import checker_arrays, free_volume_m3, segment_free
from .geometry import arc_length, point_at
from .heightmap import InflatedMap
from .timing import densify

__all__ = ["RrtResult", "RrtStats", "alternative_routes", "rrt_star", "rrt_star_gamma"]

_CHUNK = 256
_BALL_TRIES = 4
_MAX_NEIGHBOURS = 512
_START, _GOAL = 0, 1


@dataclass(frozen=True)
class RrtStats:
    iterations: int
    time_s: float
    nodes: int
    first_solution_iteration: int | None
    budget_hit: bool
    radius_m: float
    """Choose-parent / rewire radius at the last iteration."""

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "time_s": round(self.time_s, 4),
            "nodes": self.nodes,
            "first_solution_iteration": self.first_solution_iteration,
            "budget_hit": self.budget_hit,
            "radius_m": round(self.radius_m, 3),
        }


@dataclass(frozen=True, eq=False)
class RrtResult:
    """path is (K, 3) start..goal, or None when the goal was never connected (length_m inf).

    nodes (M, 3), parents (M,) and costs (M,, cost-to-come) are the tree: node 0 is the start,
    node 1 the goal (parent -1 and cost inf until connected); every other node's parent is a
    valid index.
    """

    path: np.ndarray | None
    length_m: float
    nodes: np.ndarray
    parents: np.ndarray
    costs: np.ndarray
    stats: RrtStats

    @property
    def success(self) -> bool:
        return self.path is not None

    def branch_to(self, node: int) -> np.ndarray:
        """Tree path start..node as (K, 3)."""
        chain = []
        while node >= 0:
            chain.append(node)
            node = int(self.parents[node])
        return self.nodes[chain[::-1]]


def rrt_star_gamma(free: InflatedMap) -> float:
    """gamma for r_n = gamma (log n / n)^(1/3): 2 (1 + 1/d)^(1/d) (mu(X_free) / zeta_d)^(1/d),
    d = 3, with 10 % margin over the theoretical bound."""
    volume = free_volume_m3(free)
    unit_ball = 4.0 / 3.0 * math.pi
    # float ** float is typed Any (a negative base gives a complex); volume is >= 0.
    return float(1.1 * 2.0 * (4.0 / 3.0) ** (1.0 / 3.0) * (volume / unit_ball) ** (1.0 / 3.0))


def rrt_star(
    free: InflatedMap,
    start: np.ndarray,
    goal: np.ndarray,
    rng: np.random.Generator,
    *,
    max_iterations: int,
    step_m: float,
    goal_bias: float = 0.05,
    radius_m: float | None = None,
    informed: bool = True,
    time_budget_s: float | None = None,
    until_solution: bool = False,
    anytime: bool = False,
    initial_path: np.ndarray | None = None,
    path_bias: float = 0.0,
    path_sigma_m: float = 1.0,
    progress: Callable[[float], object] | None = None,
) -> RrtResult:
    """Grow an RRT* tree from start towards goal (both (3,) free points, map metres).

    Runs all max_iterations (RRT* keeps improving after the first solution) unless the
    straight segment start-goal is free, or time_budget_s runs out (checked every 256
    iterations). until_solution: with no solution after max_iterations, keep going until
    the first one or the time budget (without a budget: at most 50 x max_iterations).
    anytime: keep iterating past max_iterations until time_budget_s (the result then depends
    on the machine's speed). initial_path: a free path start..goal (the global guidance) put
    into the tree as its first solution, so informed sampling starts at once; path_bias of
    the samples are then drawn around it (a point at a uniform arc length, plus Gaussian
    noise of path_sigma_m). progress(fraction) is called between chunks.
    """
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    clock = time.perf_counter()
    tree = _TreeArrays(max_iterations + 2)
    tree.nodes[_START], tree.nodes[_GOAL] = start, goal
    tree.cost[_START] = 0.0
    state = np.array([2, -1], dtype=np.int64)  # node count, first-solution iteration
    heights, top, res, lo, hi = checker_arrays(free)
    c_min = float(np.linalg.norm(goal - start))
    frame = _spheroid_frame(start, goal)
    gamma = rrt_star_gamma(free)
    fixed_radius = float(radius_m) if radius_m else 0.0
    last_radius = np.zeros(1)

    direct = segment_free(heights, top, res, lo, hi, *start, *goal)
    guide = None
    if initial_path is not None and not direct:
        guide = np.asarray(initial_path, dtype=np.float64)
        _seed_tree(tree, densify(guide, step_m), state)
        guide_s = arc_length(guide)
    if direct:  # the straight line: nothing to search, nothing to improve
        tree.parent[_GOAL], tree.cost[_GOAL], tree.first_child[_START] = _START, c_min, _GOAL
        state[1] = 0
    if not direct:
        # Compile (or load from numba's cache) before the clock starts: the time budget is a
        # safety cap on search, and spending it on JIT would change the result of a seed.
        _grow(heights, top, res, lo, hi, tree.nodes, tree.parent, tree.cost, tree.first_child,
              tree.next_sibling, state, 0, np.empty(0), np.empty((0, 3)),
              np.empty((0, _BALL_TRIES, 3)), np.empty(0, dtype=np.bool_), goal_bias, informed,
              frame, c_min, step_m,
              fixed_radius, gamma, last_radius)
        clock = time.perf_counter()
    done = 0
    hard_cap = math.inf if time_budget_s is not None else 50 * max_iterations
    anytime = anytime and time_budget_s is not None
    budget_hit = False
    while not direct and (done < max_iterations or anytime
                          or (until_solution and state[1] < 0 and done < hard_cap)):
        k = _CHUNK if done >= max_iterations else min(_CHUNK, max_iterations - done)
        tree.reserve(int(state[0]) + k)
        u_goal = rng.random(k)
        box = lo + (hi - lo) * rng.random((k, 3))
        ball = _unit_ball(rng, k * _BALL_TRIES).reshape(k, _BALL_TRIES, 3)
        biased = np.zeros(k, dtype=np.bool_)
        if guide is not None and path_bias > 0:
            biased = rng.random(k) < path_bias
            along = point_at(guide, guide_s, rng.random(int(biased.sum())) * guide_s[-1])
            noise = rng.normal(0.0, path_sigma_m, along.shape)
            box[biased] = np.clip(along + noise, lo, hi)
        _grow(
            heights, top, res, lo, hi, tree.nodes, tree.parent, tree.cost, tree.first_child,
            tree.next_sibling, state, done, u_goal, box, ball, biased, goal_bias, informed,
            frame, c_min, step_m, fixed_radius, gamma, last_radius,
        )
        done += k
        if progress is not None:
            progress(min(done / max_iterations, 1.0))
        if tree.cost[_GOAL] <= c_min * (1.0 + 1e-9):
            break  # the straight line: nothing left to improve
        if time_budget_s is not None and time.perf_counter() - clock > time_budget_s:
            budget_hit = done < max_iterations or (until_solution and state[1] < 0)
            break

    n = int(state[0])
    stats = RrtStats(
        iterations=done,
        time_s=time.perf_counter() - clock,
        nodes=n,
        first_solution_iteration=None if state[1] < 0 else int(state[1]),
        budget_hit=budget_hit,
        radius_m=float(last_radius[0]) if last_radius[0] > 0 else float(fixed_radius or step_m),
    )
    result = RrtResult(None, math.inf, tree.nodes[:n].copy(), tree.parent[:n].copy(),
                       tree.cost[:n].copy(), stats)
    if not np.isfinite(tree.cost[_GOAL]):
        return result
    return replace(result, path=result.branch_to(_GOAL), length_m=float(tree.cost[_GOAL]))


def alternative_routes(
    tree: RrtResult, free: InflatedMap, count: int, reach_m: float, min_separation_m: float
) -> list[np.ndarray]:
    """Up to `count` tree routes to the goal, cheapest first, other than the best one.

    A route is the branch to a node within reach_m of the goal that sees the goal, then the
    goal. Routes are kept only if they stay at least min_separation_m away from every route
    already kept somewhere along their length (compared at 32 equal arc-length fractions),
    so they tend to be different ways around obstacles rather than copies.
    """
    if tree.path is None or count <= 0:  # no solution: no routes
        return []
    goal = tree.nodes[_GOAL]
    others = np.arange(2, len(tree.nodes))
    gap = np.linalg.norm(tree.nodes[others] - goal, axis=1)
    near = others[gap <= reach_m]
    if len(near) == 0:
        return []
    visible = free.segments_free(tree.nodes[near], np.repeat(goal[None], len(near), axis=0))
    near = near[visible]
    total = tree.costs[near] + np.linalg.norm(tree.nodes[near] - goal, axis=1)
    kept: list[np.ndarray] = [tree.path]
    signatures = [_signature(tree.path)]
    for node in near[np.argsort(total, kind="stable")]:
        route = np.vstack([tree.branch_to(int(node)), goal])
        sig = _signature(route)
        if all(np.max(np.linalg.norm(sig - other, axis=1)) >= min_separation_m
               for other in signatures):
            kept.append(route)
            signatures.append(sig)
            if len(kept) > count:
                break
    return kept[1:]


def _signature(route: np.ndarray) -> np.ndarray:
    s = arc_length(route)
    return point_at(route, s, np.linspace(0.0, s[-1], 32))


def _seed_tree(tree: _TreeArrays, path: np.ndarray, state: np.ndarray) -> None:
    """Put a free path start..goal into a fresh tree as a chain: its first solution."""
    interior = path[1:-1]
    k = len(interior)
    tree.reserve(2 + k)
    chain = np.arange(2, 2 + k)
    tree.nodes[chain] = interior
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    tree.cost[chain] = np.cumsum(lengths)[:-1]
    parents = np.concatenate([[_START], chain])  # parent of chain nodes, then of the goal
    for child, parent in zip(np.append(chain, _GOAL), parents, strict=True):
        tree.parent[child] = parent
        tree.next_sibling[child] = tree.first_child[parent]
        tree.first_child[parent] = child
    tree.cost[_GOAL] = float(lengths.sum())
    state[0] = 2 + k
    state[1] = 0


class _TreeArrays:
    """The tree's contiguous arrays, grown by doubling when iterations run past the plan."""

    def __init__(self, capacity: int) -> None:
        self.nodes = np.zeros((capacity, 3))
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.cost = np.full(capacity, np.inf)
        self.first_child = np.full(capacity, -1, dtype=np.int64)
        self.next_sibling = np.full(capacity, -1, dtype=np.int64)

    def reserve(self, needed: int) -> None:
        have = len(self.parent)
        if needed <= have:
            return
        extra = max(needed, 2 * have) - have
        self.nodes = np.concatenate([self.nodes, np.zeros((extra, 3))])
        for name, fill in (("parent", -1), ("cost", np.inf), ("first_child", -1),
                           ("next_sibling", -1)):
            old = getattr(self, name)
            setattr(self, name, np.concatenate([old, np.full(extra, fill, dtype=old.dtype)]))


def _unit_ball(rng: np.random.Generator, n: int) -> np.ndarray:
    direction = rng.standard_normal((n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    return direction * rng.random((n, 1)) ** (1.0 / 3.0)


def _spheroid_frame(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Rotation whose first column is the unit start->goal direction (informed sampling)."""
    axis = goal - start
    norm = np.linalg.norm(axis)
    a1 = axis / norm if norm > 1e-12 else np.array([1.0, 0.0, 0.0])
    helper = np.array([0.0, 0.0, 1.0]) if abs(a1[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a2 = np.cross(a1, helper)
    a2 /= np.linalg.norm(a2)
    return np.column_stack([a1, a2, np.cross(a1, a2)])


@njit(cache=True, nogil=True)
def _reattach(node: int | np.int64, new_parent: int | np.int64, parent: np.ndarray,
              first_child: np.ndarray, next_sibling: np.ndarray) -> None:
    old = parent[node]
    if old >= 0:
        if first_child[old] == node:
            first_child[old] = next_sibling[node]
        else:
            c = first_child[old]
            while next_sibling[c] != node:
                c = next_sibling[c]
            next_sibling[c] = next_sibling[node]
    parent[node] = new_parent
    next_sibling[node] = first_child[new_parent]
    first_child[new_parent] = node


@njit(cache=True, nogil=True)
def _shift_subtree(root: int | np.int64, delta: float, cost: np.ndarray, first_child: np.ndarray,
                   next_sibling: np.ndarray, stack: np.ndarray) -> None:
    """Add delta to the cost of every descendant of root (root itself already updated)."""
    top = 0
    c = first_child[root]
    while c >= 0:
        stack[top] = c
        top += 1
        c = next_sibling[c]
    while top > 0:
        top -= 1
        node = stack[top]
        cost[node] += delta
        c = first_child[node]
        while c >= 0:
            stack[top] = c
            top += 1
            c = next_sibling[c]


@njit(cache=True, nogil=True)
def _sort_indices(values: np.ndarray, count: int, order: np.ndarray,
                  scratch: np.ndarray) -> None:
    """order[:count]: the indices of values[:count], least first, ties in index order (a
    bottom-up merge sort: np.argsort would compile a quicksort, about a second cold)."""
    for k in range(count):
        order[k] = k
    width = 1
    src, dst = order, scratch
    in_order = True  # src is order
    while width < count:
        for left in range(0, count, 2 * width):
            mid, right = min(left + width, count), min(left + 2 * width, count)
            a, b = left, mid
            for k in range(left, right):
                if a < mid and (b >= right or values[src[a]] <= values[src[b]]):
                    dst[k] = src[a]
                    a += 1
                else:
                    dst[k] = src[b]
                    b += 1
        src, dst = dst, src
        in_order = not in_order
        width *= 2
    if not in_order:
        for k in range(count):
            order[k] = src[k]


@njit(cache=True, nogil=True)
def _grow(h: np.ndarray, top: np.ndarray, res: float, lo: np.ndarray, hi: np.ndarray,
          nodes: np.ndarray,
          parent: np.ndarray, cost: np.ndarray, first_child: np.ndarray,
          next_sibling: np.ndarray, state: np.ndarray, iteration0: int, u_goal: np.ndarray,
          box: np.ndarray, ball: np.ndarray, biased: np.ndarray, goal_bias: float,
          informed: bool, frame: np.ndarray, c_min: float, step: float, fixed_radius: float,
          gamma: float, last_radius: np.ndarray) -> None:
    start = nodes[0]
    goal = nodes[1]
    centre = np.empty(3)
    for d in range(3):
        centre[d] = 0.5 * (start[d] + goal[d])
    near_idx = np.empty(_MAX_NEIGHBOURS, dtype=np.int64)
    near_d = np.empty(_MAX_NEIGHBOURS)
    order_cost = np.empty(_MAX_NEIGHBOURS)
    order = np.empty(_MAX_NEIGHBOURS, dtype=np.int64)
    scratch = np.empty(_MAX_NEIGHBOURS, dtype=np.int64)
    stack = np.empty(nodes.shape[0], dtype=np.int64)
    sample = np.empty(3)
    new = np.empty(3)
    for it in range(u_goal.shape[0]):
        n = state[0]
        c_best = cost[1]
        # --- sample
        if u_goal[it] < goal_bias:
            for d in range(3):
                sample[d] = goal[d]
        elif biased[it]:
            for d in range(3):
                sample[d] = box[it, d]
        elif informed and np.isfinite(c_best):
            r1 = 0.5 * c_best
            r2 = 0.5 * math.sqrt(max(c_best * c_best - c_min * c_min, 0.0))
            found = False
            for t in range(ball.shape[1]):
                for d in range(3):
                    sample[d] = centre[d] + (frame[d, 0] * r1 * ball[it, t, 0]
                                             + frame[d, 1] * r2 * ball[it, t, 1]
                                             + frame[d, 2] * r2 * ball[it, t, 2])
                inside = True
                for d in range(3):
                    if sample[d] < lo[d] or sample[d] > hi[d]:
                        inside = False
                if inside:
                    found = True
                    break
            if not found:
                continue
        else:
            for d in range(3):
                sample[d] = box[it, d]
        # --- nearest (goal excluded: it is a leaf, never extended)
        best = -1
        best_d2 = np.inf
        for j in range(n):
            if j == 1:
                continue
            d2 = ((nodes[j, 0] - sample[0]) ** 2 + (nodes[j, 1] - sample[1]) ** 2
                  + (nodes[j, 2] - sample[2]) ** 2)
            if d2 < best_d2:
                best_d2 = d2
                best = j
        dist = math.sqrt(best_d2)
        if dist < 1e-9:
            continue
        scale = min(step, dist) / dist
        for d in range(3):
            new[d] = nodes[best, d] + (sample[d] - nodes[best, d]) * scale
        # --- neighbourhood
        if fixed_radius > 0.0:
            radius = fixed_radius
        else:
            m = n - 1.0  # tree nodes excluding the goal
            radius = min(step, gamma * (math.log(m + 1.0) / (m + 1.0)) ** (1.0 / 3.0))
        last_radius[0] = radius
        r2n = radius * radius
        count = 0
        has_nearest = False
        for j in range(n):
            if j == 1:
                continue
            d2 = ((nodes[j, 0] - new[0]) ** 2 + (nodes[j, 1] - new[1]) ** 2
                  + (nodes[j, 2] - new[2]) ** 2)
            if (d2 <= r2n or j == best) and count < _MAX_NEIGHBOURS:
                near_idx[count] = j
                near_d[count] = math.sqrt(d2)
                order_cost[count] = cost[j] + near_d[count]
                if j == best:
                    has_nearest = True
                count += 1
        if not has_nearest:  # neighbour buffer full before the nearest: keep it anyway
            near_idx[count - 1] = best
            near_d[count - 1] = math.sqrt(
                (nodes[best, 0] - new[0]) ** 2 + (nodes[best, 1] - new[1]) ** 2
                + (nodes[best, 2] - new[2]) ** 2)
            order_cost[count - 1] = cost[best] + near_d[count - 1]
        # --- choose parent: cheapest first, lazily collision-checked (usually the cheapest is
        # free: found by a scan; else all in order)
        first = 0
        for m in range(1, count):
            if order_cost[m] < order_cost[first]:
                first = m
        chosen = -1
        j = near_idx[first]
        if segment_free(h, top, res, lo, hi, nodes[j, 0], nodes[j, 1], nodes[j, 2],
                        new[0], new[1], new[2]):
            chosen = first
        else:
            _sort_indices(order_cost, count, order, scratch)
            for o in range(count):
                k = order[o]
                j = near_idx[k]
                if k != first and segment_free(h, top, res, lo, hi, nodes[j, 0],
                                               nodes[j, 1], nodes[j, 2], new[0], new[1],
                                               new[2]):
                    chosen = k
                    break
        if chosen < 0:
            continue
        q = n
        for d in range(3):
            nodes[q, d] = new[d]
        cost[q] = order_cost[chosen]
        parent[q] = -1
        first_child[q] = -1
        _reattach(q, near_idx[chosen], parent, first_child, next_sibling)
        state[0] = n + 1
        # --- rewire
        for k in range(count):
            j = near_idx[k]
            if k == chosen or j == 0:
                continue
            candidate = cost[q] + near_d[k]
            if candidate < cost[j] - 1e-9 and segment_free(
                    h, top, res, lo, hi, new[0], new[1], new[2], nodes[j, 0], nodes[j, 1],
                    nodes[j, 2]):
                delta = candidate - cost[j]
                cost[j] = candidate
                _reattach(j, q, parent, first_child, next_sibling)
                _shift_subtree(j, delta, cost, first_child, next_sibling, stack)
        # --- offer the goal
        dg = math.sqrt((goal[0] - new[0]) ** 2 + (goal[1] - new[1]) ** 2 + (goal[2] - new[2]) ** 2)
        if dg <= step and cost[q] + dg < cost[1] - 1e-9 and segment_free(
                h, top, res, lo, hi, new[0], new[1], new[2], goal[0], goal[1], goal[2]):
            cost[1] = cost[q] + dg
            _reattach(np.int64(1), q, parent, first_child, next_sibling)
            if state[1] < 0:
                state[1] = iteration0 + it
