"""Broker URLs and topic names (standard library only: the mission model validates with it)."""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import unquote, urlsplit

DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is and how to log in; `display` never shows the password."""

    host: str
    port: int
    tls: bool
    username: str | None = None
    password: str | None = None

    @property
    def display(self) -> str:
        scheme = "mqtts" if self.tls else "mqtt"
        user = f"{self.username}@" if self.username else ""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{scheme}://{user}{host}:{self.port}"


def parse_broker_url(url: str) -> BrokerAddress:
    """`mqtt://[user[:password]@]host[:port]` (1883) or `mqtts://...` (TLS, 8883), else ValueError.

    Error messages never repeat the URL: it may hold a password.
    """
    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError:
        raise ValueError("port must be a number in 1..65535") from None
    if parts.scheme not in DEFAULT_PORTS:
        raise ValueError("expected mqtt://host[:port] or mqtts://host[:port]")
    if not parts.hostname:
        raise ValueError("no broker host")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError("a broker URL has no path, query or fragment")
    if port == 0:
        raise ValueError("port must be a number in 1..65535")
    return BrokerAddress(
        host=parts.hostname,
        port=port or DEFAULT_PORTS[parts.scheme],
        tls=parts.scheme == "mqtts",
        username=unquote(parts.username) if parts.username is not None else None,
        password=unquote(parts.password) if parts.password is not None else None,
    )


def check_topic_levels(value: str, *, several: bool) -> str:
    """A topic fragment we publish under: no wildcards or empty levels; one level unless several."""
    if any(c in value for c in "+#\0"):
        raise ValueError(f"{value!r}: MQTT wildcards (+ #) and NUL are not allowed in topic names")
    if not several and "/" in value:
        raise ValueError(f"{value!r}: must be a single topic level (no '/')")
    if value and "" in value.split("/"):
        raise ValueError(f"{value!r}: empty topic level (leading, trailing or double '/')")
    return value


@dataclass(frozen=True)
class Topics:
    """PREFIX/VEHICLE/{telemetry,status,plan,command}."""

    telemetry: str
    status: str
    plan: str
    command: str

    @classmethod
    def of(cls, prefix: str, vehicle: str) -> Topics:
        base = f"{prefix}/{vehicle}" if prefix else vehicle
        return cls(f"{base}/telemetry", f"{base}/status", f"{base}/plan", f"{base}/command")
