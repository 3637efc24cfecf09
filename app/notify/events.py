"""Event types, their envelope ``{type, timestamp, data}`` and the size bound of a payload.

Payloads stay under ``MAX_PAYLOAD_BYTES`` (20 kB): long change lists are cut, with the
total count and a link to the full document kept, and images are always links.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import orjson

from app.notify.link_signing import LinkSigner
from app.settings import Settings

SESSION_PROCESSED = "session.processed"
CHANGES_DETECTED = "changes.detected"
PATROL_REQUESTED = "patrol.requested"
ALARM_ANSWERED = "alarm.answered"
ALARM_UNANSWERED = "alarm.unanswered"
TYPES = (SESSION_PROCESSED, CHANGES_DETECTED, PATROL_REQUESTED, ALARM_ANSWERED,
         ALARM_UNANSWERED)

MAX_PAYLOAD_BYTES = 20_000


@dataclass(frozen=True)
class EventSettings:
    """What event producers need: the public base URL for links, whether MQTT is on, the
    time zone of texts meant for people (alarm summaries), and the signer of snapshot
    links that receivers open without a token."""

    base_url: str = "http://127.0.0.1:8000"
    mqtt: bool = False
    timezone: str = "UTC"
    signer: LinkSigner | None = None

    @classmethod
    def from_settings(cls, settings: Settings) -> EventSettings:
        return cls(base_url=settings.public_url, mqtt=bool(settings.mqtt_url),
                   timezone=settings.timezone, signer=LinkSigner.from_settings(settings))

    def link(self, path: str) -> str:
        return self.base_url.rstrip("/") + path

    @property
    def zone(self) -> ZoneInfo:
        return ZoneInfo(self.timezone)


def timestamp(value: datetime) -> str:
    return value.isoformat().replace("+00:00", "Z")


def envelope(event_type: str, data: dict[str, Any], at: datetime) -> dict[str, Any]:
    """The delivered document (CONTRACT.md "Notifications"), bounded in size."""
    return fit({"type": event_type, "timestamp": timestamp(at), "data": data})


def size(payload: dict[str, Any]) -> int:
    return len(orjson.dumps(payload))


def fit(payload: dict[str, Any], limit: int = MAX_PAYLOAD_BYTES) -> dict[str, Any]:
    """Cut the longest ``changes`` lists until the payload fits; mark what was cut.

    Change lists are already ranked (most important first), so the cut keeps the head.
    A caller's alarm ``details`` too large to leave room is dropped first (marked
    ``details_truncated``; the alarm's document keeps them). The cut is made on a copy:
    the documents given (an alarm's stored answer) stay whole.
    """
    if size(payload) <= limit:
        return payload
    payload = orjson.loads(orjson.dumps(payload))
    for holder in _holders(payload, "details", dict):
        if size(holder["details"]) > limit // 4:
            holder["details"], holder["details_truncated"] = None, True
    lists = _holders(payload, "changes", list)
    for holder in lists:
        holder["changes_total"] = len(holder["changes"])
    while size(payload) > limit:
        longest = max(lists, key=lambda h: len(h["changes"]), default=None)
        if longest is None or not longest["changes"]:
            raise ValueError(f"event payload of {size(payload)} bytes cannot be cut to {limit}")
        keep = len(longest["changes"]) // 2
        longest["changes"] = longest["changes"][:keep]
        longest["truncated"] = True
    return payload


def _holders(node: Any, key: str, kind: type) -> list[dict[str, Any]]:
    """Every dict in ``node`` whose ``key`` holds a value of type ``kind``."""
    found: list[dict[str, Any]] = []
    if isinstance(node, dict):
        if isinstance(node.get(key), kind):
            found.append(node)
        for value in node.values():
            found.extend(_holders(value, key, kind))
    elif isinstance(node, list):
        for value in node:
            found.extend(_holders(value, key, kind))
    return found
