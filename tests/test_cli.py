"""The CLI as a user runs it: `python -m gcs_planner check|map`, exit codes, stderr lines."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import MISSIONS, run_cli, write_png

GOOD = "map: {image: city.png}\nstart: [5, 5, 10]\ngoal: [70, 40, 10]\n"


@pytest.fixture
def city(tmp_path):
    """An 80 x 50 m map with one 60 m block over x 30..49, y 10..29."""
    image = np.full((50, 80), 255, np.uint8)
    image[50 - 30:50 - 10, 30:50] = 0
    write_png(tmp_path / "city.png", image)
    return tmp_path


BAD_MISSIONS = {
    "missing image": (GOOD.replace("city.png", "nowhere.png"), "map.image: image not found"),
    "image not an image": (GOOD.replace("city.png", "junk.png"), "map.image: not a readable image"),
    "wrong type": (GOOD.replace("{image: city.png}", "{image: city.png, resolution_m: fine}"),
                   "map.resolution_m: Input should be a valid number"),
    "unknown key": (GOOD + "vehicle: {clearence_m: 2}\n", "vehicle.clearence_m: unknown key"),
    "start inside a building": (GOOD.replace("[5, 5, 10]", "[40, 20, 30]"),
                                "start (40, 20, 30) is inside an obstacle"),
    "goal outside the map": (GOOD.replace("[70, 40, 10]", "[70, 60, 10]"),
                             "goal (70, 60, 10) is outside the map"),
    "not YAML": ("map: {image: city.png\nstart: [5, 5, 10]\n", "not valid YAML at line"),
}


@pytest.mark.parametrize("case", BAD_MISSIONS, ids=str)
def test_bad_mission_is_one_line_and_exit_2(city, case):
    text, field = BAD_MISSIONS[case]
    (city / "junk.png").write_text("not an image")
    (city / "m.yaml").write_text(text)
    result = run_cli("check", "--mission", str(city / "m.yaml"))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"gcs-planner check: error: {city / 'm.yaml'}: ")
    assert field in lines[0]
    assert result.stdout == ""


def test_missing_mission_file_is_exit_2(tmp_path):
    result = run_cli("check", "--mission", str(tmp_path / "absent.yaml"))
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"gcs-planner check: error: {tmp_path / 'absent.yaml'}: cannot read mission file "
        "(No such file or directory)"
    ]


def test_good_mission_checks_ok(city):
    (city / "m.yaml").write_text(GOOD)
    result = run_cli("check", "--mission", str(city / "m.yaml"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"{city / 'm.yaml'}: ok: 80 x 50 cells at 1 m")
    assert result.stderr == ""


@pytest.mark.parametrize("path", sorted(MISSIONS.glob("env*.yaml")), ids=lambda p: p.stem)
def test_check_passes_every_shipped_mission(path):
    result = run_cli("check", "--mission", str(path))
    assert result.returncode == 0, result.stderr
    assert ": ok: 700 x 450 cells" in result.stdout


@pytest.mark.parametrize("three_d, width, height", [(True, (1200, 1800), (450, 750)),
                                                     (False, (600, 1100), (400, 750))])
def test_map_writes_a_png(tmp_path, three_d, width, height):
    out = tmp_path / "sub" / "map.png"
    args = ["map", "--mission", str(MISSIONS / "env4.yaml"), "--out", str(out)]
    result = run_cli(*args, *([] if three_d else ["--no-3d"]))
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(out))
    assert image is not None and out.stat().st_size > 20_000
    rows, cols = image.shape[:2]
    assert width[0] <= cols <= width[1] and height[0] <= rows <= height[1]
    # Coloured by height: many distinct colours, not a blank canvas.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50


def test_map_of_a_bad_mission_is_exit_2(city):
    (city / "m.yaml").write_text(GOOD + "bogus: 1\n")
    result = run_cli("map", "--mission", str(city / "m.yaml"), "--out", str(city / "x.png"))
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1
    assert "bogus: unknown key" in result.stderr and not (city / "x.png").exists()


def test_map_to_an_unwritable_place_is_exit_1(city, tmp_path):
    (city / "m.yaml").write_text(GOOD)
    (tmp_path / "file").write_text("")
    result = run_cli("map", "--mission", str(city / "m.yaml"), "--out", str(tmp_path / "file" / "x.png"))
    assert result.returncode == 1 and len(result.stderr.splitlines()) == 1
    assert "cannot write figure" in result.stderr


def _bad_command_lines(city):
    mission = str(city / "m.yaml")
    return {
        "plan --out is the mission": (["plan", "-m", mission, "--out", mission],
                                      "--out", "would overwrite the mission file"),
        "map --out is the map image": (["map", "-m", mission, "--out", str(city / "city.png")],
                                       "--out", "would overwrite the map image"),
        "plan --plot is --out": (["plan", "-m", mission, "--plot", str(city / "x.png"), "--out",
                                  str(city / "x.png")], None, "one would overwrite the other"),
        "map --out without a suffix": (["map", "-m", mission, "--out", str(city / "foo")], "foo",
                                       "a figure needs a suffix"),
        "fly --report is a file": (["fly", "-m", mission, "--report", mission], "--report",
                                   "exists and is not a directory"),
        "negative seed": (["plan", "-m", mission, "--seed", "-1"], "--seed",
                          "expected a non-negative integer"),
        "bad --connect URL": (["fly", "-m", mission, "--connect", "http://x"], "link.url",
                              "unknown scheme 'http'"),
        "speedup nan": (["fly", "-m", mission, "--speedup", "nan"], "--speedup",
                        "expected a positive number"),
        "speedup inf": (["fly", "-m", mission, "--speedup", "inf"], "--speedup",
                        "expected a positive number"),
    }


@pytest.mark.parametrize("case", list(_bad_command_lines(Path("/x"))), ids=str)
def test_bad_command_line_is_refused_up_front_and_loses_nothing(city, case):
    """Refused in one line with exit 2 before anything is planned, flown or written; the
    files the run would have overwritten are untouched."""
    (city / "m.yaml").write_text(GOOD)
    args, where, why = _bad_command_lines(city)[case]
    before = {p.name: p.read_bytes() for p in city.iterdir()}
    result = run_cli(*args, timeout_s=60)
    assert result.returncode == 2, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert why in last and (where is None or where in last), last
    assert "Traceback" not in result.stderr
    assert {p.name: p.read_bytes() for p in city.iterdir()} == before


def test_force_writes_over_an_input(city):
    (city / "m.yaml").write_text(GOOD)
    result = run_cli("map", "-m", str(city / "m.yaml"), "--no-3d", "--out",
                     str(city / "city.png"), "--force", timeout_s=60)
    assert result.returncode == 0, result.stderr
