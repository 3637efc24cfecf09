"""Fixtures of the webhook tests: a migrated database per backend (SQLite, PostgreSQL)
shared by a module and emptied before each test, a real receiver on loopback, and
helpers to subscribe, emit and deliver."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import delete, select
from standardwebhooks import Webhook as Verifier

from app.db import outbox, sites
from app.db.database import Database
from app.db.models import Delivery, DeliveryAttempt, Event, Site, Webhook
from app.notify import events
from app.notify.dispatcher import Dispatcher
from app.notify.webhooks import WebhookChannel
from app.services import webhooks as webhook_service
from app.settings import Settings
from tests.conftest import make_settings, migrated_database
from tests.notify.receiver import Received, Receiver

SCHEDULE = (0.04, 0.08, 0.16)
SCHEDULE_TEXT = ",".join(f"{int(s * 1000)}ms" for s in SCHEDULE)


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
            postgres_available: bool) -> Iterator[Database]:
    tmp = tmp_path_factory.mktemp(f"webhooks-{request.param}")
    with migrated_database(request.param, tmp, postgres_available) as url:
        database = Database.connect(url)
        try:
            yield database
        finally:
            database.dispose()


@dataclass
class Env:
    database: Database
    settings: Settings
    receiver: Receiver
    site: str = "home"

    def configured(self, **overrides: Any) -> Settings:
        return self.settings.model_copy(update=overrides)

    def subscribe(self, url: str | None = None, names: list[str] | None = None,
                  settings: Settings | None = None) -> tuple[str, str]:
        """A subscription of the site (through the service, guard and all): id, secret."""
        with self.database.writing() as db:
            site = db.get(Site, self.site)
            assert site is not None
            hook, secret = webhook_service.subscribe(
                db, site, url or self.receiver.url(), names, settings or self.settings)
            return hook.id, secret

    def emit(self, event_type: str = events.SESSION_PROCESSED,
             data: dict[str, Any] | None = None) -> str:
        with self.database.writing() as db:
            event = outbox.emit(db, self.site, event_type,
                                data if data is not None else {"site": self.site, "n": 1},
                                mqtt=False)
            return event.id

    def channel(self, settings: Settings | None = None, **kwargs: Any) -> WebhookChannel:
        return WebhookChannel(self.database, settings or self.settings, **kwargs)

    def dispatcher(self, channel: WebhookChannel | None = None,
                   settings: Settings | None = None) -> Dispatcher:
        settings = settings or self.settings
        return Dispatcher(self.database, settings, [channel or self.channel(settings)])

    def delivery(self, event_id: str, webhook_id: str | None = None) -> Delivery:
        """The event's webhook delivery (to ``webhook_id``, when there are several)."""
        query = select(Delivery).where(Delivery.event_id == event_id,
                                       Delivery.channel == outbox.WEBHOOK)
        if webhook_id is not None:
            query = query.where(Delivery.webhook_id == webhook_id)
        with self.database.reading() as db:
            [found] = db.scalars(query).all()
            return found

    def attempts(self, event_id: str, webhook_id: str | None = None) -> list[DeliveryAttempt]:
        with self.database.reading() as db:
            return outbox.attempts_of(db, self.delivery(event_id, webhook_id).id)

    def hook(self, webhook_id: str) -> Webhook:
        with self.database.reading() as db:
            found = db.get(Webhook, webhook_id)
            assert found is not None
            return found

    def payload(self, event_id: str) -> dict[str, Any]:
        with self.database.reading() as db:
            event = db.get(Event, event_id)
            assert event is not None
            return event.payload


@pytest.fixture
def env(backend: Database, tmp_path: Path) -> Iterator[Env]:
    with backend.writing() as db:
        for table in (DeliveryAttempt, Delivery, Event, Webhook, Site):
            db.execute(delete(table))
        sites.create(db, "home", "Home", 0.3)
    url = backend.engine.url.render_as_string(hide_password=False)
    settings = make_settings(tmp_path, url, in_process_worker=False,
                             webhook_allow="127.0.0.1", webhook_retry_schedule=SCHEDULE_TEXT,
                             notify_poll_seconds=0.01, webhook_timeout_seconds=2.0)
    receiver = Receiver()
    try:
        yield Env(backend, settings, receiver)
    finally:
        receiver.close()


def verify(secret: str, request: Received) -> Any:
    """The payload, if the request's signature verifies with ``secret`` (else raises)."""
    return Verifier(secret).verify(request.body, request.headers)


def run_until(dispatcher: Dispatcher, done: Callable[[], bool], timeout: float = 10.0) -> None:
    """Run dispatcher passes until ``done()``; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"not done after {timeout} s")
        dispatcher.run_once()
        time.sleep(0.005)
