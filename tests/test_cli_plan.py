"""`gcs-planner plan` as a user runs it: a mission file and its image on disk, outputs
written, one summary line on stdout, one-line errors with the documented exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import run_cli
from helpers.plan_maps import blocks, enclosed, mission_file
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_planner.cli import main
from gcs_planner.link import ARDUPILOT, PX4
from gcs_planner.mission import load_mission
from gcs_planner.plan.export import write_mission_files
from gcs_planner.plan.pipeline import plan_path
from gcs_planner.plan.world import load_world


def test_plan_writes_every_output_and_one_summary_line(tmp_path, capsys) -> None:
    mission = mission_file(tmp_path, blocks(7), "[3, 45, 8]", "[136, 45, 20]")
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
    commands = [loader.wp(i).command for i in range(loader.load(str(out / "plan.waypoints")))]
    # Home, takeoff, speed changes and one waypoint per leg, land at the goal.
    assert commands[1] == mavlink.MAV_CMD_NAV_TAKEOFF and commands[-1] == mavlink.MAV_CMD_NAV_LAND
    assert commands.count(mavlink.MAV_CMD_NAV_WAYPOINT) == len(data["mission_waypoints"])


@pytest.mark.parametrize(("extra", "option", "flavor", "mode"), [
    ("", [], PX4, "offboard"),
    ("link: {flavor: ardupilot}", [], ARDUPILOT, "offboard"),
    ("link: {flavor: ardupilot}", ["--flavor", "px4"], PX4, "offboard"),
    ("link: {mode: mission}", [], PX4, "mission"),
    ("", ["--mode", "mission", "--flavor", "ardupilot"], ARDUPILOT, "mission"),
    ("link: {mode: mission}", ["--mode", "offboard"], PX4, "offboard"),
], ids=["default", "link-flavor", "flavor-option", "link-mode", "mode-option", "mode-over-link"])
def test_mission_files_are_those_of_the_flavor_and_mode_asked(tmp_path, capsys, extra, option,
                                                              flavor, mode) -> None:
    """What the files hold is tested against what fly uploads in test_export_flown.py; here,
    that the command asks for the flavor and the mode it is told."""
    path = mission_file(tmp_path, blocks(7), "[3, 45, 8]", "[136, 80, 12]", extra)
    qgc, wpl = tmp_path / "out.plan", tmp_path / "out.waypoints"
    assert main(["plan", "-m", path, "--qgc", str(qgc), "--wpl", str(wpl), "--seed", "1",
                 *option]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"mission: {mode} plan,")
    assert ("an offboard plan" in err) == (mode == "offboard")
    world = load_world(load_mission(path).with_overrides(link={"mode": mode}))
    mission = world.mission
    plan = plan_path(world, np.asarray(mission.start), np.asarray(mission.goal), seed=1)
    write_mission_files(world, plan, flavor, qgc=tmp_path / "expected.plan",
                        wpl=tmp_path / "expected.waypoints")
    assert qgc.read_text() == (tmp_path / "expected.plan").read_text()
    assert wpl.read_text() == (tmp_path / "expected.waypoints").read_text()


def test_same_seed_same_plan_file(tmp_path, capsys) -> None:
    mission = mission_file(tmp_path, blocks(8), "[3, 45, 8]", "[136, 45, 8]")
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
    mission = mission_file(tmp_path, enclosed(), start, goal)
    assert main(["plan", "--mission", mission, "--out", str(tmp_path / "p.json")]) == code
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1
    assert message in captured.err and "Traceback" not in captured.err
    assert not (tmp_path / "p.json").exists()


def test_fresh_interpreter_exit_codes(tmp_path) -> None:
    mission = mission_file(tmp_path, enclosed(), "[5, 20, 10]", "[45, 20, 10]")
    unreachable = run_cli("plan", "--mission", mission)
    assert unreachable.returncode == 3, unreachable.stderr
    assert unreachable.stderr.strip().splitlines()[-1].startswith("gcs-planner plan: error:")
    missing = run_cli("plan", "--mission", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    fine = mission_file(tmp_path, blocks(9), "[3, 45, 8]", "[136, 45, 8]")
    ok = run_cli("plan", "--mission", fine)
    assert ok.returncode == 0, ok.stderr
    assert len(ok.stdout.strip().splitlines()) == 1
