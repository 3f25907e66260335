"""`gcs-planner plan` as a user runs it: a mission file and its image on disk, outputs
written, one summary line on stdout, one-line errors with the documented exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli, write_png
from plan_maps import WALL_M, blocks, enclosed
from pymavlink import mavwp

from gcs_planner.cli import main

MAX_HEIGHT_M = WALL_M


def _mission(tmp_path, heights, start, goal, extra: str = "") -> str:
    grey = np.round(255 * (1 - np.asarray(heights) / MAX_HEIGHT_M)).astype(np.uint8)
    write_png(tmp_path / "map.png", grey)
    text = f"""
map:
  image: map.png
  resolution_m: 1.0
  max_height_m: {MAX_HEIGHT_M}
  ceiling_m: 40
vehicle:
  clearance_m: 2.0
start: {start}
goal: {goal}
planner:
  max_iterations: 1500
  time_budget_s: 0.3
ga:
  population: 16
  generations: 15
{extra}"""
    path = tmp_path / "mission.yaml"
    path.write_text(text)
    return str(path)


def test_plan_writes_every_output_and_one_summary_line(tmp_path, capsys) -> None:
    mission = _mission(tmp_path, blocks(7), "[3, 45, 8]", "[136, 45, 20]")
    out = tmp_path / "out"
    code = main(["plan", "--mission", mission, "--out", str(out / "plan.json"),
                 "--plot", str(out / "plan.png"), "--qgc", str(out / "plan.plan"),
                 "--wpl", str(out / "plan.waypoints"), "--seed", "3"])
    captured = capsys.readouterr()
    assert code == 0
    lines = captured.out.strip().splitlines()
    assert len(lines) == 1 and "m path" in lines[0] and "seed 3" in lines[0]
    data = json.loads((out / "plan.json").read_text())
    assert data["seed"] == 3 and data["waypoints"][0] == [3, 45, 8]
    assert data["waypoints"][-1] == [136, 45, 20]
    assert f"{data['length_m']:.1f} m path" in lines[0]
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "plan.plan").read_text())["fileType"] == "Plan"
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(out / "plan.waypoints")) == len(data["mission_waypoints"]) + 1


def test_same_seed_same_plan_file(tmp_path, capsys) -> None:
    mission = _mission(tmp_path, blocks(8), "[3, 45, 8]", "[136, 45, 8]")
    files = []
    for name in ("a.json", "b.json"):
        assert main(["plan", "-m", mission, "--out", str(tmp_path / name), "--seed", "11"]) == 0
        files.append(json.loads((tmp_path / name).read_text()))
    assert files[0]["waypoints"] == files[1]["waypoints"]
    assert files[0]["candidates"] == files[1]["candidates"]
    capsys.readouterr()


@pytest.mark.parametrize("start, goal, code, message", [
    ("[5, 20, 10]", "[45, 20, 10]", 3, "enclosed"),
    ("[36, 20, 10]", "[5, 20, 10]", 2, "inside an obstacle"),
    ("vehicle", "[5, 20, 10]", 2, "start is 'vehicle'"),
    ("[5, 20, 10]", "[45, 20, 39.5]", 2, "flyable altitudes"),
], ids=["enclosed-goal", "start-in-wall", "start-vehicle", "goal-above-ceiling"])
def test_errors_are_one_line_with_their_exit_code(tmp_path, capsys, start, goal, code,
                                                  message) -> None:
    mission = _mission(tmp_path, enclosed(), start, goal)
    assert main(["plan", "--mission", mission, "--out", str(tmp_path / "p.json")]) == code
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1
    assert message in captured.err and "Traceback" not in captured.err
    assert not (tmp_path / "p.json").exists()


def test_fresh_interpreter_exit_codes(tmp_path) -> None:
    mission = _mission(tmp_path, enclosed(), "[5, 20, 10]", "[45, 20, 10]")
    unreachable = run_cli("plan", "--mission", mission)
    assert unreachable.returncode == 3, unreachable.stderr
    assert unreachable.stderr.strip().splitlines()[-1].startswith("gcs-planner plan: error:")
    missing = run_cli("plan", "--mission", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    fine = _mission(tmp_path, blocks(9), "[3, 45, 8]", "[136, 45, 8]")
    ok = run_cli("plan", "--mission", fine)
    assert ok.returncode == 0, ok.stderr
    assert len(ok.stdout.strip().splitlines()) == 1
