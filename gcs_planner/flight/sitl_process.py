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
        stderr=asyncio.subprocess.PIPE, preexec_fn=_die_with_parent)
    # Both are PIPE above, so asyncio gives both streams.
    stdout, stderr = proc.stdout, proc.stderr
    assert stdout is not None and stderr is not None
    try:
        try:
            line = await asyncio.wait_for(stdout.readline(), READY_TIMEOUT_S)
        except TimeoutError:
            line = b""
        if b"ready" not in line:
            await _stop(proc)
            err = (await stderr.read()).decode(errors="replace").strip().splitlines()
            why = err[-1] if err else f"no ready line within {READY_TIMEOUT_S:g} s"
            raise LinkError(f"built-in SITL did not start: {why}")
        # Keep draining its pipes so a chatty stub never blocks on a full pipe.
        drains = [asyncio.create_task(_drain(stdout)), asyncio.create_task(_drain(stderr))]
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


def _die_with_parent() -> None:
    """In the child: SIGTERM when `fly` dies, however (a SIGKILLed `fly` left its stub flying
    a vehicle nobody watches). Linux only (prctl); elsewhere the stub outlives a killed parent."""
    if sys.platform != "linux":
        return
    import ctypes
    import signal

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))


async def _drain(stream: asyncio.StreamReader) -> None:
    while await stream.read(65536):
        pass


async def _stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is not None:
        return
    proc.terminate()
    try:
        await asyncio.wait_for(proc.wait(), 5.0)
    except TimeoutError:
        proc.kill()
        await proc.wait()
