"""Hypothesis strategies for the fuzzers of tests/test_fuzz_mission.py and
bench/fuzz_mission_bench.py: mission YAML (valid structures with random values, random YAML
documents, mutated shipped missions) and MQTT command payloads (random and mutated), with the
one oracle each must satisfy."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any

import yaml
from hypothesis import strategies as st

from gcs_planner.cli import main as cli_main
from gcs_planner.errors import MissionError
from gcs_planner.mission.model import Mission, load_mission
from gcs_planner.mqtt.protocol import Abort, CommandError, Goto, Pause, Resume, parse_command

REPO = Path(__file__).resolve().parents[2]
SHIPPED_MISSIONS = sorted((REPO / "missions").glob("*.yaml"))
SECTIONS = {name: field.annotation for name, field in Mission.model_fields.items()}

# --- values ---------------------------------------------------------------------------------

edge_floats = st.sampled_from([0.0, -0.0, 1e-300, -1.0, 1e300, math.inf, -math.inf, math.nan,
                               0.5, 2.0, 1e9])
numbers = st.one_of(st.integers(-10**6, 10**6), st.integers(), st.floats(), edge_floats)
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20),
                    st.sampled_from(["vehicle", "px4", "mission", "mqtt://h", "1e3", "", "~",
                                     "yes", "0x1f", ".inf"]))
json_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)


def _field_names(section: str) -> list[str]:
    model = getattr(Mission.model_fields[section].annotation, "model_fields", None)
    if model is None:  # MqttSettings | None
        model = Mission.model_fields[section].annotation.__args__[0].model_fields
    return list(model)


SECTION_FIELDS = {name: _field_names(name) for name in
                  ("map", "vehicle", "home", "planner", "ga", "smoothing", "controller", "link",
                   "mqtt")}


@st.composite
def mission_structures(draw: st.DrawFn, image: Path) -> dict[str, Any]:
    """A mission shaped like the model (known sections and fields), values random or typed."""
    point = st.one_of(st.lists(numbers, min_size=3, max_size=3), scalars, json_values)
    data: dict[str, Any] = {
        "map": {"image": draw(st.sampled_from([str(image), str(image), "missing.png", ""]))},
        "start": draw(st.one_of(st.just([8, 8, 5]), st.just("vehicle"), point)),
        "goal": draw(st.one_of(st.just([22, 16, 5]), point)),
    }
    for section in draw(st.lists(st.sampled_from(sorted(SECTION_FIELDS)), max_size=4,
                                 unique=True)):
        fields = data.setdefault(section, {})
        for name in draw(st.lists(st.sampled_from(SECTION_FIELDS[section]), max_size=4,
                                  unique=True)):
            fields[name] = draw(st.one_of(scalars, json_values))
    if draw(st.booleans()):
        data[draw(st.text(max_size=10))] = draw(json_values)  # an unknown or odd top-level key
    return data


@st.composite
def perturbed_missions(draw: st.DrawFn, image: Path) -> dict[str, Any]:
    """A valid mission on `image` with one to three fields set to a random number, boolean or
    short text: most pass the model, so the values reach the map and planner settings."""
    data: dict[str, Any] = {"map": {"image": str(image)}, "start": [8, 8, 5], "goal": [22, 16, 5]}
    value = st.one_of(edge_floats, numbers, st.floats(1e-6, 1e6), st.integers(0, 10**9),
                      st.booleans(),
                      st.sampled_from(["vehicle", "px4", "ardupilot", "mission", "time", ""]))
    for _ in range(draw(st.integers(1, 3))):
        # The map and the vehicle size the arrays: drawn more often.
        section = draw(st.sampled_from(["map", "map", "vehicle", *sorted(SECTION_FIELDS)]))
        name = draw(st.sampled_from(SECTION_FIELDS[section]))
        data.setdefault(section, {})[name] = draw(value)
    return data


def mutate_text(data: st.DrawFn, text: str) -> str:
    """A few character-level edits: delete, insert, replace a range, duplicate or swap lines."""
    for _ in range(data(st.integers(1, 4))):
        kind = data(st.sampled_from(["delete", "insert", "replace", "duplicate", "swap"]))
        lines = text.splitlines(keepends=True)
        if kind in ("duplicate", "swap") and len(lines) > 1:
            i = data(st.integers(0, len(lines) - 1))
            j = data(st.integers(0, len(lines) - 1))
            if kind == "duplicate":
                lines.insert(j, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            text = "".join(lines)
            continue
        at = data(st.integers(0, len(text)))
        end = min(len(text), at + data(st.integers(0, 12)))
        noise = data(st.one_of(st.text(max_size=8),
                               st.sampled_from([":", "- ", "{", "[", "'", '"', "&a", "*a", "!!",
                                                "\t", "\n  ", "1e999", "nan", "-1", "~", "%"])))
        text = text[:at] + ("" if kind == "delete" else noise) + text[end if kind != "insert"
                                                                      else at:]
    return text


@st.composite
def mission_texts(draw: st.DrawFn, image: Path) -> str:
    """YAML text: a dumped structure, a perturbed valid mission, a random document, or a
    mutated shipped mission or structure."""
    kind = draw(st.sampled_from(["structure", "perturbed", "document", "mutated",
                                 "mutated structure"]))
    if kind == "document":
        return draw(st.one_of(st.text(max_size=200),
                              json_values.map(lambda v: yaml.safe_dump(v, allow_unicode=True))))
    if kind == "mutated":
        return mutate_text(draw, draw(st.sampled_from(SHIPPED_MISSIONS)).read_text())
    if kind == "perturbed":
        return yaml.safe_dump(draw(perturbed_missions(image)), allow_unicode=True)
    text = yaml.safe_dump(draw(mission_structures(image)), allow_unicode=True)
    return mutate_text(draw, text) if kind == "mutated structure" else text


def check_loader(path: Path) -> Mission | None:
    """The loader's oracle: a Mission, or a one-line MissionError (None); nothing else."""
    try:
        return load_mission(path)
    except MissionError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path)), str(exc)
        return None


def check_cli(path: Path) -> int:
    """`gcs-planner check` in this process: exit 0, or 2 with one line on stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = cli_main(["check", "--mission", str(path)])
    assert code in (0, 2), (code, err.getvalue())
    if code == 2:
        assert err.getvalue().count("\n") == 1, err.getvalue()
        assert err.getvalue().startswith("gcs-planner check: error:"), err.getvalue()
    return code


# --- MQTT commands ----------------------------------------------------------------------------

VALID_COMMANDS = [b'{"command": "abort"}', b'{"command": "pause"}', b'{"command": "resume"}',
                  b'{"command": "goto", "goal": [300, 60, 30]}']
command_objects = st.fixed_dictionaries(
    {"command": st.one_of(st.sampled_from(["abort", "pause", "resume", "goto", "Goto", "dance"]),
                          scalars)},
    optional={"goal": st.one_of(st.lists(numbers, min_size=2, max_size=4), json_values),
              "id": json_values})


@st.composite
def command_payloads(draw: st.DrawFn) -> bytes:
    """Random bytes, random JSON, command-shaped objects, or mutated valid commands."""
    kind = draw(st.sampled_from(["bytes", "json", "object", "mutated"]))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    if kind == "json":
        return json.dumps(draw(json_values)).encode()
    if kind == "object":
        return json.dumps(draw(command_objects)).encode()
    text = draw(st.sampled_from(VALID_COMMANDS)).decode()
    return mutate_text(draw, text).encode("utf-8", "surrogatepass")


def check_command(payload: bytes) -> object | None:
    """The parser's oracle: a well-formed command of a known kind, or a one-line CommandError."""
    try:
        command = parse_command(payload)
    except CommandError as exc:
        assert "\n" not in str(exc)
        return None
    assert isinstance(command, (Abort, Pause, Resume, Goto))
    data = json.loads(payload)
    assert data["command"] in ("abort", "pause", "resume", "goto")
    if isinstance(command, Goto):
        assert set(data) == {"command", "goal"}
        assert all(math.isfinite(v) for v in command.goal)
    else:
        assert set(data) == {"command"}
    return command
