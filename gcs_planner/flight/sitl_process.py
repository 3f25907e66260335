"""Run the built-in SITL stub as a child process for `fly` without `--connect`."""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import AsyncIterator

from ..errors import LinkError

READY_TIMEOUT_S = 30.0


@contextlib.asynccontextmanager
async def builtin_sitl(arguments: list[str]) -> AsyncIterator[asyncio.subprocess.Process]:
    """Start `python -m sitl_stub ARGUMENTS`, wait for its ready line, stop it on exit."""
    args = [sys.executable, "-m", "sitl_stub", *arguments]
    proc = await asyncio.create_subprocess_exec(
        *args, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE)
    try:
        try:
            line = await asyncio.wait_for(proc.stdout.readline(), READY_TIMEOUT_S)
        except (asyncio.TimeoutError, TimeoutError):
            line = b""
        if b"ready" not in line:
            await _stop(proc)
            err = (await proc.stderr.read()).decode(errors="replace").strip().splitlines()
            why = err[-1] if err else f"no ready line within {READY_TIMEOUT_S:g} s"
            raise LinkError(f"built-in SITL did not start: {why}")
        # Keep draining its pipes so a chatty stub never blocks on a full pipe.
        drains = [asyncio.create_task(_drain(proc.stdout)), asyncio.create_task(_drain(proc.stderr))]
        try:
            yield proc
        finally:
            await _stop(proc)
            for task in drains:
                task.cancel()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def _drain(stream: asyncio.StreamReader | None) -> None:
    if stream is None:
        return
    while await stream.read(65536):
        pass


async def _stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is not None:
        return
    proc.terminate()
    try:
        await asyncio.wait_for(proc.wait(), 5.0)
    except (asyncio.TimeoutError, TimeoutError):
        proc.kill()
        await proc.wait()
