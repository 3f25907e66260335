"""Fuzzing with a fixed seed (derandomized hypothesis, no example database): mission YAML into
the loader and `gcs-planner check`, MQTT command payloads into the parser and the bridge's
command path. Always a valid result or the one-line error, never a traceback or a hang.
bench/fuzz_mission_bench.py runs the same strategies for longer, with random seeds."""

from __future__ import annotations

import dataclasses
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from helpers import write_png
from helpers.fuzz_inputs import (
    check_cli,
    check_command,
    check_loader,
    command_payloads,
    mission_texts,
)
from hypothesis import HealthCheck, given, settings

from gcs_planner.mission.model import MqttSettings
from gcs_planner.mqtt import MqttBridge


def fixed(examples: int) -> settings:
    """A fixed seed and no example database: the same cases on every run and machine."""
    return settings(derandomize=True, database=None, deadline=timedelta(seconds=5),
                    max_examples=examples,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fuzz")
    write_png(path / "map.png", np.pad(np.full((20, 28), 255, np.uint8), 2))  # a walled yard
    return path


def test_fuzzed_missions_load_or_fail_in_one_line(folder: Path) -> None:
    @fixed(200)
    @given(mission_texts(folder / "map.png"))
    def load(text: str) -> None:
        path = folder / "loader.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        check_loader(path)

    load()


def test_fuzzed_missions_pass_check_or_exit_2_in_one_line(folder: Path) -> None:
    @fixed(60)
    @given(mission_texts(folder / "map.png"))
    def check(text: str) -> None:
        path = folder / "check.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        check_cli(path)

    check()


def test_fuzzed_commands_parse_or_are_refused_in_one_line() -> None:
    @fixed(700)
    @given(command_payloads())
    def parse(payload: bytes) -> None:
        check_command(payload)

    parse()


def test_fuzzed_commands_through_the_bridge_queue_only_well_formed_ones() -> None:
    bridge = MqttBridge(MqttSettings(vehicle="fuzz"))  # never entered: no connection needed

    @fixed(300)
    @given(command_payloads())
    def accept(payload: bytes) -> None:
        expected = check_command(payload) if payload else None
        before = bridge.commands.qsize()
        bridge._accept_command(payload, retained=False)
        ack = bridge.status["ack"]
        if expected is None:
            assert bridge.commands.qsize() == before  # no effect
            if payload:  # refused on the status topic, with the reason
                assert ack is not None and not ack["accepted"] and ack["detail"], payload
        else:
            assert bridge.commands.get_nowait() == expected
            assert ack is None  # the flight answers a command it takes, not the bridge
        bridge.acknowledge(None, True, "")  # a fresh answer for the next example
        bridge._status = dataclasses.replace(bridge._status, ack=None)

    accept()
