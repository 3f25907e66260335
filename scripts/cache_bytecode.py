"""Import every module of the product, and the tools its tests use, once, so that Python
caches their bytecode in the venv.

uv, unlike pip, does not byte-compile at install, and where PYTHONDONTWRITEBYTECODE is set
(as on our CI machines) every later process would compile numpy, scipy, numba and the rest
from source again: about 4 s per process. Importing what we use costs about that once;
byte-compiling all of site-packages would cost 25 s. `make setup` runs this with
PYTHONDONTWRITEBYTECODE unset.
"""
import importlib
import pkgutil

import gcs_planner
import sitl_stub

for package in (gcs_planner, sitl_stub):
    for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if not module.name.endswith("__main__"):
            importlib.import_module(module.name)

import hypothesis  # noqa: E402,F401  the test tools
import matplotlib.pyplot  # noqa: E402,F401
import paho.mqtt.client  # noqa: E402,F401
import pytest  # noqa: E402,F401
