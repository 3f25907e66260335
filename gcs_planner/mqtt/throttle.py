"""The telemetry rate limit as a pure rule on an injected clock: the caller passes the time."""

from __future__ import annotations

import math
from typing import Generic, TypeVar

T = TypeVar("T")

EARLY_S = 1e-6
"""A value is due this much before its time: event loops run timers up to their clock's
resolution early, and a wait of a few ulps would not move a virtual clock at all."""


class LatestThrottle(Generic[T]):
    """At most one value per 1 / rate_hz; the latest offered value wins, never a backlog.

    `offer` replaces the pending value (not None); `take(now_s)` hands it over once a period
    has passed since the last one taken (the first one at once), else returns None;
    `wait_s(now_s)` says how long until then (None: nothing pending). Times are seconds of
    whichever one clock the caller uses.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self._pending: T | None = None
        self._next_s = -math.inf

    def offer(self, value: T) -> None:
        self._pending = value

    def wait_s(self, now_s: float) -> float | None:
        if self._pending is None:
            return None
        wait = self._next_s - now_s
        return wait if wait > EARLY_S else 0.0

    def take(self, now_s: float) -> T | None:
        if self.wait_s(now_s) != 0.0:
            return None  # nothing pending, or not yet
        value, self._pending = self._pending, None
        self._next_s = now_s + self.period_s
        return value
