"""Two identical uploads (or alarms) at the same moment store one session (one alarm), on
both databases: the site's writes are serialised."""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import orjson

from app.db import alarms as alarm_repo
from app.db import sessions, sites
from app.db.database import Database
from app.services import alarms, ingest
from app.settings import Settings
from tests.factories import manifest


def _together(n: int, work: Callable[[], Any]) -> list[Any]:
    """Run ``work`` in ``n`` threads released at once; return results or exceptions."""
    barrier = threading.Barrier(n)
    out: list[Any] = [None] * n

    def run(i: int) -> None:
        barrier.wait()
        try:
            out[i] = work()
        except Exception as exc:  # collected and asserted on below
            out[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return out


def test_same_upload_at_once_is_stored_once(settings: Settings, database: Database,
                                            tmp_path: Path) -> None:
    with database.writing() as db:
        site = sites.create(db, "home", "Home", 0.3)
    raw = orjson.dumps(manifest(objects=[("cup", [2.0, 0.0, 0.8])]))
    path = tmp_path / "s.json"
    path.write_bytes(raw)
    staged = ingest.stage(path, "application/json", settings)
    sha = hashlib.sha256(raw).hexdigest()
    for key in (None, "robot-42"):
        if key:
            with database.writing() as db:
                for s in sessions.in_time_order(db, "home"):
                    db.delete(s)
        results = _together(4, lambda k=key: ingest.store(
            database, site, staged, sha256=sha, idempotency_key=k, settings=settings))
        assert not [r for r in results if isinstance(r, Exception)], results
        assert len({r[0].id for r in results}) == 1
        assert sum(1 for r in results if r[2]) == 1  # exactly one created it
        with database.reading() as db:
            assert len(sessions.in_time_order(db, "home")) == 1


def test_same_alarm_at_once_is_recorded_once(database: Database) -> None:
    with database.writing() as db:
        sites.create(db, "home", "Home", 0.3)
    fired = datetime(2026, 12, 13, 21, 0, tzinfo=UTC)

    def post() -> str:
        with database.writing() as db:
            site = sites.get(db, "home")
            assert site is not None
            alarm, _ = alarms.record(db, site, fired_at=fired, source="hall", kind=None,
                                     details=None, idempotency_key="event-7")
            return alarm.id

    ids = _together(4, post)
    assert not [i for i in ids if isinstance(i, Exception)], ids
    assert len(set(ids)) == 1
    with database.reading() as db:
        assert len(alarm_repo.for_site(db, "home")) == 1


def test_alarm_recorded_while_its_patrol_is_being_written_is_answered(
    settings: Settings, database: Database, tmp_path: Path,
) -> None:
    """An alarm whose transaction is still open while the worker writes the patrol that
    answers it: the worker's result transaction waits for the alarm's, then answers it
    (without the shared lock, neither transaction saw the other and the alarm waited)."""
    from datetime import timedelta

    from app.worker import Worker

    settings = settings.model_copy(update={"in_process_worker": False})
    with database.writing() as db:
        site = sites.create(db, "home", "Home", 0.3)
    morning = datetime(2026, 12, 1, 8, tzinfo=UTC)
    for start, objects in ((morning, [("cup", [2.0, 0.0, 0.8]), ("tv", [2.5, 0.5, 1.0])]),
                           (morning + timedelta(hours=10), [("tv", [2.5, 0.5, 1.0])])):
        raw = orjson.dumps(manifest(objects=objects, start=start))
        path = tmp_path / f"{start:%H}.json"
        path.write_bytes(raw)
        ingest.store(database, site, ingest.stage(path, "application/json", settings),
                     sha256=hashlib.sha256(raw).hexdigest(), idempotency_key=None,
                     settings=settings)
        if start == morning:
            while Worker(database, settings).run_once():
                pass

    recorded, release = threading.Event(), threading.Event()
    alarm_ids: list[str] = []

    def record_and_hold() -> None:
        with database.writing() as db:
            alarm, _ = alarms.record(db, site, fired_at=morning + timedelta(hours=4),
                                     source="hall", kind=None, details=None,
                                     idempotency_key=None)
            alarm_ids.append(alarm.id)
            recorded.set()
            release.wait(10)

    holder = threading.Thread(target=record_and_hold)
    holder.start()
    assert recorded.wait(10)
    worker = threading.Thread(target=lambda: Worker(database, settings).run_once())
    worker.start()
    worker.join(1.5)  # the worker gets as far as its result transaction
    release.set()
    holder.join(10)
    worker.join(60)
    with database.reading() as db:
        alarm = alarm_repo.get(db, "home", alarm_ids[0])
        assert alarm is not None and alarm.status == "answered"
        assert alarm.answer is not None and alarm.answer["counts"]["missing"] == 1
