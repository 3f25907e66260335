"""Import every module of the product, and the tools its tests use, once, so that Python
caches their bytecode in the venv.

uv, unlike pip, does not byte-compile at install, and where PYTHONDONTWRITEBYTECODE is set
(as on our CI machines) every later process would compile numpy, scipy, numba and the rest
from source again: about 4 s per process. Importing what we use costs about that once;
byte-compiling all of site-packages would cost 25 s. `make setup` runs this with
PYTHONDONTWRITEBYTECODE unset.

It then plans env1 and flies a few compiled helpers once, so numba writes its cache of the
planner's compiled loops (`cache=True`, beside their sources): without it every fresh process
compiled them again, 13 s of CPU, in each test worker of a fresh clone's first run.
"""
import importlib
import pkgutil
from pathlib import Path

import gcs_planner
import sitl_stub

for package in (gcs_planner, sitl_stub):
    for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if not module.name.endswith("__main__"):
            importlib.import_module(module.name)

import hypothesis  # noqa: E402,F401  the test tools
import matplotlib.pyplot  # noqa: E402,F401
import numpy as np  # noqa: E402
import paho.mqtt.client  # noqa: E402,F401
import pytest  # noqa: E402,F401

from gcs_planner.core.geometry import closest_point_on_polyline  # noqa: E402
from gcs_planner.mission import load_mission  # noqa: E402
from gcs_planner.plan.pipeline import plan_path  # noqa: E402
from gcs_planner.plan.return_altitude import line_max_heights  # noqa: E402
from gcs_planner.plan.world import load_world  # noqa: E402

# numba's cache: what a plan and a flight's return altitude compile (one signature each).
world = load_world(load_mission(Path(__file__).resolve().parents[1] / "missions" / "env1.yaml"))
plan = plan_path(world, np.asarray(world.mission.start), np.asarray(world.mission.goal))
closest_point_on_polyline(plan.waypoints, plan.waypoints[:2] + 1.0)
line_max_heights(world.free, plan.waypoints[:, :2], plan.waypoints[0, :2])
