"""The retry schedule: parsed durations, jittered waits, Retry-After, the end of it."""

from __future__ import annotations

import random
from datetime import UTC, datetime, timedelta

import pytest

from app.notify.retry import next_attempt, parse_schedule

NOW = datetime(2026, 12, 14, 8, 0, tzinfo=UTC)


def test_schedule_parses_units() -> None:
    assert parse_schedule("5s, 5m,30m,2h,1d,250ms") == (5.0, 300.0, 1800.0, 7200.0, 86400.0,
                                                        0.25)
    assert parse_schedule("") == ()


@pytest.mark.parametrize("text", ["5", "5x", "s5", "-5s", "5s,,x"])
def test_bad_schedule_step_is_refused(text: str) -> None:
    with pytest.raises(ValueError, match="not a duration"):
        parse_schedule(text)


def test_waits_follow_the_schedule_within_the_jitter() -> None:
    schedule = (5.0, 300.0, 1800.0)
    rng = random.Random(1)
    for failed, step in enumerate(schedule, start=1):
        for _ in range(50):
            at = next_attempt(schedule, failed, NOW, rng=rng)
            assert at is not None
            wait = (at - NOW).total_seconds()
            assert step * 0.8 <= wait <= step * 1.2
    waits = {next_attempt(schedule, 1, NOW, rng=rng) for _ in range(20)}
    assert len(waits) > 10, "jitter spreads the retries"


def test_schedule_ends_unless_forever() -> None:
    schedule = (1.0, 2.0)
    assert next_attempt(schedule, 3, NOW) is None
    at = next_attempt(schedule, 10, NOW, forever=True, jitter=0.0)
    assert at == NOW + timedelta(seconds=2.0)
    assert next_attempt((), 1, NOW, forever=True) is None


def test_retry_after_is_honoured_when_longer() -> None:
    assert next_attempt((5.0,), 1, NOW, retry_after=120.0) == NOW + timedelta(seconds=120)
    short = next_attempt((5.0,), 1, NOW, retry_after=1.0, jitter=0.0)
    assert short == NOW + timedelta(seconds=5)
