"""Parameter micro-service over a flavor's small, real parameter set."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .flavors import Flavor, ParamSpec
from .world import SitlError

Send = Callable[[Any, Any], None]
"""send(message, destination): destination is an origin (one peer) or None (every link)."""


class ParamStore:
    """Values by name; PARAM_REQUEST_LIST / _READ / PARAM_SET answered with PARAM_VALUE."""

    def __init__(self, flavor: Flavor, overrides: dict[str, float] | None = None) -> None:
        self.flavor = flavor
        self.specs: dict[str, ParamSpec] = {p.name: p for p in flavor.params}
        self._order = [p.name for p in flavor.params]
        self.values: dict[str, float] = {p.name: p.default for p in flavor.params}
        for name, value in (overrides or {}).items():
            if not self.set(name, value):
                raise SitlError(f"parameter {name}: unknown for {flavor.name} or out of range")

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def set(self, name: str, value: float) -> bool:
        """Set if known and in range (integers are rounded); False otherwise."""
        spec = self.specs.get(name)
        if spec is None or not math.isfinite(value):
            return False
        if spec.integer:
            value = float(round(value))
        if not spec.minimum <= value <= spec.maximum:
            return False
        self.values[name] = value
        return True

    def _value_message(self, mav: mavlink.MAVLink, name: str) -> Any:
        spec = self.specs[name]
        return mav.param_value_encode(
            name.encode(), self.flavor.encode_param(spec, self.values[name]), spec.mav_type,
            len(self._order), self._order.index(name))

    def handle(self, msg: Any, origin: Any, mav: mavlink.MAVLink, send: Send) -> list[str]:
        """Answer a parameter message; returns the names that changed (for the autopilot)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self._order:
                send(self._value_message(mav, name), origin)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id
            if msg.param_index >= 0:
                name = self._order[msg.param_index] if msg.param_index < len(self._order) else ""
            if name in self.specs:
                send(self._value_message(mav, name), origin)
            # Unknown names get no answer, as on the real autopilots.
        elif kind == "PARAM_SET":
            name = msg.param_id
            spec = self.specs.get(name)
            if spec is None:
                return []
            old = self.values[name]
            self.set(name, self.flavor.decode_param(spec, msg.param_value, msg.param_type))
            # The echo goes to every link, with the old value when the new one was refused.
            send(self._value_message(mav, name), None)
            return [name] if self.values[name] != old else []
        return []
