"""The CLI as a user runs it: `python -m gcs_planner check|map`, exit codes, stderr lines.

Each command's exit codes and one-line errors are checked in a fresh interpreter (`run_cli`)
at least once; the many variations of a case run `main` in this process (`run_main`), which
reports the same exit code, stdout and stderr without starting an interpreter each."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import MISSIONS, run_cli, run_main, write_png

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


FRESH_BAD_MISSIONS = {"image not an image"}
"""Run in a fresh interpreter: what OpenCV would print itself (to fd 2, past sys.stderr)
shows there only."""


@pytest.mark.parametrize("case", BAD_MISSIONS, ids=str)
def test_bad_mission_is_one_line_and_exit_2(city, case):
    text, field = BAD_MISSIONS[case]
    (city / "junk.png").write_text("not an image")
    (city / "m.yaml").write_text(text)
    run = run_cli if case in FRESH_BAD_MISSIONS else run_main
    result = run("check", "--mission", str(city / "m.yaml"))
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
    result = run_main("check", "--mission", str(path))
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
    result = run_main("map", "--mission", str(city / "m.yaml"), "--out", str(city / "x.png"))
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1
    assert "bogus: unknown key" in result.stderr and not (city / "x.png").exists()


def test_map_to_an_unwritable_place_is_exit_1(city, tmp_path):
    (city / "m.yaml").write_text(GOOD)
    (tmp_path / "file").write_text("")
    result = run_cli("map", "--mission", str(city / "m.yaml"),
                     "--out", str(tmp_path / "file" / "x.png"))
    assert result.returncode == 1 and len(result.stderr.splitlines()) == 1
    assert "cannot write figure" in result.stderr


def _bad_command_lines(city):
    mission = str(city / "m.yaml")
    return {
        "plan --out is the mission": (["plan", "-m", mission, "--out", mission],
                                      "--out", "would overwrite the mission file"),
        "map --out is the map file": (["map", "-m", mission, "--out", str(city / "city.png")],
                                      "--out", "would overwrite the map file"),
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


FRESH_COMMAND_LINES = {"plan --out is the mission", "map --out is the map file",
                       "fly --report is a file", "negative seed"}
"""One case of each command (and an argparse error) in a fresh interpreter; the rest in this
process."""


@pytest.mark.parametrize("case", list(_bad_command_lines(Path("/x"))), ids=str)
def test_bad_command_line_is_refused_up_front_and_loses_nothing(city, case):
    """Refused in one line with exit 2 before anything is planned, flown or written; the
    files the run would have overwritten are untouched."""
    (city / "m.yaml").write_text(GOOD)
    args, where, why = _bad_command_lines(city)[case]
    before = {p.name: p.read_bytes() for p in city.iterdir()}
    result = run_cli(*args, timeout_s=60) if case in FRESH_COMMAND_LINES else run_main(*args)
    assert result.returncode == 2, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert why in last and (where is None or where in last), last
    assert "Traceback" not in result.stderr
    assert {p.name: p.read_bytes() for p in city.iterdir()} == before


def test_force_writes_over_an_input(city):
    (city / "m.yaml").write_text(GOOD)
    result = run_main("map", "-m", str(city / "m.yaml"), "--no-3d", "--out",
                      str(city / "city.png"), "--force")
    assert result.returncode == 0, result.stderr


# Run in one child under an address-space cap: every case through `cli.main` as a user's
# command line would, each result a JSON line (exit code, stderr, or the exception that
# escaped: which is the failure this looks for).
_SWEEP_CHILD = """
import contextlib, io, json, resource, sys
cap = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
from gcs_planner.cli import main
for line in sys.stdin:
    case = json.loads(line)
    err = io.StringIO()
    for command in case["commands"]:
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main([command, "--mission", case["mission"]])
        except BaseException as exc:
            code = f"{type(exc).__name__}: {exc}"
        if code != 0:
            break
    print(json.dumps({"id": case["id"], "command": command, "code": code,
                      "stderr": err.getvalue()}), flush=True)
"""
SWEEP_MEMORY_CAP = 4 << 30
"""The child's address space: well under the GBs a huge allocation would take, over what
numba, the libraries and a small map need."""


def _sweep(cases: list[dict], timeout_s: float) -> list[dict]:
    import json
    import subprocess
    import sys

    from helpers import REPO

    child = subprocess.run(
        [sys.executable, "-c", _SWEEP_CHILD, str(SWEEP_MEMORY_CAP)], cwd=REPO,
        input="".join(json.dumps(c) + "\n" for c in cases), capture_output=True, text=True,
        timeout=timeout_s)
    assert child.returncode == 0, child.stderr[-2000:]
    return [json.loads(line) for line in child.stdout.splitlines()]


def _sweep_cases(folder: Path, commands: list[str]) -> list[dict]:
    """Every numeric field of the mission set huge (1e12) and tiny (1e-12) in a small
    mission (the one-block city), a mission file each."""
    import yaml
    from helpers.mission_fields import OPTIONAL_SECTIONS, numeric_fields

    from gcs_planner.mission import Mission

    base = yaml.safe_load(GOOD)
    defaults = Mission.model_validate({**base, "map": {"image": "city.png"},
                                       **OPTIONAL_SECTIONS})
    cases = []
    for section, name in numeric_fields():
        current = getattr(getattr(defaults, section), name)
        for label, extreme in (("huge", 1e12), ("tiny", 1e-12)):
            value = [extreme] * len(current) if isinstance(current, tuple) else extreme
            data = yaml.safe_load(GOOD)
            data.setdefault(section, dict(OPTIONAL_SECTIONS.get(section, {})))[name] = value
            path = folder / f"{section}.{name}.{label}.yaml"
            path.write_text(yaml.safe_dump(data))
            cases.append({"id": f"{section}.{name}={extreme:g}", "mission": str(path),
                          "commands": commands})
    return cases


def _assert_one_line_and_documented_code(results: list[dict]) -> None:
    for r in results:
        assert r["code"] in (0, 2, 3, 6), r  # an int: nothing escaped main
        lines = r["stderr"].splitlines()
        assert "Traceback" not in r["stderr"], r
        if r["code"]:
            assert len(lines) == 1, r
            assert lines[0].startswith(f"gcs-planner {r['command']}: error: "), r


def test_every_numeric_field_huge_or_tiny_is_checked_in_one_line_under_a_memory_cap(city):
    """`check` of every numeric field at 1e12 and 1e-12, under a 4 GiB address-space cap:
    accepted, or refused in one line with exit 2, before any big allocation."""
    cases = _sweep_cases(city, ["check"])
    results = _sweep(cases, timeout_s=120)
    assert len(results) == len(cases)
    _assert_one_line_and_documented_code(results)
    refused = {r["id"] for r in results if r["code"] == 2}
    for expected in ("map.resolution_m=1e-12", "planner.max_iterations=1e+12",
                     "smoothing.resample_step_m=1e-12", "ga.population=1e+12",
                     "vehicle.clearance_m=1e+12"):
        assert expected in refused


@pytest.mark.e2e
def test_every_numeric_field_huge_or_tiny_plans_or_is_refused_under_a_memory_cap(city):
    """The same sweep through `check` and then `plan` (what check accepts is planned)."""
    cases = _sweep_cases(city, ["check", "plan"])
    results = _sweep(cases, timeout_s=900)
    assert len(results) == len(cases)
    _assert_one_line_and_documented_code(results)


def test_start_at_the_goal_is_refused_by_check_plan_and_fly(city, capsys):
    from gcs_planner.cli import main

    (city / "m.yaml").write_text(GOOD.replace("[70, 40, 10]", "[5, 5, 10]"))
    for command in ("check", "plan", "fly"):
        assert main([command, "--mission", str(city / "m.yaml")]) == 2
        lines = capsys.readouterr().err.splitlines()
        assert len(lines) == 1 and "0.00 m apart, within controller.goal_tolerance_m" in lines[0]


def test_sitl_refuses_a_bad_home_a_spawn_off_the_map_and_too_much_speedup(capsys):
    import argparse

    from gcs_planner.cli import main
    from sitl_stub import cli as sitl_cli
    from sitl_stub.world import SitlError

    parser = argparse.ArgumentParser()
    sitl_cli.add_arguments(parser)
    for bad, says in ((["--home=100,200,3"], "latitude must be within -90..90"),
                      (["--speedup", "1000"], f"up to {sitl_cli.MAX_SPEEDUP:g}")):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)
        assert says in capsys.readouterr().err
    args = parser.parse_args(["--spawn", "9999,9999", "--mission", str(MISSIONS / "env3.yaml")])
    with pytest.raises(SitlError, match=r"--spawn 9999,9999: outside the map \(x 0..699 m"):
        sitl_cli.config_from_args(args)
    assert main(["fly", "--mission", str(MISSIONS / "env3.yaml"), "--speedup", "500"]) == 2
    assert "--speedup 500: expected a positive number up to 50" in capsys.readouterr().err
