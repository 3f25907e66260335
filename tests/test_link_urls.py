"""Link URL parsing: every scheme, MAVSDK's old aliases, one-line errors on malformed input."""

from __future__ import annotations

import pytest

from gcs_planner.errors import LinkError
from gcs_planner.link.urls import LinkUrl, parse_url


@pytest.mark.parametrize(
    "url, expected",
    [
        ("udpin://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14550", LinkUrl("udpout", "127.0.0.1", 14550)),
        ("tcpout://127.0.0.1:5760", LinkUrl("tcpout", "127.0.0.1", 5760)),
        ("tcpin://0.0.0.0:5760", LinkUrl("tcpin", "0.0.0.0", 5760)),
        ("udpin://:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("udp://:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("tcp://localhost:5760", LinkUrl("tcpout", "localhost", 5760)),
        ("udpin://127.0.0.1:0", LinkUrl("udpin", "127.0.0.1", 0)),
        ("udpout://[::1]:14550", LinkUrl("udpout", "::1", 14550)),
        ("serial:///dev/ttyUSB0:57600", LinkUrl("serial", "/dev/ttyUSB0", 57600)),
        ("SERIAL:///dev/ttyACM0:115200", LinkUrl("serial", "/dev/ttyACM0", 115200)),
    ],
)
def test_parses(url: str, expected: LinkUrl) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    "url",
    [
        "udpin://0.0.0.0:14540",
        "tcpout://127.0.0.1:5760",
        "serial:///dev/ttyUSB0:57600",
        "udpout://[::1]:14550",
    ],
)
def test_str_round_trips(url: str) -> None:
    assert parse_url(str(parse_url(url))) == parse_url(url)
    assert str(parse_url(url)) == url


@pytest.mark.parametrize(
    "url, fragment",
    [
        ("127.0.0.1:14540", "expected udpin://"),
        ("http://127.0.0.1:80", "unknown scheme 'http'"),
        ("udpin://127.0.0.1", "expected udpin://"),
        ("udpin://127.0.0.1:port", "expected udpin://"),
        ("udpin://127.0.0.1:70000", "out of range"),
        ("udpout://:14550", "needs a host"),
        ("tcpout://127.0.0.1:0", "out of range"),
        ("serial:///dev/ttyUSB0", "serial:///dev/DEVICE:BAUD"),
        ("serial:///dev/ttyUSB0:0", "serial:///dev/DEVICE:BAUD"),
        ("", "expected udpin://"),
    ],
)
def test_malformed_urls_raise_one_line_link_errors(url: str, fragment: str) -> None:
    with pytest.raises(LinkError) as info:
        parse_url(url)
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message
    assert info.value.exit_code == 4


def test_listening_schemes() -> None:
    assert parse_url("udpin://0.0.0.0:1").listens and parse_url("tcpin://0.0.0.0:1").listens
    assert not parse_url("udpout://h:1").listens and not parse_url("tcpout://h:1").listens
