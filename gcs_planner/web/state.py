"""What the live view knows about each vehicle, fed by ground-channel messages (status, plan,
telemetry: the MQTT payloads, see gcs_planner/mqtt/__init__.py) from any thread.

Feeds call `LiveState.feed(vehicle, kind, payload)`; the server reads JSON views of it and
waits on `changed` (an asyncio.Event of the server's loop) to push updates.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

import numpy as np

from ..core.geometry import closest_point_on_polyline

TRAIL_STEP_M = 0.5
"""A telemetry position joins the trail once this far from its last point: a trail of metres,
not of samples (the sequencer publishes every position update, up to hundreds a second)."""
TRAIL_MAX_POINTS = 20_000
FEED_KINDS = ("status", "plan", "telemetry")


@dataclass(frozen=True)
class MapImage:
    """A top-view PNG and the map-frame rectangle it covers: [x_min, x_max, y_min, y_max] m."""

    png: bytes
    extent_m: tuple[float, float, float, float]


@dataclass
class VehicleView:
    id: str
    status: dict[str, Any] = field(default_factory=dict)
    plan: dict[str, Any] | None = None
    plan_version: int = 0
    telemetry: dict[str, Any] | None = None
    trail: deque[tuple[float, float, float]] = field(
        default_factory=lambda: deque(maxlen=TRAIL_MAX_POINTS))
    waypoints: np.ndarray | None = None
    """The plan's path as an (N, 3) array, for the cross-track distance."""
    zones: list[dict[str, Any]] = field(default_factory=list)
    """The plan's keep-out zones as the page draws them (_zones_of)."""
    updated: float = 0.0

    @property
    def position(self) -> list[float] | None:
        local = (self.telemetry or {}).get("local")
        if not isinstance(local, Mapping):
            return None
        try:
            xyz = [float(local[k]) for k in ("x_m", "y_m", "z_m")]
        except (KeyError, TypeError, ValueError):
            return None
        return xyz if all(math.isfinite(v) for v in xyz) else None

    def cross_track_m(self) -> float | None:
        """Distance from the vehicle to the closest point of the planned path."""
        position = self.position
        if position is None or self.waypoints is None or len(self.waypoints) < 2:
            return None
        closest = closest_point_on_polyline(self.waypoints, np.asarray(position))
        return round(float(closest.distance_m[0]), 3)


MAX_ZONES = 100
"""Zones of one plan the view shows at most (a plan comes from any publisher on the broker)."""


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _zones_of(value: object) -> list[dict[str, Any]]:
    """The plan's keep-out zones as the page draws them: id, polygon [[x, y], ...] map metres
    (a circle's is the polygon around it: plan.zones.Zone.to_json_dict), floor_m and ceiling_m
    (null: unlimited). A zone that is not of that form is left out."""
    if not isinstance(value, list):
        return []
    zones = []
    for zone in value[:MAX_ZONES]:
        if not isinstance(zone, Mapping) or not isinstance(zone.get("id"), str):
            continue
        try:
            polygon = np.asarray(zone.get("polygon"), dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if polygon.ndim != 2 or polygon.shape[0] < 3 or polygon.shape[1] != 2 \
                or not np.isfinite(polygon).all():
            continue
        floor = _number(zone.get("floor_m"))
        zones.append({"id": zone["id"][:64], "polygon": polygon.tolist(),
                      "floor_m": 0.0 if floor is None else floor,
                      "ceiling_m": _number(zone.get("ceiling_m"))})
    return zones


def _path_of(value: object) -> np.ndarray | None:
    """An (N >= 2, 3) finite array from a JSON path, or None for anything else."""
    try:
        path = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != 3 or not np.isfinite(path).all():
        return None
    return path


class LiveState:
    """Every vehicle heard from, by id. Thread-safe: feed() may be called from any thread."""

    def __init__(self) -> None:
        self._vehicles: dict[str, VehicleView] = {}
        self._maps: dict[str | None, MapImage] = {}
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self.changed = asyncio.Event()
        """Set on every change; the server clears it when it has pushed the update."""

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Called on the server's loop: feeds from other threads wake it through `loop`."""
        self._loop, self._loop_thread = loop, threading.get_ident()

    def set_map(self, image: MapImage, vehicle: str | None = None) -> None:
        """The map shown under `vehicle`, or under every vehicle without one (None)."""
        with self._lock:
            self._maps[vehicle] = image
        self._notify()

    def map_of(self, vehicle: str) -> MapImage | None:
        with self._lock:
            return self._maps.get(vehicle, self._maps.get(None))

    def feed(self, vehicle: str, kind: str, payload: Mapping[str, Any]) -> None:
        """One ground-channel message: kind "status", "plan" or "telemetry"."""
        if kind not in FEED_KINDS or not isinstance(payload, Mapping):
            return
        with self._lock:
            view = self._vehicles.get(vehicle)
            if view is None:
                view = self._vehicles[vehicle] = VehicleView(vehicle)
            view.updated = time.time()
            if kind == "status":
                view.status = dict(payload)
            elif kind == "plan":
                view.plan = dict(payload)
                view.plan_version += 1
                view.waypoints = _path_of(payload.get("waypoints"))
                view.zones = _zones_of(payload.get("zones"))
            else:
                view.telemetry = dict(payload)
                position = view.position
                if position is not None and (
                        not view.trail
                        or math.dist(view.trail[-1], position) >= TRAIL_STEP_M):
                    x, y, z = position  # x_m, y_m, z_m
                    view.trail.append((round(x, 2), round(y, 2), round(z, 2)))
        self._notify()

    def _notify(self) -> None:
        loop = self._loop
        if loop is None or threading.get_ident() == self._loop_thread:
            self.changed.set()
            return
        try:
            loop.call_soon_threadsafe(self.changed.set)
        except RuntimeError:
            pass  # the server's loop has closed: nobody is left to tell

    def vehicle_ids(self) -> list[str]:
        with self._lock:
            return sorted(self._vehicles)

    def summary(self, vehicle: str) -> dict[str, Any] | None:
        """What changes often: phase, position, cross-track, battery (no plan, no trail)."""
        with self._lock:
            view = self._vehicles.get(vehicle)
            if view is None:
                return None
            telemetry = view.telemetry or {}
            image = self._maps.get(vehicle, self._maps.get(None))
            battery = telemetry.get("battery")
            return {
                "id": view.id,
                "phase": view.status.get("phase"),
                "progress": view.status.get("progress"),
                "error": view.status.get("error"),
                "position": view.position,
                "velocity": telemetry.get("velocity"),
                "yaw_deg": telemetry.get("yaw_deg"),
                "mode": telemetry.get("mode"),
                "armed": telemetry.get("armed"),
                "battery": dict(battery) if isinstance(battery, Mapping) else None,
                "cross_track_m": view.cross_track_m(),
                "plan_version": view.plan_version,
                "trail_points": len(view.trail),
                "map": None if image is None else {
                    "url": f"/api/vehicles/{quote(view.id, safe='')}/map.png",
                    "extent_m": list(image.extent_m)},
                "updated": view.updated,
            }

    def vehicle(self, vehicle: str) -> dict[str, Any] | None:
        """The summary plus the plan (waypoints, candidates, chosen, length, the keep-out zones
        it was planned around) and the trail."""
        summary = self.summary(vehicle)
        if summary is None:
            return None
        with self._lock:
            view = self._vehicles[vehicle]
            plan = view.plan
            summary["plan"] = None if plan is None else {
                "waypoints": plan.get("waypoints"),
                "candidates": [{"name": c.get("name"), "length_m": c.get("length_m"),
                                "path": c.get("path")}
                               for c in plan.get("candidates") or [] if isinstance(c, Mapping)],
                "chosen": plan.get("chosen"),
                "length_m": plan.get("length_m"),
                "zones": list(view.zones),
            }
            summary["trail"] = [list(p) for p in view.trail]
        return summary

    def vehicles(self) -> list[dict[str, Any]]:
        return [v for v in (self.vehicle(i) for i in self.vehicle_ids()) if v is not None]
