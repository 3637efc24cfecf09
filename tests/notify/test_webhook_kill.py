"""A SIGKILL between the commit of events and their delivery loses none of them.

A real ``objmap serve`` records alarms (each commits a ``patrol.requested`` event in the
alarm's own transaction) while its receiver hangs on the first delivery; the server is
killed with SIGKILL in the middle of that request, with the other events committed and
not yet sent. After a restart every event is delivered, each with the ``webhook-id`` it
had before (the hung one included), and every delivery verifies.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

import pytest
from sqlalchemy import select

from app.db.database import Database
from app.db.models import Delivery, Event
from app.notify import events
from tests.notify.receiver import Reply, receiving
from tests.notify.webhook_env import verify
from tests.servers import Server, servers

__all__ = ["servers"]  # the fixture

pytestmark = pytest.mark.slow

ALARMS = 5


def _outbox(url: str) -> tuple[list[str], list[Delivery]]:
    database = Database.connect(url)
    try:
        with database.reading() as db:
            ids = list(db.scalars(select(Event.id).where(
                Event.type == events.PATROL_REQUESTED).order_by(Event.created_at)))
            return ids, list(db.scalars(select(Delivery)))
    finally:
        database.dispose()


def test_sigkill_between_commit_and_delivery_loses_no_event(
        servers: Callable[[str], Server]) -> None:
    hang = threading.Event()
    with receiving() as receiver:
        receiver.script("/hook", Reply(200, hang=hang))
        server = servers("kill")
        server.env = {"OBJMAP_WEBHOOK_ALLOW": "127.0.0.1",
                      "OBJMAP_WEBHOOK_RETRY_SCHEDULE": "50ms,100ms,200ms",
                      "OBJMAP_NOTIFY_POLL_SECONDS": "0.1"}
        server.start()
        with server.client() as client:
            assert client.put("/api/v1/sites/home", json={"name": "Home"}).status_code == 201
            r = client.post("/api/v1/sites/home/webhooks", json={"url": receiver.url()})
            assert r.status_code == 201, r.text
            secret = r.json()["secret"]
            for i in range(ALARMS):
                r = client.post("/api/v1/sites/home/alarms",
                                json={"fired_at": f"2026-12-13T21:1{i}:00Z"})
                assert r.status_code == 202, r.text
        [in_flight] = receiver.wait_for(1)  # the first delivery hangs, in flight
        assert server.stop(signal.SIGKILL) == -signal.SIGKILL
        hang.set()  # the receiver answers a process that is gone

        committed, deliveries = _outbox(server.database_url)
        assert len(committed) == ALARMS
        assert len(deliveries) == ALARMS
        assert all(d.status == "pending" for d in deliveries)
        assert in_flight.headers["webhook-id"] in committed

        server.start()
        got = receiver.wait_for(ALARMS + 1, timeout=20)
        server.stop()

    delivered = [r.headers["webhook-id"] for r in got[1:]]
    assert sorted(delivered) == sorted(committed)  # all of them, each once, none lost
    assert in_flight.headers["webhook-id"] in delivered  # the same id after the restart
    for request in got:
        assert verify(secret, request)["type"] == events.PATROL_REQUESTED
    _, deliveries = _outbox(server.database_url)
    assert sorted(d.status for d in deliveries) == ["delivered"] * ALARMS
    logs = "".join(server.root.joinpath(f"server-{n}.log").read_text(errors="replace")
                   for n in (1, 2))
    assert secret.removeprefix("whsec_") not in logs
