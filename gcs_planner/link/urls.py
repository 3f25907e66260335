"""MAVSDK-style link URLs: udpin://, udpout://, tcpin://, tcpout://, serial://."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from ..errors import LinkError

Scheme = Literal["udpin", "udpout", "tcpin", "tcpout", "serial", "memory"]
"""memory: an in-process transport (tests, simulation); never parsed from a URL."""

# MAVSDK's older spellings: udp://:14540 listened, tcp://host:port connected.
_ALIASES = {"udp": "udpin", "tcp": "tcpout"}
_HOST_PORT = re.compile(r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[^:\[\]/]*)):(?P<port>\d{1,5})$")
_DEVICE_BAUD = re.compile(r"^(?P<device>.+):(?P<baud>\d+)$")
_EXPECTED = (
    "expected udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT or "
    "serial:///dev/DEVICE:BAUD"
)


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link address; for serial links `host` is the device path and `port` the baud."""

    scheme: Scheme
    host: str
    port: int

    @property
    def listens(self) -> bool:
        """True for udpin/tcpin: we bind and wait for the peer."""
        return self.scheme in ("udpin", "tcpin")

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.host}:{self.port}"
        if self.scheme == "memory":
            return f"memory://{self.host}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL; a malformed one raises a one-line LinkError."""
    if not isinstance(url, str) or "://" not in url:
        raise LinkError(f"bad link URL {url!r}: {_EXPECTED}")
    scheme, rest = url.split("://", 1)
    scheme = _ALIASES.get(scheme.lower(), scheme.lower())
    if scheme == "serial":
        match = _DEVICE_BAUD.match(rest)
        if not match or int(match["baud"]) <= 0:
            raise LinkError(f"bad link URL {url!r}: expected serial:///dev/DEVICE:BAUD")
        return LinkUrl("serial", match["device"], int(match["baud"]))
    if scheme not in ("udpin", "udpout", "tcpin", "tcpout"):
        raise LinkError(f"bad link URL {url!r}: unknown scheme {scheme!r}; {_EXPECTED}")
    match = _HOST_PORT.match(rest)
    if not match:
        raise LinkError(f"bad link URL {url!r}: {_EXPECTED}")
    host = match["v6"] or match["host"] or ""
    port = int(match["port"])
    listens = scheme in ("udpin", "tcpin")
    if not host:
        if not listens:
            raise LinkError(f"bad link URL {url!r}: {scheme} needs a host to send to")
        host = "0.0.0.0"
    if port > 65535 or (port == 0 and not listens):
        raise LinkError(f"bad link URL {url!r}: port {port} out of range")
    return LinkUrl(scheme, host, port)  # type: ignore[arg-type]  # scheme: one checked above
