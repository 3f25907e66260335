"""The live view: a web page showing every vehicle's map, plans, position and trail, live.

`LiveState` (state.py) holds what the ground channel said about each vehicle; `LiveServer`
(server.py, aiohttp) serves the page and a JSON/WebSocket API over it; feeds fill it from an
MQTT broker (mqtt_feed.py) or from a flight in this process (flight.py, `fly --web`).
"""

from .maps import height_map_image
from .server import ListenError, LiveServer
from .state import LiveState, MapImage

__all__ = ["ListenError", "LiveServer", "LiveState", "MapImage", "height_map_image"]
