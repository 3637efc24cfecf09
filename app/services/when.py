"""The ``since`` of ``changes?since=``: an RFC 3339 time, an ISO 8601 duration, ``yesterday``."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

import isodate

from app.errors import FieldError, Problem


def parse_since(value: str, now: datetime, zone: ZoneInfo) -> datetime:
    """The instant ``value`` names, in UTC.

    ``yesterday`` is the start of the previous calendar day in ``zone``; a duration such as
    ``P1D`` or ``PT6H`` counts back from ``now``.
    """
    text = value.strip()
    if text.lower() == "yesterday":
        local = now.astimezone(zone)
        start = datetime(local.year, local.month, local.day, tzinfo=zone) - timedelta(days=1)
        return start.astimezone(UTC)
    if text.lower() == "today":
        local = now.astimezone(zone)
        return datetime(local.year, local.month, local.day, tzinfo=zone).astimezone(UTC)
    if text[:1] in ("P", "p"):
        try:
            duration = isodate.parse_duration(text.upper())
        except (isodate.ISO8601Error, ValueError) as exc:
            raise _bad(value, f"not an ISO 8601 duration: {exc}") from exc
        try:
            return (now - duration).astimezone(UTC)
        except (OverflowError, ValueError) as exc:
            raise _bad(value, "the duration reaches before year 1") from exc
    try:
        instant = datetime.fromisoformat(text.replace("z", "Z"))
    except ValueError as exc:
        raise _bad(value, "expected an RFC 3339 time, an ISO 8601 duration or 'yesterday'") from exc
    if instant.tzinfo is None:
        raise _bad(value, "an RFC 3339 time needs a zone offset (Z or ±hh:mm)")
    try:
        return instant.astimezone(UTC)
    except (OverflowError, ValueError) as exc:
        raise _bad(value, "the time is out of range in UTC") from exc


def _bad(value: str, message: str) -> Problem:
    return Problem(
        422, "validation", "Invalid query parameter", f"since: {message} (got {value!r})",
        [FieldError("query.since", message)],
    )
