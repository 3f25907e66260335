"""The live view in a real headless Chromium (Debian's package), during a real flight.

The test starts /usr/bin/chromium itself and drives it over the DevTools protocol (a WebSocket,
through aiohttp's client): console errors and uncaught exceptions are collected from the
page, screenshots are decoded and their pixels checked. The flight is env3 on the built-in
SITL in this process at speedup 10, on the wall clock, with the live view on a free port.

LIVE_VIEW_SCREENSHOTS=DIR copies the two screenshots there (how docs/ got its pictures).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import math
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path
from typing import Any, BinaryIO

import aiohttp
import cv2
import numpy as np
import pytest
from helpers import MISSIONS

from gcs_planner.flight import FlyOptions
from gcs_planner.mission import load_mission
from gcs_planner.plan.world import load_world
from gcs_planner.web.flight import fly_with_live_view

pytestmark = pytest.mark.e2e

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
VIEWPORT = (1280, 800)
MARKER_BGR = (255, 0, 255)  # live.js COLORS.vehicle
MARKER_RADIUS_PX = 8


class Chromium:
    """`async with Chromium() as browser:` a headless Chromium on a DevTools WebSocket."""

    def __init__(self) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="gcs-web-chromium-")
        self._process: subprocess.Popen[bytes] | None = None
        self._log: BinaryIO | None = None
        self._session: aiohttp.ClientSession | None = None
        self._socket: aiohttp.ClientWebSocketResponse | None = None
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._reader: asyncio.Task[None] | None = None
        self.events: list[dict[str, Any]] = []

    async def __aenter__(self) -> Chromium:
        profile = Path(self._profile.name)
        self._log = (profile / "chromium.log").open("wb")
        # nice: the machine is shared; no network, sync or updates: it has no internet.
        self._process = subprocess.Popen(
            ["nice", "-n", "10", CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--disable-extensions",
             "--mute-audio", f"--user-data-dir={profile}",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
             "about:blank"],
            stdout=subprocess.DEVNULL, stderr=self._log, start_new_session=True)
        url = await self._devtools_url(profile / "DevToolsActivePort")
        self._session = aiohttp.ClientSession()
        self._socket = await self._session.ws_connect(url, max_msg_size=0)
        self._reader = asyncio.create_task(self._read())
        return self

    async def _devtools_url(self, port_file: Path, timeout_s: float = 60.0) -> str:
        """Chromium writes its port and browser path there once it listens."""
        assert self._process is not None
        async with asyncio.timeout(timeout_s):
            while True:
                if self._process.poll() is not None:
                    raise RuntimeError(f"chromium exited ({self._process.returncode}): "
                                       f"{(port_file.parent / 'chromium.log').read_text()[-500:]}")
                lines = port_file.read_text().split() if port_file.exists() else []
                if len(lines) == 2:
                    return f"ws://127.0.0.1:{lines[0]}{lines[1]}"
                await asyncio.sleep(0.05)

    async def __aexit__(self, *exc_info: object) -> None:
        if self._reader is not None:
            self._reader.cancel()
        if self._session is not None:
            await self._session.close()
        if self._process is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._process.pid, signal.SIGTERM)  # our own session: chromium's children
            try:
                await asyncio.to_thread(self._process.wait, 10)
            except subprocess.TimeoutExpired:
                os.killpg(self._process.pid, signal.SIGKILL)
                await asyncio.to_thread(self._process.wait)
        if self._log is not None:
            self._log.close()
        self._profile.cleanup()

    async def _read(self) -> None:
        assert self._socket is not None
        async for message in self._socket:
            data = message.json()
            future = self._pending.pop(data.get("id", -1), None)
            if future is not None and not future.done():
                future.set_result(data)
            elif "method" in data:
                self.events.append(data)

    async def send(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        assert self._socket is not None
        ident = next(self._ids)
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[ident] = future
        message: dict[str, Any] = {"id": ident, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        await self._socket.send_json(message)
        reply = await asyncio.wait_for(future, 30)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    async def open(self, url: str) -> Page:
        target = (await self.send("Target.createTarget", url="about:blank"))["targetId"]
        session = (await self.send("Target.attachToTarget", targetId=target,
                                   flatten=True))["sessionId"]
        for domain in ("Page.enable", "Runtime.enable", "Log.enable"):
            await self.send(domain, session)
        width, height = VIEWPORT
        await self.send("Emulation.setDeviceMetricsOverride", session, width=width,
                        height=height, deviceScaleFactor=1, mobile=False)
        await self.send("Page.navigate", session, url=url)
        page = Page(self, session)
        await page.wait_until("document.readyState === 'complete'")
        return page


class Page:
    def __init__(self, browser: Chromium, session: str) -> None:
        self.browser, self.session = browser, session

    async def evaluate(self, expression: str) -> Any:
        result = await self.browser.send("Runtime.evaluate", self.session, expression=expression,
                                         returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    async def wait_until(self, expression: str, timeout_s: float = 30.0) -> None:
        async with asyncio.timeout(timeout_s):
            while not await self.evaluate(expression):
                await asyncio.sleep(0.1)

    async def screenshot(self) -> np.ndarray:
        """The viewport as BGR pixels."""
        data = (await self.browser.send("Page.captureScreenshot", self.session,
                                        format="png"))["data"]
        image = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape[:2] == VIEWPORT[::-1]
        return image

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and failed loads this page reported."""
        found = []
        for event in self.browser.events:
            if event.get("sessionId") != self.session:
                continue
            method, params = event["method"], event.get("params", {})
            if method == "Runtime.exceptionThrown":
                found.append(f"exception: {params['exceptionDetails']}")
            elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error",
                                                                                 "assert"):
                found.append(f"console.{params['type']}: {params.get('args')}")
            elif method == "Log.entryAdded" and params["entry"].get("level") == "error":
                found.append(f"log: {params['entry'].get('text')} {params['entry'].get('url')}")
        return found


def marker_pixels(image: np.ndarray, canvas: dict[str, float]) -> np.ndarray:
    """(N, 2) x, y of the vehicle marker's colour inside the canvas."""
    left, top = int(canvas["left"]), int(canvas["top"])
    area = image[top:top + int(canvas["height"]), left:left + int(canvas["width"])].astype(int)
    close = np.abs(area - np.array(MARKER_BGR)).max(axis=2) <= 40
    rows, cols = np.nonzero(close)
    return np.column_stack([cols + left, rows + top])


def to_screen(position: list[float], extent: list[float], canvas: dict[str, float]) -> np.ndarray:
    """Map metres -> viewport pixels, as live.js draws them (the map fitted, centred, north up)."""
    x0, x1, y0, y1 = extent
    scale = min(canvas["width"] / (x1 - x0), canvas["height"] / (y1 - y0))
    left = canvas["left"] + (canvas["width"] - scale * (x1 - x0)) / 2
    top = canvas["top"] + (canvas["height"] - scale * (y1 - y0)) / 2
    return np.array([left + (position[0] - x0) * scale, top + (y1 - position[1]) * scale])


async def vehicle(http: aiohttp.ClientSession, base: str) -> dict[str, Any] | None:
    async with http.get(f"{base}api/vehicles") as response:
        assert response.status == 200
        vehicles = await response.json()
    return vehicles[0] if vehicles else None


async def wait_for_vehicle(http: aiohttp.ClientSession, base: str, check, timeout_s: float,
                           flight: asyncio.Task) -> dict[str, Any]:
    async with asyncio.timeout(timeout_s):
        while True:
            if flight.done():
                flight.result()
                raise AssertionError("the flight ended before the view showed it")
            found = await vehicle(http, base)
            if found is not None and check(found):
                return found
            await asyncio.sleep(0.05)


LAG_S = 0.5
"""How far behind the page may be: a push every 0.1 s, then a frame."""


async def screenshot_at(page: Page, http: aiohttp.ClientSession, base: str
                        ) -> tuple[np.ndarray, list[list[float]]]:
    """A screenshot and the vehicle's positions LAG_S before it, just before and just after."""
    earlier = (await vehicle(http, base))["position"]
    await asyncio.sleep(LAG_S)
    before = (await vehicle(http, base))["position"]
    image = await page.screenshot()
    after = (await vehicle(http, base))["position"]
    return image, [earlier, before, after]


def distance_to_polyline(point: np.ndarray, polyline: list[np.ndarray]) -> float:
    best = math.inf
    for start, end in itertools.pairwise(polyline):
        span = end - start
        along = np.clip(np.dot(point - start, span) / max(np.dot(span, span), 1e-9), 0, 1)
        best = min(best, float(np.linalg.norm(point - (start + along * span))))
    return best


def assert_marker_at(image: np.ndarray, canvas: dict[str, float], extent: list[float],
                     positions: list[list[float]]) -> np.ndarray:
    """The marker is drawn once, where the API says the vehicle was at most LAG_S before the
    screenshot; returns its centre."""
    pixels = marker_pixels(image, canvas)
    area = math.pi * MARKER_RADIUS_PX**2
    assert 0.5 * area <= len(pixels) <= 1.5 * area, f"{len(pixels)} marker pixels"
    centre = pixels.mean(axis=0)
    on_screen = [to_screen(p, extent, canvas) for p in positions]
    miss = distance_to_polyline(centre, on_screen)
    assert miss <= 6, f"marker at {centre}, the vehicle went {on_screen} on screen"
    return centre


def test_live_view_follows_a_flight_in_chromium(tmp_path: Path) -> None:
    asyncio.run(_follow_a_flight(tmp_path))


async def _follow_a_flight(tmp_path: Path) -> None:
    world = load_world(load_mission(MISSIONS / "env3.yaml"))
    lines: list[str] = []
    flight = asyncio.create_task(fly_with_live_view(
        world, FlyOptions(in_process=True, speedup=10), lines.append, "127.0.0.1", 0))
    try:
        await _watch(flight, lines, tmp_path)
    finally:
        flight.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await flight


async def _watch(flight: asyncio.Task, lines: list[str], tmp_path: Path) -> None:
    async with aiohttp.ClientSession() as http, Chromium() as browser:
        async with asyncio.timeout(60):
            while not any(line.startswith("live view: ") for line in lines):
                assert not flight.done(), lines
                await asyncio.sleep(0.05)
        base = next(line for line in lines if line.startswith("live view: ")).split()[2]
        assert base.startswith("http://127.0.0.1:")
        page = await browser.open(base)
        flying = await wait_for_vehicle(
            http, base, lambda v: v["phase"] == "fly" and v["plan"] and v["position"], 90, flight)
        await page.wait_until("document.querySelector('.vehicle-card .phase')?.textContent"
                              ".startsWith('fly')")
        canvas = await page.evaluate(
            "(() => { const r = document.getElementById('map').getBoundingClientRect();"
            " return {left: r.left, top: r.top, width: r.width, height: r.height}; })()")
        extent = flying["map"]["extent_m"]
        first, positions = await screenshot_at(page, http, base)
        first_centre = assert_marker_at(first, canvas, extent, positions)
        moved_from = np.asarray(positions[-1])
        await wait_for_vehicle(http, base, lambda v: np.linalg.norm(
            np.asarray(v["position"]) - moved_from) > 150, 60, flight)
        second, positions = await screenshot_at(page, http, base)
        for index, image in enumerate((first, second), start=1):
            cv2.imwrite(str(tmp_path / f"live_view_{index}.png"), image)
        second_centre = assert_marker_at(second, canvas, extent, positions)
        assert np.linalg.norm(second_centre - first_centre) > 40
        assert page.errors() == []
        cards = await page.evaluate("document.querySelectorAll('.vehicle-card').length")
        assert cards == 1
        text = await page.evaluate("document.querySelector('.vehicle-card').innerText")
        assert "OFFBOARD" in text and " m" in text and "%" in text, text

    # The picture: the height map underneath (viridis: ground is its darkest colour), the plan
    # in white, the trail in its own colour, each where the flight is.
    left, top = int(canvas["left"]), int(canvas["top"])
    area = second[top:top + int(canvas["height"]), left:left + int(canvas["width"])].astype(int)
    ground = np.abs(area - np.array((84, 1, 68))).max(axis=2) <= 12  # viridis(0) in BGR
    white = (area >= 235).all(axis=2)
    trail = np.abs(area - np.array((160, 255, 0))).max(axis=2) <= 40  # live.js COLORS.trail
    assert ground.mean() > 0.4, f"ground covers {ground.mean():.0%} of the canvas"
    assert white.sum() > 300 and trail.sum() > 300, (white.sum(), trail.sum())
    outcome = await flight
    assert outcome.report.reached_goal, lines
    if os.environ.get("LIVE_VIEW_SCREENSHOTS"):
        for index in (1, 2):
            shutil.copy(tmp_path / f"live_view_{index}.png",
                        Path(os.environ["LIVE_VIEW_SCREENSHOTS"]) / f"live_view_{index}.png")


ZONE_BGR = (60, 20, 220)  # live.js COLORS.zone, crimson


def _zone_plan(zones: list[dict[str, Any]]) -> dict[str, Any]:
    path = [[20.0, 180.0, 10.0], [280.0, 180.0, 10.0]]  # north of every zone
    return {"waypoints": path, "chosen": "route1", "length_m": 260.0, "zones": zones,
            "candidates": [{"name": "route1", "length_m": 260.0, "path": path}]}


def _zone_pixels(image: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> tuple[int, float]:
    """In a screen box (corner, opposite corner): the pixels of the zone's colour (outline,
    label), and the share of its inner half that is hatched (reddish over viridis' blue)."""
    (x0, y0), (x1, y1) = np.sort(np.vstack(box), axis=0).astype(int)
    area = image[y0:y1, x0:x1].astype(int)
    outline = int((np.abs(area - np.array(ZONE_BGR)).max(axis=2) <= 40).sum())
    h, w = area.shape[:2]
    inner = area[h // 4:3 * h // 4, w // 4:3 * w // 4]
    hatched = float((inner[..., 2] - inner[..., 0] > 40).mean())
    return outline, hatched


def test_the_latest_plans_zones_are_drawn_in_chromium() -> None:
    asyncio.run(_zones_drawn())


async def _zones_drawn() -> None:
    from gcs_planner.core.heightmap import HeightMap
    from gcs_planner.web import LiveServer, LiveState, height_map_image

    square = {"id": "crane-3", "polygon": [[40, 40], [120, 40], [120, 120], [40, 120]],
              "floor_m": 0.0, "ceiling_m": None}
    angle = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    circle = {"id": "works", "floor_m": 6.0, "ceiling_m": 30.0,  # a floor: dashed
              "polygon": np.column_stack([220 + 30 * np.cos(angle),
                                          90 + 30 * np.sin(angle)]).tolist()}
    state = LiveState()
    state.set_map(height_map_image(HeightMap(np.zeros((200, 300), np.float32), 1.0, 120.0)))
    state.feed("uav1", "status", {"phase": "fly", "progress": 0.5, "error": None})
    state.feed("uav1", "plan", _zone_plan([square, circle]))
    async with LiveServer(state, "127.0.0.1", 0) as server, Chromium() as browser:
        page = await browser.open(server.url)
        await page.wait_until("document.getElementById('map').dataset.zones === 'crane-3 works'")
        canvas = await page.evaluate(
            "(() => { const r = document.getElementById('map').getBoundingClientRect();"
            " return {left: r.left, top: r.top, width: r.width, height: r.height}; })()")
        extent = [-0.5, 299.5, -0.5, 199.5]
        boxes = {"crane-3": (to_screen([35, 35], extent, canvas),
                             to_screen([125, 125], extent, canvas)),
                 "works": (to_screen([185, 55], extent, canvas),
                           to_screen([255, 125], extent, canvas))}
        both = await page.screenshot()
        text = await page.evaluate("document.querySelector('.vehicle-card').innerText")
        assert "crane-3, works" in text, text
        legend = await page.evaluate("document.querySelector('.legend').innerText")
        assert "keep-out zone" in legend

        state.feed("uav1", "plan", _zone_plan([square]))  # clear_zone works: a new plan
        await page.wait_until("document.getElementById('map').dataset.zones === 'crane-3'")
        await asyncio.sleep(0.3)  # the frame after it
        one = await page.screenshot()
        assert page.errors() == []

    for name, box in boxes.items():
        outline, hatched = _zone_pixels(both, box)
        assert outline > 300 and 0.1 < hatched < 0.7, (name, outline, hatched)
    outline, hatched = _zone_pixels(one, boxes["crane-3"])
    assert outline > 300 and 0.1 < hatched < 0.7, (outline, hatched)
    outline, hatched = _zone_pixels(one, boxes["works"])
    assert outline < 20 and hatched < 0.01, (outline, hatched)  # gone with its plan
    if os.environ.get("LIVE_VIEW_SCREENSHOTS"):
        cv2.imwrite(str(Path(os.environ["LIVE_VIEW_SCREENSHOTS"]) / "live_view_zones.png"), both)
