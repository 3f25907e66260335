"""The mission model's numeric fields, for the tests that feed each one absurd values
(tests/test_mission.py in process, tests/test_cli.py through the CLI)."""

from __future__ import annotations

import typing

from gcs_planner.mission.model import Mission

OPTIONAL_SECTIONS = {"mqtt": {}, "wind": {"speed_m_s": 5.0, "from_deg": 90.0}}
"""The optional sections, as the least a mission gives of each (their fields' base)."""


def numeric_fields() -> list[tuple[str, str]]:
    """(section, field) of every number in the mission model (floats, ints, tuples of them)."""
    found = []
    for section, info in Mission.model_fields.items():
        if section in ("start", "goal", "zones"):  # points, lists: their own tests
            continue
        model = info.annotation
        for arg in typing.get_args(model) or (model,):  # Optional sections
            if isinstance(arg, type) and hasattr(arg, "model_fields"):
                for name, field in arg.model_fields.items():
                    text = str(field.annotation)
                    if any(word in text for word in ("float", "int")) and "Path" not in text:
                        found.append((section, name))
    return found
