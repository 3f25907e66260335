"""Flying a verified plan: the sequencer (`sequencer.py`, the order of the phases) over the
flight's context (`context.py`), the phases (`offboard.py`, `mission_mode.py`, `landing.py`,
`outage.py`, `ground_commands.py`, `parameters.py` with the pure `tuning.py`, `outcome.py`),
two vehicle backends (`VehicleBackend` in `backend.py`: our pymavlink link in
`mavlink_backend.py`, MAVSDK in `mavsdk_backend.py`), the recorder, and where the vehicle is
(`vehicles.py`: --connect, the built-in SITL as a child process (`sitl_process.py`) or in this
process)."""

from .options import FlyOptions
from .outcome import FlightOutcome
from .recorder import FlightRecord
from .sequencer import FlightSequencer, fly

__all__ = ["FlightOutcome", "FlightRecord", "FlightSequencer", "FlyOptions", "fly"]
