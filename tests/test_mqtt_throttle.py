"""The bridge's telemetry rule on an injected clock: at most rate_hz, latest wins, no backlog."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_planner.mqtt.throttle import EARLY_S, LatestThrottle


def test_first_value_goes_at_once_then_the_latest_once_a_period() -> None:
    throttle = LatestThrottle[int](10.0)
    assert throttle.wait_s(0.0) is None and throttle.take(0.0) is None  # nothing pending
    throttle.offer(1)
    assert throttle.wait_s(5.0) == 0.0 and throttle.take(5.0) == 1
    assert throttle.wait_s(5.01) is None and throttle.take(5.2) is None  # never repeated
    throttle.offer(2)
    throttle.offer(3)
    assert throttle.wait_s(5.04) == pytest.approx(0.06)
    assert throttle.take(5.04) is None and throttle.take(5.0999) is None
    throttle.offer(4)
    assert throttle.take(5.1) == 4  # 2 and 3 were replaced, not queued
    assert throttle.take(9.0) is None
    throttle.offer(5)
    assert throttle.wait_s(9.0) == 0.0 and throttle.take(9.0) == 5  # quiet for long: at once


@pytest.mark.parametrize("rate_hz", [0.0, -1.0, float("nan")])
def test_a_rate_must_be_positive(rate_hz: float) -> None:
    with pytest.raises(ValueError):
        LatestThrottle(rate_hz)


def test_a_sender_waking_when_told_sends_the_latest_at_exactly_the_rate() -> None:
    # Offers at irregular times averaging 50 Hz for 20 s; a sender that wakes at each offer
    # and when wait_s said, as MqttBridge's telemetry task does.
    offers = np.cumsum(np.random.default_rng(3).uniform(0.0, 0.04, 1000))
    throttle = LatestThrottle[int](7.0)
    sent: list[tuple[float, int | None]] = []
    wake = None
    for number, t in enumerate(offers):
        if wake is not None and wake <= t:  # the sender's timer fires before this offer
            sent.append((wake, throttle.take(wake)))
            wake = None
        throttle.offer(number)
        wait = throttle.wait_s(t)
        if wait == 0.0:
            sent.append((t, throttle.take(t)))
        elif wake is None:
            wake = t + wait
    assert wake is not None  # the last offers are still pending: the timer sends the latest
    sent.append((wake, throttle.take(wake)))
    times = np.array([t for t, _ in sent])
    numbers = [n for _, n in sent]
    assert np.diff(times).min() >= 1 / 7.0 - EARLY_S  # never faster than the rate
    assert len(sent) == pytest.approx(7.0 * offers[-1], abs=2)  # and not slower either
    assert numbers == sorted(set(numbers))  # each sample once, in order, none lost to None
    for t, number in sent:  # the latest offered by then: skipped ones are gone for good
        assert number == np.searchsorted(offers, t, side="right") - 1
    assert numbers[-1] == len(offers) - 1


def test_a_wake_up_a_hair_early_still_takes() -> None:
    throttle = LatestThrottle[str](4.0)
    throttle.offer("a")
    assert throttle.take(100.0) == "a"
    throttle.offer("b")
    deadline = 100.0 + throttle.wait_s(100.0)
    assert throttle.take(deadline - 1e-9) == "b"  # a timer run within the clock's resolution
    throttle.offer("c")
    assert throttle.take(deadline + 0.2) is None  # but not a real 0.05 s early
