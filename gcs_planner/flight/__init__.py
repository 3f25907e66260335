"""Flying a verified plan: one sequencer (`sequencer.py`) over two vehicle backends
(`VehicleBackend`: our pymavlink link in `mavlink_backend.py`, MAVSDK in `mavsdk_backend.py`),
the recorder, and where the vehicle is (`vehicles.py`: --connect, the built-in SITL as a child
process or in this process)."""

from .options import FlyOptions
from .recorder import FlightRecord
from .sequencer import FlightOutcome, FlightSequencer, fly

__all__ = ["FlightOutcome", "FlightRecord", "FlightSequencer", "FlyOptions", "fly"]
