"""The ground channel: where a flight's status, plan and telemetry go and its commands come
from. `MqttBridge` is one (a broker); `LocalChannel` keeps them in this process (a live view
without a broker, the virtual-time tests)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from ..mqtt.protocol import Command


class GroundChannel(Protocol):
    commands: asyncio.Queue[Command]
    """Typed commands (Abort, Pause, Resume, Goto) in arrival order."""

    def publish_status(self, phase: str, progress: float | None,
                       error: str | None = None) -> None: ...

    def acknowledge(self, command: str | None, accepted: bool, detail: str) -> None:
        """Answer a command: carried out (what it does) or refused (why)."""

    def publish_plan(self, plan: Mapping[str, Any]) -> None: ...

    def publish_telemetry(self, sample: Mapping[str, Any]) -> None: ...


class LocalChannel:
    """A GroundChannel in memory: the latest telemetry, every status and plan, and `on_publish`
    listeners called with (kind, value) on each (kind: "status", "ack", "plan", "telemetry")."""

    def __init__(self) -> None:
        self.commands: asyncio.Queue[Command] = asyncio.Queue()
        self.statuses: list[dict[str, Any]] = []
        self.acks: list[dict[str, Any]] = []
        self.plans: list[dict[str, Any]] = []
        self.telemetry: dict[str, Any] | None = None
        self.telemetry_count = 0
        self.on_publish: list[Callable[[str, Mapping[str, Any]], None]] = []

    def _publish(self, kind: str, value: Mapping[str, Any]) -> None:
        for listener in list(self.on_publish):
            listener(kind, value)

    def publish_status(self, phase: str, progress: float | None,
                       error: str | None = None) -> None:
        status = {"phase": phase, "progress": progress, "error": error}
        self.statuses.append(status)
        self._publish("status", status)

    def acknowledge(self, command: str | None, accepted: bool, detail: str) -> None:
        ack = {"command": command, "accepted": accepted, "detail": detail}
        self.acks.append(ack)
        self._publish("ack", ack)

    def publish_plan(self, plan: Mapping[str, Any]) -> None:
        self.plans.append(dict(plan))
        self._publish("plan", plan)

    def publish_telemetry(self, sample: Mapping[str, Any]) -> None:
        self.telemetry = dict(sample)
        self.telemetry_count += 1
        self._publish("telemetry", sample)


class TeeChannel:
    """A GroundChannel publishing to several: commands come from the first (the MQTT bridge),
    every status, plan and telemetry sample goes to all (the bridge and a live view's
    LocalChannel)."""

    def __init__(self, primary: GroundChannel, *mirrors: GroundChannel) -> None:
        self.commands: asyncio.Queue[Command] = primary.commands
        self.channels: tuple[GroundChannel, ...] = (primary, *mirrors)

    def publish_status(self, phase: str, progress: float | None,
                       error: str | None = None) -> None:
        for channel in self.channels:
            channel.publish_status(phase, progress, error)

    def acknowledge(self, command: str | None, accepted: bool, detail: str) -> None:
        for channel in self.channels:
            channel.acknowledge(command, accepted, detail)

    def publish_plan(self, plan: Mapping[str, Any]) -> None:
        for channel in self.channels:
            channel.publish_plan(plan)

    def publish_telemetry(self, sample: Mapping[str, Any]) -> None:
        for channel in self.channels:
            channel.publish_telemetry(sample)
