"""When to try a failed delivery again: a Svix-like schedule with jitter.

The schedule lists the waits after the 1st, 2nd, ... failed attempt (``5s,5m,30m,2h``);
after the last one the delivery fails for good. A receiver's ``Retry-After`` is honoured
when it asks for longer than the schedule would wait.
"""

from __future__ import annotations

import random
import re
from datetime import datetime, timedelta

_UNITS = {"ms": 0.001, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
_STEP = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(ms|s|m|h|d)\s*$")


def parse_schedule(text: str) -> tuple[float, ...]:
    """``"5s,5m,30m"`` as seconds; an empty text means no retries."""
    steps: list[float] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        match = _STEP.match(part)
        if match is None:
            raise ValueError(f"retry step {part!r} is not a duration like 5s, 30m or 2h")
        steps.append(float(match.group(1)) * _UNITS[match.group(2)])
    return tuple(steps)


def next_attempt(schedule: tuple[float, ...], failed_attempts: int, now: datetime,
                 retry_after: float | None = None, *, forever: bool = False,
                 rng: random.Random | None = None, jitter: float = 0.2) -> datetime | None:
    """The time of the next attempt after ``failed_attempts`` failures, or None when the
    schedule is used up (with ``forever``, its last step repeats instead). The wait is the
    schedule's step times a factor drawn uniformly in [1 - jitter, 1 + jitter], so that
    many failed deliveries do not return together."""
    if failed_attempts < 1 or not schedule:
        return None
    if failed_attempts > len(schedule) and not forever:
        return None
    draw = (rng or random).uniform(1.0 - jitter, 1.0 + jitter)
    wait = schedule[min(failed_attempts, len(schedule)) - 1] * draw
    if retry_after is not None:
        wait = max(wait, retry_after)
    return now + timedelta(seconds=wait)
