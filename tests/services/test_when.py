"""``since`` parsing: RFC 3339, ISO 8601 durations, ``yesterday`` in the configured zone."""

from __future__ import annotations

from datetime import UTC, datetime
from zoneinfo import ZoneInfo

import pytest

from app.errors import Problem
from app.services.when import parse_since

NOW = datetime(2026, 12, 14, 3, 30, tzinfo=UTC)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("2026-12-13T07:30:00Z", datetime(2026, 12, 13, 7, 30, tzinfo=UTC)),
        ("2026-12-13T08:30:00+01:00", datetime(2026, 12, 13, 7, 30, tzinfo=UTC)),
        ("P1D", datetime(2026, 12, 13, 3, 30, tzinfo=UTC)),
        ("PT6H", datetime(2026, 12, 13, 21, 30, tzinfo=UTC)),
        ("P1DT30M", datetime(2026, 12, 13, 3, 0, tzinfo=UTC)),
        ("yesterday", datetime(2026, 12, 13, 0, 0, tzinfo=UTC)),
    ],
)
def test_forms(text: str, expected: datetime) -> None:
    assert parse_since(text, NOW, ZoneInfo("UTC")) == expected


def test_yesterday_is_a_local_calendar_day() -> None:
    # 03:30 UTC is already 14 Dec in Tokyo (12:30) but still 13 Dec in Los Angeles (19:30)
    assert parse_since("yesterday", NOW, ZoneInfo("Asia/Tokyo")) == datetime(
        2026, 12, 12, 15, 0, tzinfo=UTC)
    assert parse_since("yesterday", NOW, ZoneInfo("America/Los_Angeles")) == datetime(
        2026, 12, 12, 8, 0, tzinfo=UTC)


@pytest.mark.parametrize("text", ["soon", "P", "PXD", "2026-12-13T07:30:00", "2026-13-01T00:00Z",
                                  "P999999999D", "P99999Y", "9999-12-31T23:59:59-01:00"])
def test_invalid_values_name_the_parameter(text: str) -> None:
    with pytest.raises(Problem) as caught:
        parse_since(text, NOW, ZoneInfo("UTC"))
    assert caught.value.status == 422
    assert caught.value.errors[0].location == "query.since"
