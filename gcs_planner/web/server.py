"""The live view's HTTP server (aiohttp): the page, its static files, a JSON API and a WebSocket
that pushes what changed.

  GET /                          the page (gcs_planner/web/static/)
  GET /api/vehicles              [vehicle, ...]: LiveState.vehicle() of each, with plan and trail
  GET /api/vehicles/ID           one of them (404 if unknown)
  GET /api/vehicles/ID/map.png   the height map drawn under it (404 if none is known)
  GET /api/live                  WebSocket: {"type": "vehicles", "vehicles": [summary, ...]} on
                                 connect and after each change, at most PUSH_HZ a second
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import weakref
from importlib import resources
from types import TracebackType
from typing import Any

from aiohttp import WSMsgType, web

from ..errors import GcsPlannerError
from ..mqtt import to_json_value
from .state import LiveState

PUSH_HZ = 10.0
"""Updates pushed to the page per second: a map needs no more, and telemetry can arrive at
hundreds a second (every position update of a sped-up flight)."""
STATIC = resources.files(__package__) / "static"


class ListenError(GcsPlannerError):
    """The server cannot bind its address (in use, not this machine's, no permission)."""


def _dumps(value: Any) -> str:
    # Payloads come from the vehicle: NaN (no battery reading) must become null, not bad JSON.
    return json.dumps(to_json_value(value), separators=(",", ":"), allow_nan=False)


class LiveServer:
    """`async with LiveServer(state, host, port) as server:` serves until the block ends;
    `server.url` is where (the real port when 0 was asked for)."""

    def __init__(self, state: LiveState, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.state = state
        self.host, self.port = host, port
        self.app = build_app(state)
        self._runner: web.AppRunner | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def __aenter__(self) -> LiveServer:
        self.state.bind(asyncio.get_running_loop())
        runner = web.AppRunner(self.app, access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            reason = "address already in use" if exc.errno == errno.EADDRINUSE else (
                exc.strerror or str(exc))
            raise ListenError(f"cannot listen on {self.host}:{self.port}: {reason}") from None
        self._runner = runner
        self.port = int(runner.addresses[0][1])  # the real port when 0 was asked for
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None


STATE_KEY = web.AppKey("state", LiveState)
SOCKETS_KEY = web.AppKey("sockets", weakref.WeakSet)
PUSHER_KEY = web.AppKey("pusher", asyncio.Task)


def build_app(state: LiveState) -> web.Application:
    app = web.Application()
    app[STATE_KEY] = state
    app[SOCKETS_KEY] = weakref.WeakSet()
    app.router.add_get("/", _index)
    app.router.add_get("/api/vehicles", _vehicles)
    app.router.add_get("/api/vehicles/{id}", _vehicle)
    app.router.add_get("/api/vehicles/{id}/map.png", _map_png)
    app.router.add_get("/api/live", _live)
    app.router.add_static("/static/", str(STATIC))
    app.on_startup.append(_start_pushing)
    app.on_shutdown.append(_close_sockets)
    app.on_cleanup.append(_stop_pushing)
    return app


async def _index(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(str(STATIC / "index.html"))


def _json(value: Any, status: int = 200) -> web.Response:
    return web.Response(text=_dumps(value), status=status, content_type="application/json")


async def _vehicles(request: web.Request) -> web.Response:
    return _json(request.app[STATE_KEY].vehicles())


async def _vehicle(request: web.Request) -> web.Response:
    vehicle = request.app[STATE_KEY].vehicle(request.match_info["id"])
    if vehicle is None:
        return _json({"error": f"no vehicle {request.match_info['id']!r}"}, status=404)
    return _json(vehicle)


async def _map_png(request: web.Request) -> web.Response:
    image = request.app[STATE_KEY].map_of(request.match_info["id"])
    if image is None:
        return _json({"error": "no map known for this vehicle"}, status=404)
    return web.Response(body=image.png, content_type="image/png")


def _summaries(state: LiveState) -> str:
    summaries = [s for s in (state.summary(i) for i in state.vehicle_ids()) if s is not None]
    return _dumps({"type": "vehicles", "vehicles": summaries})


async def _live(request: web.Request) -> web.WebSocketResponse:
    socket = web.WebSocketResponse(heartbeat=20.0)
    await socket.prepare(request)
    request.app[SOCKETS_KEY].add(socket)
    await socket.send_str(_summaries(request.app[STATE_KEY]))
    async for message in socket:  # the page says nothing: read until it goes away
        if message.type == WSMsgType.ERROR:
            break
    return socket


async def _push(app: web.Application) -> None:
    state = app[STATE_KEY]
    while True:
        await state.changed.wait()
        state.changed.clear()
        sockets = [s for s in app[SOCKETS_KEY] if not s.closed]
        if sockets:
            text = _summaries(state)
            for socket in sockets:
                with contextlib.suppress(ConnectionError, RuntimeError):  # a page closing
                    await socket.send_str(text)
        await asyncio.sleep(1.0 / PUSH_HZ)


async def _start_pushing(app: web.Application) -> None:
    app[PUSHER_KEY] = asyncio.create_task(_push(app), name="live-view-push")


async def _close_sockets(app: web.Application) -> None:
    for socket in list(app[SOCKETS_KEY]):
        await socket.close(code=1001, message=b"server shutting down")


async def _stop_pushing(app: web.Application) -> None:
    task = app[PUSHER_KEY]
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
