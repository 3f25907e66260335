"""The real survey files of ../shared/maps (or $GCS_MAPS_DIR): a test that needs one skips,
saying why, where it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from . import REPO

MAPS_DIR = Path(os.environ.get("GCS_MAPS_DIR", REPO.parent / "shared" / "maps"))


def real_map(name: str) -> Path:
    """The path of a real file (helsinki.osm.pbf, delft_ahn3_1.laz, delft.json,
    pysheds_dem.tif, warsaw_small.las), or skip the test."""
    path = MAPS_DIR / name
    if not path.is_file():
        pytest.skip(f"real map {name} not found in {MAPS_DIR} (set GCS_MAPS_DIR)")
    return path
