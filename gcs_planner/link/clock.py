"""Time for the link: one `VehicleClock` per connection, and a virtual-time event loop.

Every duration the MAVLink protocols speak of (command and mission timeouts, retry pacing,
heartbeat and setpoint periods, phase budgets) is in *vehicle seconds*: a simulator run
`--speedup S` times faster than wall time counts its failsafes on its own clock, so a ground
station must scale its waits by 1/S. `VehicleClock` is the one place that does the division;
everything reads time from the running event loop (never `time.monotonic`), so the same code
runs on a real vehicle (S = 1), a sped-up SITL (S > 1) and the virtual loop of the tests.

The rule, type-checked: durations the vehicle counts are `VehicleSeconds`, the loop's times,
deadlines and waits are `LoopSeconds`, and only `VehicleClock` turns one into the other.

`VirtualTimeLoop` is an asyncio loop whose clock only moves when every task is waiting: then
it jumps to the next timer instead of sleeping. A ground station and the stub's autopilot in
one process, joined by in-memory transports, fly a whole mission in a few seconds of CPU,
deterministically. Real sockets do not mix with it (their I/O is polled, not waited for).
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Awaitable, Callable
from typing import Any, NewType, TypeVar

T = TypeVar("T")

LoopSeconds = NewType("LoopSeconds", float)
"""A time or a duration on the running event loop's clock (what asyncio waits in)."""
VehicleSeconds = NewType("VehicleSeconds", float)
"""A duration on the vehicle's clock (what MAVLink timeouts, periods and budgets are)."""

REPLY_FLOOR_S = LoopSeconds(0.2)
"""Loop seconds: the shortest wait for a reply (an ack, a mission request), however fast the
vehicle's clock runs; a busy loop or machine must not look like loss."""
PERIOD_FLOOR_S = LoopSeconds(0.002)
"""Loop seconds: the shortest period of anything we send periodically (heartbeats, setpoints,
retries), so a very high speedup does not turn a stream into a busy loop."""


class VehicleClock:
    """The vehicle's time seen from the event loop: vehicle seconds = loop seconds x speedup."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not (speedup > 0 and speedup < float("inf")):
            raise ValueError(f"speedup must be a positive number, got {speedup}")
        self.speedup = float(speedup)

    def loop_s(self, vehicle_s: VehicleSeconds,
               floor_s: LoopSeconds = LoopSeconds(0.0)) -> LoopSeconds:
        """Loop seconds for a duration in vehicle seconds, not below floor_s (loop seconds: a
        reply timeout must not shrink below what a busy machine needs to answer)."""
        return LoopSeconds(max(vehicle_s / self.speedup, floor_s))

    def vehicle_s(self, loop_s: LoopSeconds) -> VehicleSeconds:
        """Vehicle seconds for a duration in loop seconds (an age of something received)."""
        return VehicleSeconds(loop_s * self.speedup)

    @staticmethod
    def is_virtual() -> bool:
        """True on a VirtualTimeLoop: nothing moves while a task computes, so blocking the
        loop (planning inline) costs no vehicle time."""
        return isinstance(asyncio.get_running_loop(), VirtualTimeLoop)

    @staticmethod
    def now() -> LoopSeconds:
        """The running loop's time (loop seconds): the base of every deadline."""
        return LoopSeconds(asyncio.get_running_loop().time())

    def deadline(self, vehicle_s: VehicleSeconds,
                 floor_s: LoopSeconds = LoopSeconds(0.0)) -> LoopSeconds:
        """Loop time at which `vehicle_s` vehicle seconds from now will have passed."""
        return LoopSeconds(self.now() + self.loop_s(vehicle_s, floor_s))

    @staticmethod
    def left(deadline: LoopSeconds) -> LoopSeconds:
        """Loop seconds until a deadline (negative once it passed)."""
        return LoopSeconds(deadline - asyncio.get_running_loop().time())

    async def sleep(self, vehicle_s: VehicleSeconds,
                    floor_s: LoopSeconds = LoopSeconds(0.0)) -> None:
        await asyncio.sleep(self.loop_s(vehicle_s, floor_s))


class _VirtualSelector(selectors.DefaultSelector):
    """Never blocks while a timer is pending: polls, then advances the loop's virtual clock
    by the time asyncio would have slept."""

    def __init__(self) -> None:
        super().__init__()
        self.advance: Callable[[float], None] = lambda _s: None

    def select(self, timeout: float | None = None) -> list[Any]:
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer at all: only another thread can wake us
            return super().select(None)
        self.advance(timeout)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time (see the module docstring); starts at t = 0."""

    def __init__(self) -> None:
        selector = _VirtualSelector()
        super().__init__(selector)
        self._virtual_now = 0.0
        selector.advance = self._advance

    def time(self) -> float:
        return self._virtual_now

    def _advance(self, seconds: float) -> None:
        self._virtual_now += seconds


def run_virtual(main: Awaitable[T] | Callable[[], Awaitable[T]]) -> T:
    """Run a coroutine to completion on a fresh VirtualTimeLoop."""
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(main() if callable(main) else main)  # type: ignore[arg-type]


__all__ = ["PERIOD_FLOOR_S", "REPLY_FLOOR_S", "LoopSeconds", "VehicleClock", "VehicleSeconds",
           "VirtualTimeLoop", "run_virtual"]
