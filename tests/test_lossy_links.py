"""Mission upload and read-back over a lossy link (issue 11 item 3), a few runs of
bench/lossy_link_bench.py on virtual time with a fixed seed: what `fly` reports as uploaded
is what the stub stores (checked on the stub, not through the link); the rest is reported
failed (and `fly` stops there). The benchmark runs 100 per flavor."""

from __future__ import annotations

import sys

import pytest
from helpers import REPO

from gcs_planner.link.clock import run_virtual
from sitl_stub.transport import FaultSettings

sys.path.insert(0, str(REPO / "bench"))
from lossy_link_bench import uploads  # noqa: E402


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_uploads_at_30_percent_loss_duplication_and_reordering_are_right_or_failed(
        flavor: str) -> None:
    counts = run_virtual(uploads(flavor, 4, FaultSettings(0.3, 0.1, 0.1), seed=3,
                                 max_items=15))
    assert counts.tried == 4 and counts.wrong_accepted == 0 and counts.hung == 0, counts
    assert counts.succeeded >= 3, counts


def test_uploads_that_cannot_get_through_are_reported_failed_never_accepted() -> None:
    counts = run_virtual(uploads("px4", 4, FaultSettings(0.7, 0.2, 0.2), seed=5,
                                 max_items=15, mission_retries=1))
    assert counts.wrong_accepted == 0 and counts.hung == 0, counts
    assert counts.reported_failed >= 1, counts
