"""The MQTT topic tree and Home Assistant messages, without a broker."""

from __future__ import annotations

from datetime import UTC, datetime

import orjson
import pytest

from app.notify import events
from app.notify.ha_discovery import Topics, discovery, entity_messages, image_url

TOPICS = Topics()


def test_default_topics_follow_the_contract() -> None:
    assert TOPICS.status == "objmap/status"
    assert TOPICS.ha_status == "homeassistant/status"
    assert TOPICS.event("home", events.ALARM_ANSWERED) == "objmap/home/alarm"
    assert TOPICS.event("home", events.PATROL_REQUESTED) == "objmap/home/alarm"
    assert TOPICS.event("home", events.CHANGES_DETECTED) == "objmap/home/changes"
    assert TOPICS.event("home", events.SESSION_PROCESSED) == "objmap/home/session"
    assert TOPICS.event("home", "map.rebuilt") == "objmap/home/map"  # a future type
    assert TOPICS.config("sensor", "home", "missing_objects") == \
        "homeassistant/sensor/objmap_home/missing_objects/config"


@pytest.mark.parametrize("prefix", ["", "a/#", "a/+/b", "a//b", "/a", "a/"])
def test_prefixes_with_wildcards_or_empty_levels_are_refused(prefix: str) -> None:
    with pytest.raises(ValueError, match="without wildcards"):
        Topics(prefix=prefix)


def test_site_ids_in_topics_are_slugs() -> None:
    with pytest.raises(ValueError, match="slug"):
        TOPICS.site("home/+")


def test_discovery_declares_one_device_with_four_entities() -> None:
    configs = {m.topic: orjson.loads(m.payload) for m in discovery(TOPICS, "home", "Home")}
    assert set(configs) == {
        "homeassistant/event/objmap_home/alarm/config",
        "homeassistant/event/objmap_home/changes/config",
        "homeassistant/sensor/objmap_home/missing_objects/config",
        "homeassistant/image/objmap_home/latest_change/config",
    }
    assert len({c["unique_id"] for c in configs.values()}) == 4
    assert {c["device"]["identifiers"][0] for c in configs.values()} == {"objmap_home"}
    assert all(m.retain for m in discovery(TOPICS, "home", "Home"))


def _envelope(event_type: str, data: dict[str, object]) -> dict[str, object]:
    return {"type": event_type, "timestamp": "2026-12-13T08:00:00Z", "data": data}


def test_session_processed_sets_the_retained_missing_count_ordered_by_session_start() -> None:
    payload = _envelope(events.SESSION_PROCESSED, {
        "session": {"id": "s2", "started_at": "2026-12-13T07:30:00Z"},
        "counts": {"missing": 4}, "links": {"diff": "http://x/diff"},
    })
    missing, attributes = entity_messages(TOPICS, "home", events.SESSION_PROCESSED, payload)
    assert (missing.topic, missing.payload, missing.retain) == ("objmap/home/ha/missing",
                                                                b"4", True)
    assert missing.order == datetime(2026, 12, 13, 7, 30, tzinfo=UTC)
    assert orjson.loads(attributes.payload)["url"] == "http://x/diff"


def test_an_answered_alarm_names_its_labels_for_a_notification() -> None:
    answer = {"counts": {"missing": 2}, "summary": "Missing since 07:30: laptop, handbag.",
              "changes": [{"type": "missing", "label": "laptop"},
                          {"type": "missing", "label": "handbag"},
                          {"type": "unobserved", "label": "tv"}]}
    payload = _envelope(events.ALARM_ANSWERED, {
        "alarm": {"id": "a1", "status": "answered", "answer": answer},
        "links": {"alarm": "http://x/alarms/a1"},
    })
    (message,) = entity_messages(TOPICS, "home", events.ALARM_ANSWERED, payload)
    body = orjson.loads(message.payload)
    assert message.topic == "objmap/home/ha/alarm" and not message.retain
    assert body["event_type"] == "answered"
    assert body["missing"] == ["laptop", "handbag"] and body["unobserved"] == ["tv"]
    assert body["summary"].startswith("Missing since")


def test_the_image_prefers_a_snapshot_to_the_diff_url() -> None:
    assert image_url(events.CHANGES_DETECTED, {"diff": "d"}) == "d"
    assert image_url(events.CHANGES_DETECTED, {"diff": "d", "snapshot": "s"}) == "s"
    assert image_url(events.ALARM_ANSWERED, {"alarm": "a"}) is None
    assert image_url(events.ALARM_ANSWERED, {"alarm": "a", "evidence": "e"}) == "e"

