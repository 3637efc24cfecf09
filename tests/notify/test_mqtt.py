"""The MQTT channel against real Mosquitto brokers, through the real outbox and dispatcher
on a real SQLite database.

Tests on the shared broker (127.0.0.1:1883) use their own site ids, or their own topic
prefixes, and clear what they retained; outages and restarts use a private broker.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import orjson
import pytest
from sqlalchemy import select

from app.db import outbox, sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.db.models import Alarm, Delivery, SessionRecord
from app.notify.dispatcher import Dispatcher
from app.notify.events import EventSettings
from app.notify.ha_discovery import Topics, discovery
from app.notify.mqtt import BrokerUrl, MqttChannel
from app.services import events as service_events
from tests.conftest import REPO, make_settings
from tests.notify.mosquitto import (
    SHARED_HOST,
    SHARED_PORT,
    Broker,
    Listener,
    private_broker,
    require_shared_broker,
    until,
)

__all__ = ["private_broker"]  # the fixture, imported for pytest

BASE = "http://objmap.test"
CTX = EventSettings(base_url=BASE, mqtt=True)
T0 = datetime(2026, 12, 13, 7, 30, tzinfo=UTC)
SHARED = f"mqtt://{SHARED_HOST}:{SHARED_PORT}"


@pytest.fixture(scope="module")
def template_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One migrated SQLite file per module; each test works on a copy (fast, isolated)."""
    path = tmp_path_factory.mktemp("mqtt-template") / "objmap.db"
    upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture
def db_url(tmp_path: Path, template_db: Path) -> str:
    path = tmp_path / "objmap.db"
    shutil.copy(template_db, path)
    return f"sqlite:///{path}"


@pytest.fixture
def database(db_url: str) -> Iterator[Database]:
    db = Database.connect(db_url)
    yield db
    db.dispose()


@pytest.fixture
def shared_url() -> str:
    return require_shared_broker()


@pytest.fixture
def channels(tmp_path: Path, db_url: str,
             database: Database) -> Iterator[Callable[..., MqttChannel]]:
    """Make started channels on this test's database; at the end all are stopped and
    what they retained on the shared broker is cleared."""
    made: list[tuple[str, MqttChannel]] = []

    def make(url: str, **overrides: Any) -> MqttChannel:
        settings = make_settings(tmp_path, db_url, mqtt_url=url, public_url=BASE,
                                 mqtt_timeout_seconds=3.0, **overrides)
        channel = MqttChannel(database, settings, reconnect_delay=(1, 1))
        made.append((url, channel))
        channel.start()
        return channel

    yield make
    for _, channel in made:
        channel.stop()
    on_shared = [channel for url, channel in made if url == SHARED]
    if on_shared:  # private brokers go with their test
        with database.reading() as db:
            site_ids = [site.id for site in sites.list_all(db)]
        Listener(SHARED).close(also=tuple(
            t for channel in on_shared for t in retained_topics(channel.topics, site_ids)))


def retained_topics(topics: Topics, site_ids: list[str]) -> list[str]:
    """Every topic a channel leaves retained: its status, and each site's discovery configs
    and entity states."""
    found = [topics.status]
    for site_id in site_ids:
        found += [m.topic for m in discovery(topics, site_id, site_id)]
        found += [topics.entity(site_id, name)
                  for name in ("missing", "missing/attributes", "latest_change")]
    return found


def slug() -> str:
    return f"mqtt-{uuid.uuid4().hex[:10]}"


def prefix() -> str:
    return f"objmap-test-{uuid.uuid4().hex[:10]}"


def add_site(database: Database, site_id: str, name: str = "Home") -> None:
    with database.writing() as db:
        sites.create(db, site_id, name, 0.3)


def session(number: int) -> SessionRecord:
    return SessionRecord(id=f"ses{number}", name=f"patrol {number}",
                         started_at=T0 + timedelta(hours=number))


def diff(missing: int = 2) -> dict[str, Any]:
    changes = [{"type": "missing", "object_id": str(i), "label": f"thing{i}", "before": None,
                "after": None, "probability": 0.2} for i in range(missing)]
    changes.append({"type": "moved", "object_id": "9", "label": "cup", "before": None,
                    "after": None, "probability": 0.6})
    counts = {"new": 0, "missing": missing, "moved": 1, "unobserved": 1, "unchanged": 5}
    return {"counts": counts, "changes": changes}


def alarm(site_id: str, status: str, answer: dict[str, Any] | None = None) -> Alarm:
    return Alarm(id=f"alm-{status}", site_id=site_id, fired_at=T0, source="hall sensor",
                 kind=None, details=None, status=status, answer=answer, answered_at=None)


def emit_all(database: Database, site_id: str) -> None:
    """Every event type, through the service's own builders."""
    with database.writing() as db:
        service_events.session_processed(db, CTX, site_id, session(2), session(1), diff())
        service_events.patrol_requested(db, CTX, alarm(site_id, "waiting"), session(1))
        answer = {"counts": {"missing": 1}, "changes": [
            {"type": "missing", "label": "laptop"}, {"type": "unobserved", "label": "tv"}]}
        service_events.alarm_answered(db, CTX, alarm(site_id, "answered", answer),
                                      session(1), session(2))
        service_events.alarm_unanswered(db, CTX, alarm(site_id, "unanswered"), session(1))


def drain(dispatcher: Dispatcher, database: Database, timeout: float = 5.0) -> None:
    """Run the dispatcher until no MQTT delivery is pending."""
    def done() -> bool:
        dispatcher.run_once()
        with database.reading() as db:
            return outbox.pending_count(db, outbox.MQTT) == 0
    until(done, timeout, "every MQTT delivery sent")


def mqtt_event_ids(database: Database) -> set[str]:
    with database.reading() as db:
        return set(db.scalars(select(Delivery.event_id).where(Delivery.channel == outbox.MQTT)))


def json_of(message: Any) -> Any:
    return orjson.loads(message.payload)


def test_broker_urls() -> None:
    assert BrokerUrl.parse("mqtt://broker") == BrokerUrl("broker", 1883, False)
    assert BrokerUrl.parse("mqtts://broker") == BrokerUrl("broker", 8883, True)
    url = BrokerUrl.parse("mqtt://ha%40home:p%3Ass@10.0.0.2:1884")
    assert (url.username, url.password, url.port) == ("ha@home", "p:ss", 1884)
    assert "p:ss" not in str(url) and "p:ss" not in repr(url)
    for bad in ("http://broker", "mqtt://broker/topic", "mqtt://:1883", "mqtt://b:x"):
        with pytest.raises(ValueError, match="OBJMAP_MQTT_URL"):
            BrokerUrl.parse(bad)
    with pytest.raises(ValueError) as refused:
        BrokerUrl.parse("tcp://user:secret@broker")
    assert "secret" not in str(refused.value)


# -- discovery ------------------------------------------------------------------------------


def test_discovery_configs_are_retained_for_every_site(
        shared_url: str, database: Database, channels: Callable[..., MqttChannel]) -> None:
    first, second = slug(), slug()
    add_site(database, first, "Home")
    add_site(database, second, "Office")
    patterns = [f"homeassistant/+/objmap_{s}/+/config" for s in (first, second)]
    live = Listener(shared_url, *patterns)
    retained: Listener | None = None
    try:
        channel = channels(shared_url)
        until(lambda: len(live.matching(lambda m: bool(m.payload))) >= 8, 5.0,
              "8 discovery configs")
        channel.stop()  # what HA finds later comes from the broker's retained store
        retained = Listener(shared_url, *patterns)
        configs = until(lambda: {m.topic: m for m in retained.received if m.payload}
                        if len(retained.received) >= 8 else None, 5.0, "8 retained configs")
        assert all(m.retain for m in configs.values())
        for site_id, name in ((first, "Home"), (second, "Office")):
            node = f"objmap_{site_id}"
            mine = {t.split("/")[1] + "/" + t.split("/")[3]: json_of(m)
                    for t, m in configs.items() if t.split("/")[2] == node}
            assert set(mine) == {"event/alarm", "event/changes", "sensor/missing_objects",
                                 "image/latest_change"}
            for config in mine.values():
                assert config["device"]["identifiers"] == [node]
                assert config["device"]["name"] == f"objmap {name}"
                assert config["availability_topic"] == "objmap/status"
                assert config["unique_id"].startswith(node + "_")
            assert mine["event/alarm"]["state_topic"] == f"objmap/{site_id}/ha/alarm"
            assert mine["event/alarm"]["event_types"] == ["answered", "unanswered",
                                                          "patrol_requested"]
            assert mine["event/changes"]["event_types"] == ["detected"]
            assert mine["sensor/missing_objects"]["state_topic"] == f"objmap/{site_id}/ha/missing"
            assert mine["image/latest_change"]["url_topic"] == \
                f"objmap/{site_id}/ha/latest_change"
    finally:
        live.close()
        if retained is not None:
            retained.close()


def test_a_site_created_after_start_is_announced_with_its_first_event(
        shared_url: str, database: Database, channels: Callable[..., MqttChannel],
        tmp_path: Path, db_url: str) -> None:
    topics = prefix()
    channel = channels(shared_url, mqtt_topic_prefix=topics)
    until(lambda: channel.announcements, 5.0, "the channel connected and announced")
    site_id = slug()
    listener = Listener(shared_url, f"homeassistant/+/objmap_{site_id}/+/config",
                        f"{topics}/{site_id}/#")
    try:
        add_site(database, site_id)
        with database.writing() as db:
            service_events.patrol_requested(db, CTX, alarm(site_id, "waiting"), None)
        drain(Dispatcher(database, make_settings(tmp_path, db_url), [channel]), database)
        listener.wait(f"{topics}/{site_id}/alarm")
        configs = listener.matching(lambda m: m.topic.endswith("/config"))
        assert len(configs) == 4
        assert json_of(configs[0])["availability_topic"] == f"{topics}/status"
    finally:
        listener.close()


def test_discovery_is_republished_when_home_assistant_comes_online(
        shared_url: str, database: Database, channels: Callable[..., MqttChannel]) -> None:
    site_id, topics, ha = slug(), prefix(), prefix()
    add_site(database, site_id)
    listener = Listener(shared_url, f"{ha}/+/objmap_{site_id}/+/config", f"{topics}/status")
    try:
        channels(shared_url, mqtt_topic_prefix=topics, mqtt_discovery_prefix=ha)
        until(lambda: len(listener.matching(lambda m: m.topic.endswith("/config"))) == 4,
              5.0, "the first discovery")
        listener.publish(f"{ha}/status", "online")  # HA's birth message after its restart
        until(lambda: len(listener.matching(lambda m: m.topic.endswith("/config"))) == 8,
              5.0, "discovery again")
        assert listener.on(f"{topics}/status")[-1].payload == b"online"
    finally:
        listener.close(also=(f"{ha}/status",))


# -- events ---------------------------------------------------------------------------------


def test_events_arrive_on_their_topics_with_home_assistant_entity_updates(
        shared_url: str, database: Database, channels: Callable[..., MqttChannel],
        tmp_path: Path, db_url: str) -> None:
    site_id = slug()
    add_site(database, site_id)
    listener = Listener(shared_url, f"objmap/{site_id}/#",
                        f"homeassistant/+/objmap_{site_id}/+/config")
    try:
        channel = channels(shared_url)
        emit_all(database, site_id)
        drain(Dispatcher(database, make_settings(tmp_path, db_url), [channel]), database)
        site = f"objmap/{site_id}"
        ids = mqtt_event_ids(database)
        assert len(ids) == 5  # session.processed, changes.detected and three alarm events

        (processed,) = listener.wait(f"{site}/session")
        body = json_of(processed)
        assert body["type"] == "session.processed" and body["id"] in ids
        assert body["data"]["counts"]["missing"] == 2 and "timestamp" in body
        (changes,) = listener.wait(f"{site}/changes")
        assert json_of(changes)["data"]["links"]["diff"].startswith(BASE)
        alarms = listener.wait(f"{site}/alarm", 3)
        assert sorted(json_of(m)["type"] for m in alarms) == [
            "alarm.answered", "alarm.unanswered", "patrol.requested"]
        assert {json_of(m)["id"] for m in [processed, changes, *alarms]} == ids

        ha_alarms = {a["event_type"]: a for a in map(json_of, listener.wait(f"{site}/ha/alarm", 3))}
        assert set(ha_alarms) == {"patrol_requested", "answered", "unanswered"}
        answered = ha_alarms["answered"]
        assert answered["missing"] == ["laptop"] and answered["unobserved"] == ["tv"]
        assert answered["url"] == f"{BASE}/api/v1/sites/{site_id}/alarms/alm-answered"
        (ha_changes,) = [json_of(m) for m in listener.wait(f"{site}/ha/changes")]
        assert ha_changes["event_type"] == "detected"
        assert ha_changes["missing"] == ["thing0", "thing1"] and ha_changes["moved"] == ["cup"]

        # the retained states, as HA reads them when it subscribes later
        later = Listener(shared_url, f"{site}/ha/#")
        try:
            states = until(lambda: {m.topic: m for m in later.received}
                           if len(later.received) >= 3 else None, 5.0, "3 retained states")
        finally:
            later.close(clear=False)
        assert set(states) == {f"{site}/ha/missing", f"{site}/ha/missing/attributes",
                               f"{site}/ha/latest_change"}
        assert all(m.retain for m in states.values())
        assert states[f"{site}/ha/missing"].payload == b"2"
        assert json_of(states[f"{site}/ha/missing/attributes"])["session"]["id"] == "ses2"
        assert states[f"{site}/ha/latest_change"].payload.decode() == \
            f"{BASE}/api/v1/sites/{site_id}/diff?from=ses1&to=ses2"
    finally:
        listener.close()


def test_an_older_session_does_not_overwrite_the_retained_missing_count(
        shared_url: str, database: Database, channels: Callable[..., MqttChannel],
        tmp_path: Path, db_url: str) -> None:
    site_id, topics = slug(), prefix()
    add_site(database, site_id)
    listener = Listener(shared_url, f"{topics}/{site_id}/#")
    try:
        channel = channels(shared_url, mqtt_topic_prefix=topics)
        dispatcher = Dispatcher(database, make_settings(tmp_path, db_url), [channel])
        with database.writing() as db:  # the newer session first, then a late upload
            service_events.session_processed(db, CTX, site_id, session(5), session(4), diff(3))
        drain(dispatcher, database)
        with database.writing() as db:
            service_events.session_processed(db, CTX, site_id, session(3), session(2), diff(1))
        drain(dispatcher, database)
        listener.wait(f"{topics}/{site_id}/session", 2)
        assert [m.payload for m in listener.on(f"{topics}/{site_id}/ha/missing")] == [b"3"]
    finally:
        listener.close()


# -- last will and outages (private brokers where the broker itself must fail) ---------------


def run_channel_process(url: str, topics: str, db_url: str,
                        tmp_path: Path) -> subprocess.Popen[bytes]:
    """An MQTT channel alone in a process, to be killed."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
    env.update({"OBJMAP_MQTT_URL": url, "OBJMAP_MQTT_TOPIC_PREFIX": topics,
                "OBJMAP_DATABASE_URL": db_url, "OBJMAP_DATA_DIR": str(tmp_path / "data")})
    script = ("import time\n"
              "from app.db.database import Database\n"
              "from app.notify.mqtt import MqttChannel\n"
              "from app.settings import Settings\n"
              "s = Settings()\n"
              "MqttChannel(Database.connect(s.resolved_database_url), s).start()\n"
              "time.sleep(60)\n")
    return subprocess.Popen([sys.executable, "-c", script], env=env, cwd=REPO)


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    started: list[subprocess.Popen[bytes]] = []
    yield started
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)


def kill(proc: subprocess.Popen[bytes]) -> None:
    proc.send_signal(signal.SIGKILL)  # no DISCONNECT: the broker sends the last will
    proc.wait(5.0)


def statuses(listener: Listener, topics: str) -> list[bytes]:
    return [m.payload for m in listener.on(f"{topics}/status")]


def test_last_will_marks_objmap_offline_when_its_process_dies(
        shared_url: str, db_url: str, tmp_path: Path,
        processes: list[subprocess.Popen[bytes]]) -> None:
    topics = prefix()
    listener = Listener(shared_url, f"{topics}/status")
    try:
        processes.append(run_channel_process(shared_url, topics, db_url, tmp_path))
        until(lambda: b"online" in statuses(listener, topics), 15.0, "objmap online")
        kill(processes[0])
        until(lambda: statuses(listener, topics)[-1] == b"offline", 5.0, "the last will")
    finally:
        listener.close()


def test_a_process_still_delivering_puts_online_back_when_another_dies(
        shared_url: str, db_url: str, tmp_path: Path, channels: Callable[..., MqttChannel],
        processes: list[subprocess.Popen[bytes]]) -> None:
    topics = prefix()
    listener = Listener(shared_url, f"{topics}/status")
    try:
        channel = channels(shared_url, mqtt_topic_prefix=topics)
        until(lambda: channel.connected, 5.0, "this process connected")
        processes.append(run_channel_process(shared_url, topics, db_url, tmp_path))
        until(lambda: statuses(listener, topics).count(b"online") >= 2, 15.0,
              "both processes online")
        kill(processes[0])
        until(lambda: statuses(listener, topics)[-2:] == [b"offline", b"online"], 5.0,
              "online again after the other's last will")
    finally:
        listener.close()


def test_a_clean_stop_says_offline(
        private_broker: Broker, channels: Callable[..., MqttChannel]) -> None:
    private_broker.start()
    listener = Listener(private_broker.url, "objmap/status")
    channel = channels(private_broker.url)
    until(lambda: [m for m in listener.on("objmap/status") if m.payload == b"online"], 5.0,
          "objmap online")
    channel.stop()
    until(lambda: listener.on("objmap/status")[-1].payload == b"offline", 5.0, "offline")
    listener.close(clear=False)


def test_no_event_is_lost_across_a_broker_outage(
        private_broker: Broker, database: Database, channels: Callable[..., MqttChannel],
        tmp_path: Path, db_url: str) -> None:
    """Events emitted while the broker is down wait in the outbox and are delivered, all
    of them, as soon as it is back: the reconnection makes them due again instead of
    leaving them to the retry schedule (an hour here)."""
    site_id = slug()
    add_site(database, site_id)
    private_broker.start()
    listener = Listener(private_broker.url, f"objmap/{site_id}/session")
    channel = channels(private_broker.url)
    dispatcher = Dispatcher(database, make_settings(tmp_path, db_url,
                                                    webhook_retry_schedule="1h"), [channel])

    def emit(numbers: range) -> None:
        with database.writing() as db:
            for n in numbers:
                outbox.emit(db, site_id, "session.processed",
                            {"site": site_id, "session": {"id": f"ses{n}"}, "counts": {}},
                            mqtt=True)

    until(lambda: channel.connected, 5.0, "the channel connected")
    emit(range(3))
    drain(dispatcher, database)
    listener.wait(f"objmap/{site_id}/session", 3)

    private_broker.stop()
    until(lambda: not channel.connected, 5.0, "the channel seeing the outage")
    emit(range(3, 8))
    assert dispatcher.run_once() == 5  # five attempts, all failed
    with database.reading() as db:
        assert outbox.pending_count(db, outbox.MQTT) == 5
        waiting = db.scalars(select(Delivery).where(Delivery.status == outbox.PENDING)).all()
        assert all(d.attempts == 1 and "not connected" in (d.last_error or "")
                   for d in waiting)

    private_broker.start()
    subscribed = listener.subscriptions
    until(lambda: listener.subscriptions > subscribed and channel.connected, 10.0,
          "listener and channel back")
    drain(dispatcher, database)
    received = [json_of(m)["id"] for m in listener.wait(f"objmap/{site_id}/session", 8)]
    assert set(received) == mqtt_event_ids(database)  # none lost, at least once
    listener.close(clear=False)


def test_a_channel_started_before_its_broker_delivers_once_it_is_up(
        private_broker: Broker, database: Database, channels: Callable[..., MqttChannel],
        tmp_path: Path, db_url: str) -> None:
    site_id = slug()
    add_site(database, site_id)
    channel = channels(private_broker.url)
    dispatcher = Dispatcher(database, make_settings(tmp_path, db_url,
                                                    webhook_retry_schedule="1h"), [channel])
    with database.writing() as db:
        service_events.patrol_requested(db, CTX, alarm(site_id, "waiting"), None)
    assert dispatcher.run_once() == 1
    with database.reading() as db:
        assert outbox.pending_count(db, outbox.MQTT) == 1
    private_broker.start()
    listener = Listener(private_broker.url, f"objmap/{site_id}/alarm")
    until(lambda: channel.connected, 5.0, "the channel connected")
    drain(dispatcher, database)
    listener.wait(f"objmap/{site_id}/alarm")
    listener.close(clear=False)
