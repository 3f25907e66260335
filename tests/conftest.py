"""Fixtures shared by the tests: small, generic, no hidden behaviour. Helpers (functions,
classes) live in tests/helpers/."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def broker(tmp_path: Path):
    """A real Mosquitto on a free loopback port, killed at the end of the test."""
    from helpers.mqtt_broker import Mosquitto

    server = Mosquitto(tmp_path)
    server.start()
    yield server
    server.kill()
