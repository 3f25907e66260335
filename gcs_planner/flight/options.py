"""What `fly` is told besides the mission: where the vehicle is and how to fly it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sitl_stub import SitlSettings

from ..plan.pipeline import PlanResult


@dataclass(frozen=True)
class FlyOptions:
    """What the CLI adds to the mission: where the vehicle is and how to fly it."""

    connect: str | None = None
    """MAVSDK-style URL of the vehicle; None starts the built-in SITL stub."""
    speedup: float = 1.0
    """The vehicle's clock runs this many times faster than wall time (a SITL's --speedup);
    the built-in SITL is started so."""
    report_dir: Path | None = None
    seed: int | None = None
    sitl: SitlSettings | None = None
    """Built-in SITL only: its settings (faults, wind, spawn, log, outages, ...); the flavor,
    mission file and signing key file are the mission's, the speedup and seed these options'."""
    plan: PlanResult | None = None
    """Fly this verified plan instead of planning (e.g. one GA candidate after another)."""
    in_process: bool = False
    """Built-in SITL only: run the stub in this process over an in-memory link instead of a
    child process over UDP (on a VirtualTimeLoop the whole flight runs on virtual time)."""
