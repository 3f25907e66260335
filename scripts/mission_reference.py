#!/usr/bin/env python3
"""Write docs/mission-reference.md: every mission field, its type, default, unit and meaning.

Read from the pydantic model and the one-line docstrings under each field in
gcs_planner/mission/model.py, so the reference cannot drift from the code
(tests/test_docs.py fails when the committed page differs from what this writes):

    python scripts/mission_reference.py          # print the page
    python scripts/mission_reference.py --write  # write docs/mission-reference.md
"""

from __future__ import annotations

import argparse
import ast
import inspect
import sys
import types
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pydantic import BaseModel  # noqa: E402
from pydantic.fields import FieldInfo  # noqa: E402
from pydantic_core import PydanticUndefined  # noqa: E402

from gcs_planner.mission import model  # noqa: E402

PAGE = REPO / "docs" / "mission-reference.md"
COMMAND = ".venv/bin/python scripts/mission_reference.py --write"
INTRO = f"""# Mission file reference

Generated from `gcs_planner/mission/model.py` by `{COMMAND}`;
do not edit it by hand (`tests/test_docs.py` fails when it differs from what the script
writes). After changing the model, run that command and commit this page.

A mission is one YAML file; every setting has a default except `map.image`, `start` and `goal`
(see [missions.md](missions.md) for a minimal one and the four shipped ones). Unknown keys are
rejected, naming the key; a key given twice is an error. The unit column is read off the
field's name (`_m`, `_s`, `_m_s`, `_m_s2`, `_deg`, `_deg_s`, `_hz`).

"""
# Longest suffix first: `_m_s2` before `_m_s` before `_m`.
UNITS = [("_m_s2", "m/s²"), ("_deg_s", "deg/s"), ("_m_s", "m/s"), ("_deg", "deg"),
         ("_hz", "Hz"), ("_m", "m"), ("_s", "s")]
BOUNDS = {"gt": ">", "ge": "≥", "lt": "<", "le": "≤"}


def field_docs(cls: type) -> dict[str, str]:
    """The string literal right under each annotated field of a class, by field name."""
    tree = ast.parse(inspect.getsource(cls)).body[0]
    docs: dict[str, str] = {}
    body = tree.body
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split()).replace("|", "\\|")
    return docs


def bounds(metadata: list) -> str:
    parts = []
    for item in metadata:
        for key, sign in BOUNDS.items():
            value = getattr(item, key, None)
            if value is not None:
                parts.append(f"{sign} {value:g}")
        if isinstance(item, FieldInfo):
            parts.append(bounds(item.metadata))
    return ", ".join(p for p in parts if p)


def type_text(annotation: object, metadata: list | None = None) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_text(args[0], list(args[1:]))
    if origin in (typing.Union, types.UnionType):
        names = [type_text(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" or null" if type(None) in args else "")
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return f"list of {type_text(args[0])}"
    if origin is tuple:
        items = {type_text(a) for a in args}
        return f"[{len(args)} × {items.pop()}]" if len(items) == 1 else "list"
    if origin is list:
        return f"list of {type_text(args[0])}{_length(metadata or [])}"
    names = {float: "number", int: "integer", bool: "true/false", str: "text", Path: "path"}
    name = names.get(annotation, getattr(annotation, "__name__", str(annotation)))
    limits = bounds(metadata or [])
    return f"{name} {limits}" if limits else name


def _length(metadata: list) -> str:
    """", 3 to 100 items" from a list's min_length / max_length."""
    flat = [inner for m in metadata
            for inner in (m.metadata if isinstance(m, FieldInfo) else [m])]
    low = next((m.min_length for m in flat if getattr(m, "min_length", None)), None)
    high = next((m.max_length for m in flat if getattr(m, "max_length", None)), None)
    if low is None and high is None:
        return ""
    if high is None:
        return f", at least {low} items"
    return f", {low or 0} to {high} items"


def default_text(value: object) -> str:
    if value is PydanticUndefined:
        return "**required**"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return f"`{value}`" if value else '""'
    return str(value)


def unit_of(name: str) -> str:
    if name in ("start", "goal"):  # points: [x, y, z] in metres
        return "m"
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


def rows_of(cls: type[BaseModel], prefix: str, nested: bool = False) -> list[str]:
    """A row per field; with `nested`, a field that is itself a model (a zone's circle) also
    its fields'."""
    docs = field_docs(cls)
    rows = []
    for name, info in cls.model_fields.items():
        rows.append(f"| `{prefix}{name}` | {type_text(info.annotation, info.metadata)} | "
                    f"{default_text(info.default)} | {unit_of(name)} | {docs.get(name, '')} |")
        if nested and (inner := section_class(info)) is not None:
            rows += rows_of(inner, f"{prefix}{name}.", nested)
    return rows


def section_class(info: FieldInfo) -> type[BaseModel] | None:
    for candidate in (info.annotation, *typing.get_args(info.annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def markdown() -> str:
    header = ["| field | type | default | unit | meaning |", "|---|---|---|---|---|"]
    top_docs = field_docs(model.Mission)
    top = [f"| `{n}` | {type_text(i.annotation, i.metadata)} | {default_text(i.default)} | "
           f"{unit_of(n)} | {top_docs.get(n, '')} |"
           for n, i in model.Mission.model_fields.items() if section_class(i) is None]
    out = ["Top level:", "", *header, *top]
    for name, info in model.Mission.model_fields.items():
        cls = section_class(info)
        if cls is None:
            continue
        optional = " (optional: absent means off)" if info.default is None else ""
        if typing.get_origin(info.annotation) is tuple:  # a list of them (zones)
            doc = " ".join(top_docs.get(name, "").split())
            each = " ".join((cls.__doc__ or "").split())
            out += ["", f"`{name}` (a list, default {default_text(info.default)}): {doc} "
                        f"Each item: {each}", "", *header, *rows_of(cls, f"{name}[].", nested=True)]
            continue
        out += ["", f"`{name}`{optional}: {' '.join((cls.__doc__ or '').split())}".rstrip(": "), "",
                *header, *rows_of(cls, f"{name}.")]
    return "\n".join(out) + "\n"


def page() -> str:
    """The whole of docs/mission-reference.md."""
    return INTRO + markdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write {PAGE.relative_to(REPO)}")
    args = parser.parse_args()
    if args.write:
        PAGE.write_text(page(), encoding="utf-8")
    else:
        sys.stdout.write(page())


if __name__ == "__main__":
    main()
