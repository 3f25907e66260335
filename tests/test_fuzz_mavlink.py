"""Fuzzing the MAVLink parsers and handlers of the agent and the stub, with a fixed seed.

Cases: random bytes, bit-flipped and truncated valid frames, frames with a valid CRC and a
random payload (MAVLink 1 and 2), random message ids, random signature blocks, every dialect
message with random field values (NaN, inf, huge, random integers) addressed to the vehicle,
and concatenations of these. They go to the agent's link (FrameParser, the connection's
dispatch with its Telemetry and the foreign-command watch listening) as if from the vehicle,
and to the stub's endpoint parser and handlers as if from a ground station, both on virtual
time. Passing: no exception (a listener failure the link logs counts too), no case that does
not return, and afterwards the legitimate exchange works (a command, a mission upload and
readback). bench/fuzz_bench.py runs the same for longer and prints cases / crashes / hangs.
"""

from __future__ import annotations

import pytest
from helpers.fuzz_mavlink import KINDS, SEED, FuzzFrames, fuzz_both
from pymavlink.dialects.v20 import ardupilotmega as M

pytestmark = pytest.mark.timeout(120)


def test_fuzzed_frames_crash_nothing_and_the_link_still_works() -> None:
    result = fuzz_both(SEED, 4000)
    assert result.cases == 4000 and set(result.by_kind) == set(KINDS)
    assert result.crashes == [], result.crashes[:3]
    assert result.hangs == []
    assert result.exchange_ok


def test_random_fields_reach_the_handlers() -> None:
    """The generator is worth something: most random-field messages decode, addressed to the
    vehicle, and the stub takes them (so its handlers are exercised, not just the parser)."""
    frames = FuzzFrames(SEED)
    parser = M.MAVLink(None)
    decoded = [m for data in frames.valid for m in parser.parse_buffer(data) or []
               if m.get_type() != "BAD_DATA"]
    assert len(decoded) >= 28 and all(m.get_srcSystem() == 255 for m in decoded)
    assert sum(getattr(m, "target_system", 1) == 1 for m in decoded) >= 25
