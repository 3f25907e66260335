"""Terminal progress shared by the commands (rich, on stderr)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


def console() -> Console:
    """Progress lines on stderr, never wrapped mid-sentence off a terminal (a log keeps one
    line per event)."""
    return Console(stderr=True, highlight=False, soft_wrap=True)


@contextlib.contextmanager
def plan_progress(out: Console) -> Iterator[Callable[[str, float], None]]:
    """A progress(stage, fraction) callback drawing one bar over the planner's stages.

    Safe to call from the planner's worker thread (rich locks its live display)."""
    from ..plan.pipeline import STAGES

    columns = (TextColumn("{task.description:<13}"), BarColumn(), TimeElapsedColumn())
    with Progress(*columns, console=out, transient=True) as bar:
        task = bar.add_task("planning", total=len(STAGES))

        def progress(stage: str, fraction: float) -> None:
            bar.update(task, description=stage, completed=STAGES.index(stage) + fraction)

        yield progress
