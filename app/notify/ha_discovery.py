"""What objmap publishes on MQTT: the topic tree, Home Assistant discovery configs, and the
small state messages of the entities those configs declare. Pure: no broker, no database.

Topics (``objmap`` and ``homeassistant`` are the defaults of the two prefixes)::

    objmap/status                         online / offline, retained (availability, last will)
    objmap/{site}/session                 session.processed   (the event JSON)
    objmap/{site}/changes                 changes.detected
    objmap/{site}/alarm                   patrol.requested, alarm.answered, alarm.unanswered
    objmap/{site}/ha/alarm                HA event entity: answered / unanswered / patrol_requested
    objmap/{site}/ha/changes              HA event entity: detected
    objmap/{site}/ha/missing              HA sensor: missing objects, retained
    objmap/{site}/ha/missing/attributes   its attributes (session, counts, diff URL), retained
    objmap/{site}/ha/latest_change        HA image: URL of the latest change, retained
    homeassistant/{component}/objmap_{site}/{object}/config   discovery, retained
    homeassistant/status                  HA's birth message; ``online`` republishes discovery
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import orjson

from app import __version__
from app.notify import events

ONLINE, OFFLINE = "online", "offline"
LABELS_PER_KIND = 10

# the event topic under objmap/{site}/ of each event type
EVENT_TOPICS = {
    events.SESSION_PROCESSED: "session",
    events.CHANGES_DETECTED: "changes",
    events.PATROL_REQUESTED: "alarm",
    events.ALARM_ANSWERED: "alarm",
    events.ALARM_UNANSWERED: "alarm",
}
# the HA event type of each alarm event (HA event types are plain words)
ALARM_EVENT_TYPES = {
    events.ALARM_ANSWERED: "answered",
    events.ALARM_UNANSWERED: "unanswered",
    events.PATROL_REQUESTED: "patrol_requested",
}
CHANGE_EVENT_TYPE = "detected"
# links that point at an image of a change, best first (evidence snapshots arrive with the
# perception issue); without one, the image entity holds the change's diff URL
IMAGE_LINKS = ("snapshot", "evidence", "image")

_PREFIX = re.compile(r"^[^#+/\x00]+(/[^#+/\x00]+)*$")
_SITE = re.compile(r"^[a-z0-9-]{1,63}$")


@dataclass(frozen=True)
class Message:
    """One MQTT publish. ``order``: for a retained state, the time of the fact it shows, so
    that a late retry of an older fact never overwrites a newer one."""

    topic: str
    payload: bytes
    retain: bool = False
    order: datetime | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Topics:
    """The topic tree under the two configurable prefixes."""

    prefix: str = "objmap"
    discovery: str = "homeassistant"

    def __post_init__(self) -> None:
        for name, value in (("topic prefix", self.prefix), ("discovery prefix", self.discovery)):
            if not _PREFIX.match(value):
                raise ValueError(f"MQTT {name} {value!r} must be a topic without wildcards "
                                 "(+, #) or empty levels")

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def ha_status(self) -> str:
        return f"{self.discovery}/status"

    def site(self, site_id: str) -> str:
        if not _SITE.match(site_id):
            raise ValueError(f"site id {site_id!r} is not a slug")
        return f"{self.prefix}/{site_id}"

    def event(self, site_id: str, event_type: str) -> str:
        return f"{self.site(site_id)}/{EVENT_TOPICS.get(event_type, event_type.split('.')[0])}"

    def entity(self, site_id: str, name: str) -> str:
        return f"{self.site(site_id)}/ha/{name}"

    def config(self, component: str, site_id: str, object_id: str) -> str:
        return f"{self.discovery}/{component}/{node_id(site_id)}/{object_id}/config"


def node_id(site_id: str) -> str:
    """The HA device identifier (and discovery node id) of a site."""
    return f"objmap_{site_id}"


def _json(value: Any) -> bytes:
    return orjson.dumps(value)


def discovery(topics: Topics, site_id: str, site_name: str,
              configuration_url: str | None = None) -> list[Message]:
    """The retained discovery configs of a site's device: two event entities (alarm answers,
    detected changes), a sensor (missing objects) and an image (the latest change)."""
    device: dict[str, Any] = {
        "identifiers": [node_id(site_id)], "name": f"objmap {site_name}",
        "manufacturer": "objmap", "model": "Object map", "sw_version": __version__,
    }
    if configuration_url:
        device["configuration_url"] = configuration_url
    common = {
        "availability_topic": topics.status, "payload_available": ONLINE,
        "payload_not_available": OFFLINE, "device": device,
        "origin": {"name": "objmap", "sw_version": __version__}, "qos": 1,
    }
    node = node_id(site_id)
    entities: list[tuple[str, str, dict[str, Any]]] = [
        ("event", "alarm", {
            "name": "Alarm", "icon": "mdi:shield-home",
            "state_topic": topics.entity(site_id, "alarm"),
            "event_types": list(ALARM_EVENT_TYPES.values()),
        }),
        ("event", "changes", {
            "name": "Changes", "icon": "mdi:swap-horizontal",
            "state_topic": topics.entity(site_id, "changes"),
            "event_types": [CHANGE_EVENT_TYPE],
        }),
        ("sensor", "missing_objects", {
            "name": "Missing objects", "icon": "mdi:help-box-outline",
            "state_topic": topics.entity(site_id, "missing"),
            "json_attributes_topic": topics.entity(site_id, "missing/attributes"),
            "state_class": "measurement", "unit_of_measurement": "objects",
        }),
        ("image", "latest_change", {
            "name": "Latest change", "icon": "mdi:image-search",
            "url_topic": topics.entity(site_id, "latest_change"),
        }),
    ]
    return [
        Message(topics.config(component, site_id, object_id),
                _json({**config, "unique_id": f"{node}_{object_id}", **common}), retain=True)
        for component, object_id, config in entities
    ]


def entity_messages(topics: Topics, site_id: str, event_type: str,
                    payload: dict[str, Any]) -> list[Message]:
    """The HA entity updates an event causes (besides the event JSON on its own topic)."""
    data = payload.get("data") or {}
    links = data.get("links") or {}
    order = _order(payload, data)
    out: list[Message] = []
    if event_type == events.SESSION_PROCESSED:
        counts = data.get("counts") or {}
        out.append(Message(topics.entity(site_id, "missing"),
                           str(int(counts.get("missing", 0))).encode(), retain=True, order=order))
        out.append(Message(topics.entity(site_id, "missing/attributes"), _json({
            "session": data.get("session"), "previous_session": data.get("previous_session"),
            "counts": counts, "url": links.get("diff") or links.get("session"),
        }), retain=True, order=order))
    elif event_type == events.CHANGES_DETECTED:
        changes = data.get("changes") or []
        out.append(Message(topics.entity(site_id, "changes"), _json({
            "event_type": CHANGE_EVENT_TYPE, "session": data.get("session"),
            "counts": data.get("counts"), **_labels(changes), "url": links.get("diff"),
        })))
    elif event_type in ALARM_EVENT_TYPES:
        alarm = data.get("alarm") or {}
        answer = alarm.get("answer") or {}
        summary: dict[str, Any] = {
            "event_type": ALARM_EVENT_TYPES[event_type], "alarm_id": alarm.get("id"),
            "status": alarm.get("status"), "fired_at": alarm.get("fired_at"),
            "source": alarm.get("source"), "url": links.get("alarm"),
        }
        if answer:
            summary["counts"] = answer.get("counts")
            summary.update(_labels(answer.get("changes") or [], with_unobserved=True))
            if isinstance(answer.get("summary"), str):  # the answer's text for a phone
                summary["summary"] = answer["summary"]
        out.append(Message(topics.entity(site_id, "alarm"), _json(summary)))
    image = image_url(event_type, links)
    if image is not None:
        out.append(Message(topics.entity(site_id, "latest_change"), image.encode(),
                           retain=True, order=order))
    return out


def image_url(event_type: str, links: dict[str, Any]) -> str | None:
    """The best picture of a change an event links to: a snapshot when there is one, else
    (for detected changes) the diff document's URL."""
    for key in IMAGE_LINKS:
        if isinstance(links.get(key), str):
            return str(links[key])
    if event_type == events.CHANGES_DETECTED and isinstance(links.get("diff"), str):
        return str(links["diff"])
    return None


def _labels(changes: list[Any], *, with_unobserved: bool = False) -> dict[str, list[str]]:
    """Labels per change type, at most ``LABELS_PER_KIND`` each (ranked lists keep the
    head), so an HA notification can name them."""
    kinds = ("missing", "new", "moved") + (("unobserved",) if with_unobserved else ())
    found: dict[str, list[str]] = {kind: [] for kind in kinds}
    for change in changes:
        if not isinstance(change, dict):
            continue
        kind, label = change.get("type"), change.get("label")
        if kind in found and isinstance(label, str) and len(found[kind]) < LABELS_PER_KIND:
            found[kind].append(label)
    return found


def _order(payload: dict[str, Any], data: dict[str, Any]) -> datetime | None:
    """The time of the fact an event reports: its session's start, else the event's time."""
    session = data.get("session") or {}
    for value in (session.get("started_at"), payload.get("timestamp")):
        if isinstance(value, str):
            try:
                at = datetime.fromisoformat(value)
            except ValueError:
                continue
            return at if at.tzinfo else at.replace(tzinfo=UTC)
    return None
