"""OMPL on the planner's own validity checker, compiled: the one OMPL harness of the benches
(bench/hard_maps_bench.py, bench/plan_bench.py).

The OMPL 2.0 bindings (nanobind) accept only Python callables or Python subclasses as state
and motion validators, and the wheel ships no headers, so a C++ checker cannot be plugged in
without recompiling OMPL. The fairest reachable setup keeps the Python crossing to one thin
call per check into compiled code: a numba `cfunc` of the very cell-traversal kernel our
verifier uses (`heightmap.segment_free_kernel`), called through ctypes with pre-built
pointer arguments, as the motion validator (exact, so OMPL needs no discretisation
resolution) and, on a zero-length motion, as the state validator.
CompiledChecker.call_cost_us measures the per-call cost of that crossing.

    ompl = Ompl(world); length = ompl.solve("BITstar", start, goal, seconds)
"""

from __future__ import annotations

import ctypes
import math
import time

import numpy as np
from numba import carray, cfunc, types

from gcs_planner.core.checker import checker_arrays
from gcs_planner.core.heightmap import segment_free_kernel
from gcs_planner.core.shortcut import path_length
from gcs_planner.plan.world import World

OMPL_PLANNERS = ("RRTstar", "InformedRRTstar", "BITstar", "RRTConnect")


_SIGNATURE = types.boolean(types.CPointer(types.float32), types.intp, types.intp,
                           types.CPointer(types.float32), types.intp, types.intp,
                           types.CPointer(types.float64), types.float64, types.float64,
                           types.float64, types.float64, types.float64, types.float64)


@cfunc(_SIGNATURE, cache=True, nopython=True)
def _segment_cfunc(h_ptr, rows, cols, top_ptr, top_rows, top_cols, box_ptr, ax, ay, az, bx, by,
                   bz):
    h = carray(h_ptr, (rows, cols))
    top = carray(top_ptr, (top_rows, top_cols))
    box = carray(box_ptr, (7,))
    return segment_free_kernel(h, top, box[0], box[1:4], box[4:7], ax, ay, az, bx, by, bz)


_CALL = ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.POINTER(ctypes.c_float), ctypes.c_ssize_t,
                         ctypes.c_ssize_t, ctypes.POINTER(ctypes.c_float), ctypes.c_ssize_t,
                         ctypes.c_ssize_t, ctypes.POINTER(ctypes.c_double), *[ctypes.c_double] * 6)


class CompiledChecker:
    """segment_free over one inflated map as a ctypes call into a numba cfunc."""

    def __init__(self, world: World) -> None:
        h, top, res, lo, hi = checker_arrays(world.free)
        self.h = np.ascontiguousarray(h, dtype=np.float32)
        self.top = np.ascontiguousarray(top, dtype=np.float32)
        self.box = np.concatenate([[res], lo, hi]).astype(np.float64)
        self.fn = _CALL(_segment_cfunc.address)
        self.args = (self.h.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), self.h.shape[0],
                     self.h.shape[1], self.top.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
                     self.top.shape[0], self.top.shape[1],
                     self.box.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))

    def segment(self, ax, ay, az, bx, by, bz) -> bool:
        return self.fn(*self.args, ax, ay, az, bx, by, bz)

    def call_cost_us(self, world: World) -> float:
        p = world.free.sample_free(np.random.default_rng(0), 2000)
        clock = time.perf_counter()
        for a, b in zip(p[:-1], p[1:], strict=True):
            self.segment(*a, *b)
        return (time.perf_counter() - clock) / (len(p) - 1) * 1e6


class Ompl:
    def __init__(self, world: World) -> None:
        from ompl import base as ob
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_ERROR)
        self.ob, self.free = ob, world.free
        checker = CompiledChecker(world)
        self.checker = checker
        space = ob.RealVectorStateSpace(3)
        bounds = ob.RealVectorBounds(3)
        for d in range(3):
            bounds.setLow(d, float(world.free.lo[d]))
            bounds.setHigh(d, float(world.free.hi[d]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        segment = checker.segment

        class Motion(ob.MotionValidator):
            def checkMotion(self, a, b) -> bool:
                return segment(a[0], a[1], a[2], b[0], b[1], b[2])

        si.setStateValidityChecker(lambda s: segment(s[0], s[1], s[2], s[0], s[1], s[2]))
        self._motion = Motion(si)  # the bindings do not own Python subclasses
        si.setMotionValidator(self._motion)
        si.setup()
        self.space, self.si = space, si

    def solve(self, name: str, start, goal, seconds: float) -> float:
        """Length of the exact solution after `seconds` (RRTConnect's after simplifyMax);
        inf when there is none. Every returned path is verified."""
        from ompl import geometric as og

        ob = self.ob
        pdef = ob.ProblemDefinition(self.si)
        a, b = self.space.allocState(), self.space.allocState()
        for d in range(3):
            a[d], b[d] = float(start[d]), float(goal[d])
        pdef.setStartAndGoalStates(a, b)
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(self.si))
        planner = getattr(og, name)(self.si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        planner.solve(seconds)
        if not pdef.hasExactSolution():
            return math.inf
        path = pdef.getSolutionPath()
        if name == "RRTConnect":
            og.PathSimplifier(self.si).simplifyMax(path)
        points = np.array([[path.getState(k)[d] for d in range(3)]
                           for k in range(path.getStateCount())])
        assert self.free.path_free(points), f"OMPL {name} returned an invalid path"
        return path_length(points)
