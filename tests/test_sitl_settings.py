"""The stub's settings as a value: the command line and `SitlSettings` say the same thing both
ways (a child process is started from `argv_of`, an in-process stub from the value itself)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from sitl_stub import SitlSettings
from sitl_stub.cli import add_arguments, argv_of, settings_from_args
from sitl_stub.world import SitlError

EVERY_FIELD = SitlSettings(
    urls=("udpout://127.0.0.1:14550", "tcpin://127.0.0.1:0"), flavor="ardupilot",
    home=(-35.363261, 149.16523, 584.0), mission=Path("missions/env2.yaml"), spawn=(12.5, -0.0),
    speedup=7.25, seed=42, loss=0.125, duplicate=0.0625, reorder=0.03125, latency_ms=17.5,
    wind=(2.5, 1e-3, 0.1), gust_m_s=1.5, log=Path("/tmp/state.csv"), log_hz=10.0,
    physics_hz=250.0, system_id=3, estimator_delay_s=0.08, gcs_loss="land",
    offboard_loss="disarm", params={"RTL_ALT": 3000.0, "WPNAV_SPEED": -1.0},
    signing_key_file=Path("key.bin"), battery_wh=55.5,
    link_outages=((40.0, 10.0, False), (80.5, 2.25, True)))


def parse(argv: list[str]) -> SitlSettings:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return settings_from_args(parser.parse_args(argv))


@pytest.mark.parametrize("settings", [SitlSettings(), EVERY_FIELD,
                                      SitlSettings(speedup=1 / 3, wind=(1 / 3, -2.0, 0.0))],
                         ids=["defaults", "every-field", "negative-and-inexact"])
def test_settings_come_back_from_their_command_line(settings: SitlSettings) -> None:
    assert parse(argv_of(settings)) == settings


def test_defaults_are_the_command_lines() -> None:
    assert parse([]) == SitlSettings()
    assert argv_of(SitlSettings()) == []


def test_bad_values_are_one_line_errors_as_on_the_command_line() -> None:
    with pytest.raises(SitlError, match=r"^--loss 2(\.0)?: expected a probability 0\.\.1$"):
        SitlSettings(loss=2.0)
    with pytest.raises(SitlError, match=r"^--wind -1,90,0: expected SPEED,FROM_DEG\[,TURB\]"):
        SitlSettings(wind=(-1.0, 90.0, 0.0))
    with pytest.raises(SitlError, match=r"^--wind 8,90,-1: expected SPEED,FROM_DEG"):
        SitlSettings(wind=(8.0, 90.0, -1.0))
    with pytest.raises(SitlError, match=r"^--gust -0\.5: expected a number >= 0$"):
        SitlSettings(gust_m_s=-0.5)
    with pytest.raises(SystemExit):
        parse(["--wind", "8"])  # a speed without its bearing
    with pytest.raises(SitlError, match="needs at least one --mavlink URL"):
        argv_of(SitlSettings(urls=()))
