"""Mission model, loader messages and the shipped environments (the generated reference:
tests/test_docs.py)."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
from helpers import MISSIONS, REPO, write_png
from helpers.mission_fields import OPTIONAL_SECTIONS, numeric_fields

from gcs_planner.errors import MissionError
from gcs_planner.mission import load_mission
from gcs_planner.plan.world import check_mission, load_world

SHIPPED = sorted(MISSIONS.glob("env?.yaml"))  # the generated four (env3_zones: by hand)


def write_mission(tmp_path, text: str, image: np.ndarray | None = None):
    write_png(tmp_path / "map.png", np.full((40, 60), 255, np.uint8) if image is None else image)
    path = tmp_path / "mission.yaml"
    path.write_text(text)
    return path


MINIMAL = "map: {image: map.png}\nstart: [5, 5, 10]\ngoal: [50, 30, 10]\n"


def test_minimal_mission_takes_defaults_and_resolves_the_image(tmp_path):
    mission = load_mission(write_mission(tmp_path, MINIMAL))
    assert mission.name == "mission" and mission.source == str(tmp_path / "mission.yaml")
    assert mission.map.image == tmp_path / "map.png"
    assert (mission.map.resolution_m, mission.map.max_height_m, mission.map.ceiling_m) == (
        1.0, 60.0, 120.0)
    assert mission.vehicle.clearance_m == 2.0 and mission.mqtt is None
    assert mission.start == (5.0, 5.0, 10.0)


def test_overrides_validate_again_and_keep_the_source(tmp_path):
    mission = load_mission(write_mission(tmp_path, MINIMAL))
    changed = mission.with_overrides(vehicle={"clearance_m": 3.5}, goal=(1.0, 2.0, 3.0))
    assert changed.vehicle.clearance_m == 3.5 and changed.goal == (1.0, 2.0, 3.0)
    assert changed.source == mission.source and mission.vehicle.clearance_m == 2.0
    with pytest.raises(MissionError,
                       match=r"mission.yaml: vehicle.clearance_m: Input should be greater than 0$"):
        mission.with_overrides(vehicle={"clearance_m": -1})


def test_start_from_vehicle_skips_the_start_check(tmp_path):
    image = np.full((40, 60), 255, np.uint8)
    image[:, :20] = 0  # the west third is a 60 m block
    mission = load_mission(write_mission(tmp_path, MINIMAL.replace("[5, 5, 10]", "vehicle"), image))
    assert mission.start == "vehicle"
    check_mission(load_world(mission))


@pytest.mark.parametrize("text, expected", [
    (MINIMAL + "speed: 3\n", r"mission.yaml: speed: unknown key$"),
    (MINIMAL.replace("{image: map.png}", "{image: map.png, colour: red}"),
     r": map.colour: unknown key$"),
    (MINIMAL.replace("[5, 5, 10]", "[5, 5]"),
     r": start: must be \[x, y, z\] in metres, \{lat_deg, lon_deg, height_m\} or 'vehicle'$"),
    (MINIMAL.replace("[5, 5, 10]", "home"),
     r": start: must be \[x, y, z\] in metres, \{lat_deg, lon_deg, height_m\} or 'vehicle'$"),
    (MINIMAL.replace("[50, 30, 10]", "[50, x, 10]"),
     r": goal\[1\]: Input should be a valid number"),
    (MINIMAL.replace("[50, 30, 10]", "50"),
     r": goal: must be \[x, y, z\] in metres, \{lat_deg, lon_deg, height_m\}$"),
    (MINIMAL + "vehicle: {clearance_m: 0}\n",
     r": vehicle.clearance_m: Input should be greater than 0$"),
    (MINIMAL + "link: {mode: fast}\n", r": link.mode: Input should be 'offboard' or 'mission'$"),
    (MINIMAL + "home: {lat_deg: 91}\n",
     r": home.lat_deg: Input should be less than or equal to 90$"),
    (MINIMAL + "map: {image: b.png}\n", r": not valid YAML at line 4: duplicate key 'map'$"),
    ("map: 3\nstart: [1, 1, 5]\ngoal: [2, 2, 5]\n", r": map: must be a mapping of fields$"),
    ("map: {image: }\nstart: [1, 1, 5]\ngoal: [2, 2, 5]\n", r": map: give exactly one of image "),
    ("map: {image: [1]}\nstart: [1, 1, 5]\ngoal: [2, 2, 5]\n",
     r": map.image: must be a file path$"),
    ("start: [1, 1, 5]\n", r": map: required field missing \(and 1 more\)$"),
    ("map: {image: map.png, ceiling_m: 4}\nstart: [1, 1, 1]\ngoal: [2, 2, 1]\n",
     r": map.ceiling_m must exceed twice vehicle.clearance_m$"),
    ("- just\n- a list\n", r": expected a mapping of sections at the top level$"),
    ("map: [a\n  b: }\n", r": not valid YAML at line 2"),
])
def test_bad_fields_give_one_line_naming_file_and_field(tmp_path, text, expected):
    with pytest.raises(MissionError, match=expected) as caught:
        load_mission(write_mission(tmp_path, text))
    message = str(caught.value)
    assert "\n" not in message and message.startswith(str(tmp_path / "mission.yaml"))


def test_unreadable_files(tmp_path):
    with pytest.raises(MissionError, match=r"nope.yaml: cannot read mission file \(No such file"):
        load_mission(tmp_path / "nope.yaml")
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)))
    with pytest.raises(MissionError, match=r"bin.yaml: not a text file"):
        load_mission(tmp_path / "bin.yaml")


def test_world_errors_name_file_and_field(tmp_path):
    image = np.full((40, 60), 255, np.uint8)
    image[10:30, 20:40] = 0  # a 60 m block around x 20..39, y 10..29
    path = write_mission(tmp_path, MINIMAL.replace("[5, 5, 10]", "[30, 20, 40]"), image)
    with pytest.raises(MissionError,
                       match=r"mission.yaml: start \(30, 20, 40\) is inside an obstacle"):
        check_mission(load_world(load_mission(path)))
    path.write_text(MINIMAL.replace("[50, 30, 10]", "[80, 30, 10]"))
    with pytest.raises(MissionError,
                       match=r"mission.yaml: goal \(80, 30, 10\) is outside the map \(x 0..59"):
        check_mission(load_world(load_mission(path)))
    path.write_text(MINIMAL.replace("[50, 30, 10]", "[50, 30, 119]"))
    with pytest.raises(MissionError,
                       match=r"goal \(50, 30, 119\) is outside the flyable altitudes 2..118"):
        check_mission(load_world(load_mission(path)))
    (tmp_path / "map.png").unlink()
    with pytest.raises(MissionError, match=r"mission.yaml: map.image: image not found: .*map.png$"):
        load_world(load_mission(path))


# --- the shipped environments ---------------------------------------------------------------


def test_four_environments_are_shipped():
    assert [p.stem for p in SHIPPED] == ["env1", "env2", "env3", "env4"]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_environment_is_flyable_and_not_trivial(path):
    world = load_world(load_mission(path))
    check_mission(world)
    hm, free = world.height_map, world.free
    assert (hm.cols, hm.rows, hm.resolution_m) == (700, 450, 1.0)
    assert 0.15 < float((hm.heights > 0).mean()) < 0.9        # partially structured
    assert len(np.unique(hm.heights)) > 15                     # buildings of varied heights
    ends = np.array([world.mission.start, world.mission.goal])
    assert not free.segments_free(ends[:1], ends[1:])[0]       # the straight line is blocked
    # Solvable: climb from both ends to a layer above all inflated matter.
    top = np.column_stack([ends[:, :2], np.full(2, free.hi[2])])
    assert free.heights.max() < free.hi[2] and free.segments_free(ends, top).all()


def test_env4_goal_is_above_the_tallest_tower():
    world = load_world(load_mission(MISSIONS / "env4.yaml"))
    goal = np.array(world.mission.goal)
    assert world.height_map.height_at(goal[:2]) == pytest.approx(60.0)
    assert goal[2] > 60.0 + world.free.clearance_m


def test_generator_is_deterministic(tmp_path):
    subprocess.run([sys.executable, str(REPO / "scripts" / "make_envs.py"), "--out", str(tmp_path),
                    "--quiet"], check=True, timeout=120)
    for shipped in SHIPPED:
        assert (tmp_path / shipped.name).read_text() == shipped.read_text()
        image = shipped.with_suffix(".png")
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / image.name)),
                                      cv2.imread(str(image)))


@pytest.mark.parametrize("section, name", numeric_fields(),
                         ids=[f"{s}.{n}" for s, n in numeric_fields()])
def test_every_numeric_field_refuses_what_is_not_a_finite_number(tmp_path, section, name):
    """NaN and infinities are refused in one line naming the field, in every section; other
    extremes (0, negative, tiny, huge) are either refused so or accepted, never a crash."""
    from gcs_planner.errors import MissionError
    from gcs_planner.mission import load_mission

    mission = load_mission(MISSIONS / "env3.yaml").with_overrides(**OPTIONAL_SECTIONS)
    current = getattr(getattr(mission, section), name)
    for bad in (float("nan"), float("inf"), -float("inf")):
        value = tuple(bad for _ in current) if isinstance(current, tuple) else bad
        with pytest.raises(MissionError, match=rf"{section}\.{name}"):
            mission.with_overrides(**{section: {name: value}})
    for extreme in (0, -1, 1e-12, 1e12):
        value = tuple(extreme for _ in current) if isinstance(current, tuple) else extreme
        try:
            mission.with_overrides(**{section: {name: value}})
        except MissionError as exc:
            assert section in str(exc) and name in str(exc) and "\n" not in str(exc)


def test_sizes_over_the_limits_are_refused_before_any_work():
    """Each limit named in one line (exit 2), from the image size alone: no array made."""
    from gcs_planner.plan.world import MAX_MAP_CELLS, check_resources

    env3 = load_mission(MISSIONS / "env3.yaml")
    check_resources(env3, 8000, 8000)  # the benchmarked size passes
    with pytest.raises(MissionError, match=r"map\.image: 20000 x 20000 px is over the limit"):
        check_resources(env3, 20000, 20000)
    assert 20000 * 20000 > MAX_MAP_CELLS
    wide = env3.with_overrides(vehicle={"clearance_m": 1000.0}, map={"ceiling_m": 1e5})
    with pytest.raises(MissionError, match=r"vehicle\.clearance_m: 1000 m .* over the limit"):
        check_resources(wide, 700, 450)
    fine = env3.with_overrides(map={"resolution_m": 1e-9})
    with pytest.raises(MissionError, match=r"map\.resolution_m 1e-09 m"):
        check_resources(fine, 700, 450)
    dense = env3.with_overrides(smoothing={"resample_step_m": 1e-6})
    with pytest.raises(MissionError, match=r"smoothing\.resample_step_m: 1e-06 m .* limit of"):
        check_resources(dense, 700, 450)


def test_mission_file_that_is_not_a_small_regular_file_is_refused(tmp_path):
    with pytest.raises(MissionError, match="/dev/zero: not a regular file"):
        load_mission("/dev/zero")
    big = tmp_path / "big.yaml"
    big.write_text(MINIMAL + "#" * (2 << 20))
    with pytest.raises(MissionError, match="over 1 MiB, the limit for a mission file"):
        load_mission(big)


def test_start_within_the_goal_tolerance_is_refused(tmp_path):
    path = write_mission(tmp_path, "map: {image: map.png}\nstart: [5, 5, 10]\ngoal: [5, 5.5, 10]\n")
    world = load_world(load_mission(path))
    with pytest.raises(MissionError, match=r"0\.50 m apart, within controller\.goal_tolerance_m"):
        check_mission(world)


@pytest.mark.parametrize(("field", "value", "why"), [
    ("system_id", 0, "greater than or equal to 1"), ("system_id", 256, "less than or equal to 255"),
    ("component_id", 0, "greater than or equal to 1"),
    ("component_id", 256, "less than or equal to 255")])
def test_our_mavlink_ids_are_1_to_255(tmp_path, field, value, why):
    mission = load_mission(write_mission(tmp_path, MINIMAL))
    assert (mission.link.system_id, mission.link.component_id) == (255, 190)
    assert mission.with_overrides(link={field: 7}).link.model_dump()[field] == 7
    with pytest.raises(MissionError, match=rf"mission.yaml: link.{field}: Input should be {why}$"):
        mission.with_overrides(link={field: value})
