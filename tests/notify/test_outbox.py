"""The outbox: events written with their cause, delivered at least once by the dispatcher.

The channel here records what it is given and answers as told: it stands in for a
receiver so that the dispatcher's bookkeeping (leases, retries, failures) is tested on
its own; the real webhook and MQTT channels have their own tests beside this one.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select, update

from app.db import outbox, sites
from app.db.database import Database
from app.db.ids import utcnow
from app.db.migrate import upgrade
from app.db.models import Delivery, Event, Webhook
from app.notify.channel import Outcome
from app.notify.dispatcher import Dispatcher
from app.notify.events import EventSettings
from app.settings import Settings
from app.worker import Worker
from tests.conftest import make_settings, store_manifest
from tests.factories import manifest

DAY = timedelta(days=1)
T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


class Recorder:
    """A channel that answers with the queued outcomes (then success) and records sends."""

    name = outbox.WEBHOOK
    retries_forever = False
    concurrent = True

    def __init__(self, outcomes: list[Outcome] | None = None) -> None:
        self.outcomes = list(outcomes or [])
        self.sent: list[outbox.Due] = []
        self.lock = threading.Lock()

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def send(self, due: outbox.Due) -> Outcome:
        with self.lock:
            self.sent.append(due)
            return self.outcomes.pop(0) if self.outcomes else Outcome(True, 200)


@pytest.fixture
def env(tmp_path: Path, database_url: str) -> Iterator[tuple[Database, Settings]]:
    upgrade(database_url)
    settings = make_settings(tmp_path, database_url, in_process_worker=False,
                             webhook_retry_schedule="0s,0s")
    database = Database.connect(database_url)
    with database.writing() as db:
        sites.create(db, "home", "Home", 0.3)
        db.add(Webhook(id="hook1", site_id="home", url="http://127.0.0.1:9/", events=None,
                       secret="x", previous_secret=None, previous_secret_until=None,
                       enabled=True, disabled_reason=None, created_at=utcnow()))
    try:
        yield database, settings
    finally:
        database.dispose()


def _upload(database: Database, settings: Settings, doc: dict[str, object]
            ) -> str:
    with database.reading() as db:
        site = sites.get(db, "home")
    assert site is not None
    return store_manifest(database, site, dict(doc), settings)[0].id


def _events(database: Database) -> list[Event]:
    with database.reading() as db:
        return list(db.scalars(select(Event).order_by(Event.created_at, Event.id)))


def _process(database: Database, settings: Settings) -> None:
    worker = Worker(database, settings)
    while worker.run_once():
        pass


def test_processing_emits_once_per_uploaded_session_not_per_replay(
    env: tuple[Database, Settings],
) -> None:
    database, settings = env
    cup, tv = ("cup", [2.0, 0.0, 0.8]), ("tv", [2.5, 0.5, 1.0])
    first = _upload(database, settings, manifest(objects=[cup, tv], start=T0))
    third = _upload(database, settings,
                    manifest(objects=[tv], start=T0 + 2 * DAY, name="third"))
    _process(database, settings)
    kinds = [(e.type, e.payload["data"]["session"]["id"]) for e in _events(database)]
    assert kinds == [("session.processed", first), ("session.processed", third),
                     ("changes.detected", third)]
    changes = _events(database)[-1].payload["data"]
    assert changes["counts"]["missing"] == 1
    assert [c["label"] for c in changes["changes"]] == ["cup"]
    assert changes["links"]["diff"].endswith(f"/diff?from={first}&to={third}")

    # a late session belongs in the middle: everything after it is recomputed, but only
    # the late session is newly processed, so only it is announced
    late = _upload(database, settings,
                   manifest(objects=[cup, tv], start=T0 + DAY, name="late"))
    _process(database, settings)
    new = _events(database)[3:]
    assert [(e.type, e.payload["data"]["session"]["id"]) for e in new] == [
        ("session.processed", late)]
    assert new[0].payload["data"]["previous_session"]["id"] == first


def test_every_event_has_a_delivery_per_subscription_and_mqtt_when_on(
    env: tuple[Database, Settings],
) -> None:
    database, _ = env
    with database.writing() as db:
        db.add(Webhook(id="alarms-only", site_id="home", url="http://127.0.0.1:9/",
                       events=["alarm.answered"], secret="x", previous_secret=None,
                       previous_secret_until=None, enabled=True, disabled_reason=None,
                       created_at=utcnow()))
        outbox.emit(db, "home", "session.processed", {"n": 1}, mqtt=True)
        outbox.emit(db, "home", "alarm.answered", {"n": 2}, mqtt=False)
    with database.reading() as db:
        rows = sorted((d.channel, d.webhook_id or "", db.get(Event, d.event_id).type)
                      for d in db.scalars(select(Delivery)))
    assert rows == [("mqtt", "", "session.processed"),
                    ("webhook", "alarms-only", "alarm.answered"),
                    ("webhook", "hook1", "alarm.answered"),
                    ("webhook", "hook1", "session.processed")]


def _delivery(database: Database) -> Delivery:
    with database.reading() as db:
        found = db.scalar(select(Delivery))
        assert found is not None
        db.expunge(found)
        return found


def test_failures_are_retried_on_the_schedule_then_fail(env: tuple[Database, Settings]) -> None:
    database, settings = env
    with database.writing() as db:
        outbox.emit(db, "home", "session.processed", {"n": 1}, mqtt=False)
    refusals = [Outcome(False, 500, "HTTP 500")] * 3
    channel = Recorder(refusals)
    dispatcher = Dispatcher(database, settings, [channel])
    for _ in range(5):
        dispatcher.run_once()
    assert len(channel.sent) == 3, "first try and the two steps of the schedule"
    assert len({d.event_id for d in channel.sent}) == 1
    assert [d.attempts for d in channel.sent] == [0, 1, 2]
    delivery = _delivery(database)
    assert (delivery.status, delivery.attempts, delivery.last_status_code) == ("failed", 3, 500)
    with database.reading() as db:
        assert [a.status_code for a in outbox.attempts_of(db, delivery.id)] == [500] * 3
    with database.writing() as db:
        outbox.replay(db, delivery.id)
    dispatcher.run_once()
    assert len(channel.sent) == 4 and channel.sent[-1].event_id == channel.sent[0].event_id
    assert _delivery(database).status == "delivered"


def test_permanent_refusal_and_gone_receiver(env: tuple[Database, Settings]) -> None:
    database, settings = env
    with database.writing() as db:
        outbox.emit(db, "home", "session.processed", {"n": 1}, mqtt=False)
        outbox.emit(db, "home", "session.processed", {"n": 2}, mqtt=False)
    channel = Recorder([Outcome(False, 410, "HTTP 410", disable=True)])
    Dispatcher(database, settings, [channel]).run_once()
    assert len(channel.sent) == 1, "after a 410 the subscription's other deliveries stop"
    with database.reading() as db:
        hook = db.get(Webhook, "hook1")
        assert hook is not None and not hook.enabled
        assert {d.status for d in db.scalars(select(Delivery))} == {"failed"}
        outbox.emit(db, "home", "session.processed", {"n": 3}, mqtt=False)
        assert len(db.scalars(select(Delivery)).all()) == 2, "disabled: no new delivery"


def test_a_lease_that_expired_is_sent_again_with_the_same_id(
    env: tuple[Database, Settings],
) -> None:
    """A dispatcher killed after claiming (before settling) leaves a lease: once it has
    expired another dispatcher sends the same event again (at least once)."""
    database, settings = env
    with database.writing() as db:
        event = outbox.emit(db, "home", "session.processed", {"n": 1}, mqtt=False)
    with database.writing() as db:
        claimed = outbox.claim_due(db, outbox.WEBHOOK, "dead-worker", timedelta(minutes=5))
    assert len(claimed) == 1
    channel = Recorder()
    dispatcher = Dispatcher(database, settings, [channel])
    dispatcher.run_once()
    assert channel.sent == [], "the lease still holds"
    with database.writing() as db:
        db.execute(update(Delivery).values(locked_until=utcnow() - timedelta(seconds=1)))
    dispatcher.run_once()
    assert [d.event_id for d in channel.sent] == [event.id]
    assert _delivery(database).status == "delivered"


def test_two_dispatchers_never_send_one_delivery_twice(env: tuple[Database, Settings]) -> None:
    database, settings = env
    with database.writing() as db:
        for n in range(40):
            outbox.emit(db, "home", "session.processed", {"n": n}, mqtt=False)
    channel = Recorder()
    dispatchers = [Dispatcher(database, settings, [channel]) for _ in range(2)]
    threads = [threading.Thread(target=lambda d=d: [d.run_once() for _ in range(4)])
               for d in dispatchers]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    ids = [d.id for d in channel.sent]
    assert len(ids) == 40 and len(set(ids)) == 40


def test_event_settings_come_from_the_service_settings(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, public_url="https://objmap.home.arpa/",
                        mqtt_url="mqtt://127.0.0.1:1883")
    ctx = EventSettings.from_settings(settings)
    assert ctx.mqtt is True
    assert ctx.link("/api/v1/sites/home") == "https://objmap.home.arpa/api/v1/sites/home"


def test_a_batch_stops_before_its_lease_runs_out(env: tuple[Database, Settings]) -> None:
    """Slow sends must not run past the lease: the rest of the batch goes back, due."""
    database, settings = env
    settings = settings.model_copy(update={"delivery_lease_seconds": 0.5,
                                           "webhook_timeout_seconds": 0.1})
    with database.writing() as db:
        for n in range(5):
            outbox.emit(db, "home", "session.processed", {"n": n}, mqtt=False)

    class Slow(Recorder):
        def send(self, due: outbox.Due) -> Outcome:
            threading.Event().wait(0.2)
            return super().send(due)

    channel = Slow()
    dispatcher = Dispatcher(database, settings, [channel])
    dispatcher.run_once()
    assert 1 <= len(channel.sent) < 5
    with database.reading() as db:
        left = db.scalars(select(Delivery).where(Delivery.status == "pending")).all()
        assert left and all(d.locked_by is None for d in left)
    while dispatcher.run_once():
        pass
    assert len({d.id for d in channel.sent}) == 5


def test_settings_refuse_a_lease_shorter_than_a_send(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="twice webhook_timeout_seconds"):
        Settings(data_dir=tmp_path, delivery_lease_seconds=10, webhook_timeout_seconds=10)
