"""Shared test helpers: small, generic, no fixtures with hidden behaviour."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
MISSIONS = REPO / "missions"


def write_png(path: Path, image: np.ndarray) -> Path:
    """Write a grey (rows, cols) or BGR (rows, cols, 3) uint8 image; return its path."""
    if not cv2.imwrite(str(path), np.asarray(image, dtype=np.uint8)):
        raise OSError(f"could not write {path}")
    return path


def run_cli(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run `python -m gcs_planner ARGS` in a fresh interpreter, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "gcs_planner", *args],
        capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def broker(tmp_path: Path):
    """A real Mosquitto on a free loopback port, killed at the end of the test."""
    from mqtt_broker import Mosquitto

    server = Mosquitto(tmp_path)
    server.start()
    yield server
    server.kill()
