"""Genetic optimisation of via-point sequences (thesis 3.1.3, PseudoCode2, made sound).

An individual is a path start..goal; its genes are the interior via points (start and goal
never move). Its cost, to minimise, is the objective's (core.objective: length, flight time
or energy) plus collision_penalty per segment that fails the clearance check.

The population is seeded from several routes (the guidance's routes through different
homotopy classes, the RRT* path, their shortcuts), so crossover can join the head of one
route to the tail of another.

Generation loop: elitist copy of the best `elite` individuals; then parents are drawn by
roulette wheel (thesis eq. 10, P_k = f_k / sum f, on the windowed fitness f = c_max - c +
0.1 (c_max - c_min), a standard scaling for minimisation) or by tournament; crossover
("evolution": one cut at a common fraction of each parent's arc length) with probability
crossover_rate, else a copy ("natural reproduction"); then with probability mutation_rate
one mutation: Gaussian moves of one to three via points, insertion of a point near a segment
midpoint, or deletion of a via point.

Every individual carries the operator that produced it: crossover makes "evolution",
mutation of a copy makes "mutation", an unchanged copy keeps its parent's label (the
initial population is "reproduction"). The best collision-free individual ever seen under
each label is that operator's best; `hall_of_fame` keeps the best distinct collision-free
individuals ever seen, whatever made them, for the planner to sort into routes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .heightmap import InflatedMap
from .objective import CostModel, cost_model

__all__ = ["OPERATORS", "GaParams", "GaResult", "evolve", "path_costs"]

OPERATORS = ("mutation", "evolution", "reproduction")
_MUTATION, _EVOLUTION, _REPRODUCTION = range(3)


@dataclass(frozen=True)
class GaParams:
    population: int = 40
    generations: int = 60
    crossover_rate: float = 0.8
    mutation_rate: float = 0.3
    mutation_sigma_m: float = 4.0
    selection: str = "roulette"
    tournament_size: int = 3
    elite: int = 2
    collision_penalty: float = 1000.0
    cost: CostModel = cost_model("length", 8.0, 3.0, 2.0)
    hall_of_fame: int = 12


@dataclass(frozen=True, eq=False)
class GaResult:
    """candidates: operator name -> (path (K, 3) start..goal, cost). best_cost per generation.
    hall_of_fame: (path, cost, operator name) of the best distinct collision-free individuals
    ever seen, cheapest first."""

    candidates: dict[str, tuple[np.ndarray, float]]
    best_cost: np.ndarray
    evaluations: int
    hall_of_fame: list[tuple[np.ndarray, float, str]]


def path_costs(
    paths: list[np.ndarray], free: InflatedMap, params: GaParams
) -> tuple[np.ndarray, np.ndarray]:
    """Cost of each full path (start..goal) and its number of colliding segments, batched."""
    counts = np.array([len(p) - 1 for p in paths])
    a = np.concatenate([p[:-1] for p in paths])
    b = np.concatenate([p[1:] for p in paths])
    blocked = ~free.segments_free(a, b)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    per_seg = params.cost.costs(a, b) + params.collision_penalty * blocked
    return np.add.reduceat(per_seg, starts), np.add.reduceat(blocked.astype(np.int64), starts)


class _Population:
    """Full paths (start..goal) with their labels and costs."""

    def __init__(self, paths: list[np.ndarray], labels: list[int]) -> None:
        self.paths = paths
        self.labels = labels
        self.cost = np.empty(0)
        self.collisions = np.empty(0, dtype=np.int64)


def evolve(
    free: InflatedMap,
    seeds: list[np.ndarray],
    rng: np.random.Generator,
    params: GaParams = GaParams(),
) -> GaResult:
    """Run the GA from seed paths (each (K, 3) start..goal and collision-free).

    The population starts with the seeds themselves and fills up with Gaussian
    perturbations of them (the "perturbations" of the RRT* path). Returns the three
    operators' best collision-free individuals; an operator that never produced one falls
    back to the best seed. The seeds are "reproduction" individuals, so that candidate is
    never costlier than the best seed.
    """
    lo, hi = free.lo, free.hi
    seeds = [np.asarray(s, dtype=np.float64) for s in seeds]
    paths = [s.copy() for s in seeds]
    while len(paths) < params.population:
        base = seeds[len(paths) % len(seeds)].copy()
        noise = rng.normal(0.0, params.mutation_sigma_m, base[1:-1].shape)
        base[1:-1] = np.clip(base[1:-1] + noise, lo, hi)
        paths.append(base)
    pop = _Population(paths[: params.population], [_REPRODUCTION] * params.population)
    evaluations = _evaluate(pop, free, params)

    best: dict[int, tuple[float, np.ndarray]] = {}
    fame: dict[bytes, tuple[float, np.ndarray, int]] = {}
    seed_cost, _ = path_costs(seeds, free, params)
    best_seed = int(np.argmin(seed_cost))
    _record(best, fame, pop, params.hall_of_fame)
    history = [float(pop.cost.min())]
    for _ in range(params.generations):
        pop = _next_generation(pop, rng, params, lo, hi)
        evaluations += _evaluate(pop, free, params)
        _record(best, fame, pop, params.hall_of_fame)
        history.append(float(pop.cost.min()))

    fallback = (float(seed_cost[best_seed]), seeds[best_seed])
    candidates = {}
    for label, name in enumerate(OPERATORS):
        cost, path = best.get(label, fallback)
        candidates[name] = (path.copy(), cost)
    ranked = sorted(fame.values(), key=lambda entry: entry[0])
    hall = [(path, cost, OPERATORS[label]) for cost, path, label in ranked]
    return GaResult(candidates, np.asarray(history), evaluations, hall)


def _evaluate(pop: _Population, free: InflatedMap, params: GaParams) -> int:
    pop.cost, pop.collisions = path_costs(pop.paths, free, params)
    return len(pop.paths)


def _record(best: dict[int, tuple[float, np.ndarray]],
            fame: dict[bytes, tuple[float, np.ndarray, int]], pop: _Population,
            fame_size: int) -> None:
    for i in np.argsort(pop.cost, kind="stable"):
        if pop.collisions[i]:
            continue
        label = pop.labels[i]
        cost = float(pop.cost[i])
        if label not in best or cost < best[label][0]:
            best[label] = (cost, pop.paths[i].copy())
        key = pop.paths[i].tobytes()
        if key not in fame and (len(fame) < fame_size
                                or cost < max(entry[0] for entry in fame.values())):
            fame[key] = (cost, pop.paths[i].copy(), label)
            if len(fame) > fame_size:
                del fame[max(fame, key=lambda k: fame[k][0])]


def _selection_cdf(cost: np.ndarray) -> np.ndarray:
    """Cumulative roulette-wheel probabilities on the windowed fitness."""
    spread = cost.max() - cost.min()
    fitness = cost.max() - cost + 0.1 * spread + 1e-12
    cdf = np.cumsum(fitness)
    probabilities: np.ndarray = cdf / cdf[-1]
    return probabilities


def _pick(pop: _Population, rng: np.random.Generator, params: GaParams,
          cdf: np.ndarray) -> int:
    if params.selection == "tournament":
        entrants = rng.integers(0, len(pop.paths), params.tournament_size)
        return int(entrants[np.argmin(pop.cost[entrants])])
    return min(int(np.searchsorted(cdf, rng.random(), side="right")), len(cdf) - 1)


def _next_generation(pop: _Population, rng: np.random.Generator, params: GaParams,
                     lo: np.ndarray, hi: np.ndarray) -> _Population:
    order = np.argsort(pop.cost, kind="stable")
    paths = [pop.paths[i].copy() for i in order[: params.elite]]
    labels = [pop.labels[i] for i in order[: params.elite]]
    cdf = _selection_cdf(pop.cost)
    fractions = _fractions(pop.paths)

    while len(paths) < params.population:
        first = _pick(pop, rng, params, cdf)
        if rng.random() < params.crossover_rate:
            second = _pick(pop, rng, params, cdf)
            cut = rng.uniform(0.2, 0.8)
            child = np.concatenate([pop.paths[first][fractions[first] < cut],
                                    pop.paths[second][fractions[second] >= cut]])
            label = _EVOLUTION
        else:
            child = pop.paths[first].copy()
            label = pop.labels[first]
        if rng.random() < params.mutation_rate:
            child = _mutate(child, rng, params.mutation_sigma_m, lo, hi)
            if label != _EVOLUTION:
                label = _MUTATION
        paths.append(child)
        labels.append(label)
    return _Population(paths, labels)


def _fractions(paths: list[np.ndarray]) -> list[np.ndarray]:
    """Arc-length fraction (0..1) of each vertex of each full path, in one batch: crossover
    cuts both parents at one fraction, keeping the first's head and the second's tail."""
    counts = np.array([len(p) for p in paths])
    ends = np.cumsum(counts)
    starts = ends - counts
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(np.concatenate(paths), axis=0), axis=1)])
    step[starts] = 0.0  # no step across two paths
    s = np.cumsum(step)
    out = []
    for a, b in zip(starts, ends, strict=True):
        span = s[b - 1] - s[a]
        out.append((s[a:b] - s[a]) / span if span > 0 else np.linspace(0.0, 1.0, b - a))
    return out


def _mutate(path: np.ndarray, rng: np.random.Generator, sigma: float, lo: np.ndarray,
            hi: np.ndarray) -> np.ndarray:
    interior = len(path) - 2
    kind = int(rng.integers(0, 3)) if interior else 1
    if kind == 0:  # Gaussian move of one to three consecutive via points
        count = min(int(rng.integers(1, 4)), interior)
        first = 1 + int(rng.integers(0, interior - count + 1))
        path = path.copy()
        moved = path[first : first + count] + rng.normal(0.0, sigma, (count, 3))
        path[first : first + count] = np.clip(moved, lo, hi)
        return path
    if kind == 1:  # insertion near the midpoint of a random segment
        at = int(rng.integers(0, len(path) - 1))
        point = np.clip(0.5 * (path[at] + path[at + 1]) + rng.normal(0.0, sigma, 3), lo, hi)
        return np.insert(path, at + 1, point, axis=0)
    return np.delete(path, 1 + int(rng.integers(0, interior)), axis=0)  # deletion
