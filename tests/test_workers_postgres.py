"""Several worker processes share one PostgreSQL job table (DESIGN.md "Scale path").

Sessions of several sites are stored through the ingest service; then real
``objmap worker --once`` processes run side by side. Triggers added to the test database
record every stored result and every job status change, with the worker that made it
(each worker connects with its own ``application_name``), so the test can tell not only
the end state but what happened on the way: each job succeeded exactly once, each session
was processed exactly once, and the maps equal those of one worker on SQLite.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import psycopg
import pytest
from sqlalchemy import select
from sqlalchemy.engine import make_url

from app.db import jobs, results, sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.db.models import Job, SessionRecord, SessionResult
from app.services import ingest, maps
from app.services.documents import objects_doc
from app.settings import Settings
from app.simulator.scale import synthetic_sessions
from app.worker import Worker
from tests.conftest import make_settings, new_database_url

pytestmark = pytest.mark.slow

OBJMAP = Path(sys.executable).with_name("objmap")
SITES = ("alpha", "bravo", "charlie", "delta", "echo")
SESSIONS_PER_SITE = 4
WORKER_TIMEOUT = 45.0

AUDIT = """
CREATE TABLE test_audit (
    id bigserial PRIMARY KEY,
    event text NOT NULL,
    ref text NOT NULL,
    site text NOT NULL,
    worker text NOT NULL DEFAULT current_setting('application_name'),
    at timestamptz NOT NULL DEFAULT clock_timestamp()
);
CREATE FUNCTION test_audit_result() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF TG_OP = 'INSERT' THEN
        INSERT INTO test_audit (event, ref, site) VALUES ('stored', NEW.session_id, NEW.site_id);
        RETURN NEW;
    END IF;
    INSERT INTO test_audit (event, ref, site) VALUES ('deleted', OLD.session_id, OLD.site_id);
    RETURN OLD;
END $$;
CREATE TRIGGER test_audit_result AFTER INSERT OR DELETE ON session_results
    FOR EACH ROW EXECUTE FUNCTION test_audit_result();
CREATE FUNCTION test_audit_job() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    INSERT INTO test_audit (event, ref, site) VALUES ('job ' || NEW.status, NEW.id, NEW.site_id);
    RETURN NEW;
END $$;
CREATE TRIGGER test_audit_job AFTER UPDATE OF status ON jobs
    FOR EACH ROW WHEN (OLD.status IS DISTINCT FROM NEW.status)
    EXECUTE FUNCTION test_audit_job();
"""


@pytest.fixture
def pg_url(tmp_path: Path, postgres_available: bool) -> Iterator[str]:
    """A fresh PostgreSQL database at the head revision, with the audit triggers."""
    for url in new_database_url("postgresql", tmp_path, postgres_available):
        upgrade(url)
        with psycopg.connect(_libpq(url), autocommit=True, connect_timeout=5) as conn:
            conn.execute(AUDIT)
        yield url


def _libpq(url: str) -> str:
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


def _site_manifests(n_sites: int) -> dict[str, list[dict[str, Any]]]:
    """A different world per site, each patrolled SESSIONS_PER_SITE times with changes."""
    return {
        site: synthetic_sessions(SESSIONS_PER_SITE, 500, 300, np.random.default_rng(100 + i),
                                 changes_per_session=5)
        for i, site in enumerate(SITES[:n_sites])
    }


def _upload_order(manifests: dict[str, list[dict[str, Any]]]) -> list[tuple[str, dict[str, Any]]]:
    """Sites interleaved; within a site not in time order, so that the job a worker claims
    first is not always its site's first session."""
    order = [1, 3, 0, 2]
    return [(site, manifests[site][k]) for k in order for site in manifests]


def _store(database: Database, settings: Settings,
           uploads: list[tuple[str, dict[str, Any]]]) -> None:
    """Stage and store the uploads through the ingest service, as the API does."""
    known: dict[str, Any] = {}
    settings.upload_dir.mkdir(parents=True, exist_ok=True)
    path = settings.upload_dir / "upload.json"
    for site_id, manifest in uploads:
        if site_id not in known:
            with database.writing() as db:
                known[site_id] = sites.create(db, site_id, site_id.title(), 0.3)
        raw = orjson.dumps(manifest)
        path.write_bytes(raw)
        staged = ingest.stage(path, "application/json", settings)
        _, _, created = ingest.store(database, known[site_id], staged,
                                     sha256=hashlib.sha256(raw).hexdigest(),
                                     idempotency_key=None, settings=settings)
        assert created


def _run_workers(urls: list[str], data_dir: Path) -> None:
    """Start one ``objmap worker --once`` per URL, all together, and wait for all of them;
    kill them all on a timeout. Their output goes to files (no pipe to fill up)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
    env.update({"OBJMAP_DATA_DIR": str(data_dir), "PYTHONUNBUFFERED": "1"})
    started = len(list(data_dir.glob("worker-*.log")))
    logs = [data_dir / f"worker-{started + i}.log" for i in range(len(urls))]
    procs = []
    try:
        for url, log in zip(urls, logs, strict=True):
            with log.open("wb") as out:
                procs.append(subprocess.Popen(
                    [str(OBJMAP), "worker", "--once"], env={**env, "OBJMAP_DATABASE_URL": url},
                    cwd=data_dir, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                ))
        deadline = time.monotonic() + WORKER_TIMEOUT
        for url, log, proc in zip(urls, logs, procs, strict=True):
            code = proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            assert code == 0, f"{url}: exit {code}:\n{log.read_text(errors='replace')[-4000:]}"
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


def _named(url: str, name: str) -> str:
    """The URL with an ``application_name``, which the audit triggers record."""
    return f"{url}?application_name={name}"


def _audit(url: str) -> list[tuple[str, str, str, str]]:
    with psycopg.connect(_libpq(url), connect_timeout=5) as conn:
        rows = conn.execute("SELECT event, ref, site, worker FROM test_audit ORDER BY id")
        return [(str(a), str(b), str(c), str(d)) for a, b, c, d in rows]


def _maps(database: Database) -> dict[tuple[str, str], Any]:
    """Per site: the objects and movability now, and the map and diff counts after each
    session (sessions by name: ids differ between databases)."""
    out: dict[tuple[str, str], Any] = {}
    with database.reading() as db:
        for site in sites.list_all(db):
            out[(site.id, "objects")] = maps.objects(db, site.id)
            latest = results.latest_session_id(db, site.id)
            out[(site.id, "movability")] = [
                (m.label, m.movability, m.objects)
                for m in (results.latest_movability(db, latest) if latest else [])
            ]
            rows = db.execute(
                select(SessionRecord.name, SessionResult.seq, SessionResult.counts)
                .join(SessionResult, SessionResult.session_id == SessionRecord.id)
                .where(SessionRecord.site_id == site.id)
                .order_by(SessionResult.seq)
            ).all()
            out[(site.id, "results")] = [tuple(r) for r in rows]
            for record in db.scalars(select(SessionRecord).where(SessionRecord.site_id == site.id)):
                state = results.snapshot(db, record.id)
                out[(site.id, record.name)] = None if state is None else objects_doc(state)
    return out


def _sqlite_with(tmp_path: Path, uploads: list[tuple[str, dict[str, Any]]]) -> str:
    """An SQLite database holding the same uploads, for a single worker."""
    url = f"sqlite:///{tmp_path / 'single.db'}"
    upgrade(url)
    database = Database.connect(url)
    try:
        _store(database, make_settings(tmp_path / "single", url), uploads)
    finally:
        database.dispose()
    return url


def _check_consistent(database: Database, site_ids: tuple[str, ...]) -> None:
    """Every session processed, results numbered 0..n-1 per site in started_at order."""
    with database.reading() as db:
        for site_id in site_ids:
            rows = db.execute(
                select(SessionRecord.status, SessionResult.seq)
                .outerjoin(SessionResult, SessionResult.session_id == SessionRecord.id)
                .where(SessionRecord.site_id == site_id)
                .order_by(SessionRecord.started_at, SessionRecord.id)
            ).all()
            assert [tuple(r) for r in rows] == [("processed", i) for i in range(len(rows))]


def test_three_workers_share_the_job_table(pg_url: str, tmp_path: Path) -> None:
    uploads = _upload_order(_site_manifests(len(SITES)))
    settings = make_settings(tmp_path, pg_url)
    database = Database.connect(pg_url)
    try:
        _store(database, settings, uploads)
        with database.reading() as db:
            assert {j.status for j in db.scalars(select(Job))} == {"queued"}
        sqlite_url = _sqlite_with(tmp_path, uploads)

        # three workers on PostgreSQL, and (for reference, at the same time, so that all of
        # them run the same code) a single worker on SQLite with the same sessions
        names = [f"objmap-worker-{i}" for i in range(3)]
        _run_workers([*(_named(pg_url, n) for n in names), sqlite_url], tmp_path / "workers")

        with database.reading() as db:
            jobs = list(db.scalars(select(Job)))
        assert len(jobs) == len(uploads)
        assert {j.status for j in jobs} == {"succeeded"}, Counter(j.status for j in jobs)
        _check_consistent(database, SITES)
        shared = _maps(database)
    finally:
        database.dispose()

    events = _audit(pg_url)
    # each job reached `succeeded` once, and never left it or failed
    succeeded = Counter(ref for event, ref, _, _ in events if event == "job succeeded")
    assert succeeded == Counter({j.id: 1 for j in jobs}), succeeded
    assert not [e for e in events if e[0] == "job failed"]
    for job in jobs:
        trail = [event for event, ref, _, _ in events if ref == job.id]
        assert trail[-1] == "job succeeded", (job.id, trail)
    # each session processed once: one stored result, never deleted and recomputed
    stored = Counter(ref for event, ref, _, _ in events if event == "stored")
    assert sorted(stored.values()) == [1] * len(uploads), stored
    assert not [e for e in events if e[0] == "deleted"]
    # one site, one worker: all of a site's results come from the worker that locked it
    by_site: dict[str, set[str]] = defaultdict(set)
    for event, _, site, worker in events:
        if event == "stored":
            by_site[site].add(worker)
    assert all(len(w) == 1 and next(iter(w)) in names for w in by_site.values()), by_site

    single = Database.connect(sqlite_url)
    try:
        _check_consistent(single, SITES)
        assert shared == _maps(single)
    finally:
        single.dispose()


def test_a_locked_site_goes_back_to_the_queue_and_other_sites_proceed(
    pg_url: str, tmp_path: Path,
) -> None:
    uploads = _upload_order(_site_manifests(3))
    locked, free = SITES[0], SITES[1:3]
    settings = make_settings(tmp_path, pg_url)
    database = Database.connect(pg_url)
    try:
        _store(database, settings, uploads)
        # another worker is busy with `locked`: it holds the site's advisory lock
        with psycopg.connect(_libpq(pg_url), autocommit=True, connect_timeout=5) as holder:
            holder.execute("SELECT pg_advisory_lock(hashtext(%s))", (locked,))
            _run_workers([_named(pg_url, "objmap-worker-a")], tmp_path / "workers")

            with database.reading() as db:
                jobs = {j.id: j for j in db.scalars(select(Job))}
                statuses = dict(db.execute(select(SessionRecord.id, SessionRecord.status)).all())
                stored = set(db.scalars(select(SessionResult.session_id)))
            for job in jobs.values():
                if job.site_id == locked:
                    assert (job.status, job.attempts, job.worker_id) == ("queued", 0, None)
                    assert statuses[job.session_id] == "queued"
                    assert job.session_id not in stored
                else:
                    assert job.status == "succeeded", job.site_id
            _check_consistent(database, free)
            events = _audit(pg_url)
            # the worker did claim the locked site's work, and gave it back untouched
            trail = [e for e, ref, site, _ in events if site == locked and ref in jobs]
            assert "job running" in trail and trail[-1] == "job queued", trail
            assert not [e for e in events if e[0] == "stored" and e[2] == locked]

            holder.execute("SELECT pg_advisory_unlock(hashtext(%s))", (locked,))

        # the other worker is done: the next worker takes the site
        _run_workers([_named(pg_url, "objmap-worker-b")], tmp_path / "workers")
        with database.reading() as db:
            assert {j.status for j in db.scalars(select(Job))} == {"succeeded"}
        _check_consistent(database, SITES[:3])
    finally:
        database.dispose()
    events = _audit(pg_url)
    assert {w for e, _, site, w in events if e == "stored" and site == locked} == {
        "objmap-worker-b"}


class _LosesTheRace(Worker):
    """A worker whose claim loses the site lock to a worker that, just then, stores the
    session and finishes its job (the window between ``claim`` and ``release``)."""

    @contextmanager
    def site_lock(self, site_id: str) -> Iterator[bool]:
        with super().site_lock(site_id) as got:
            if not got:
                with self.database.writing() as db:
                    open_jobs = [j.id for j in jobs.open_for_site(db, site_id)]
                    jobs.finish(db, open_jobs, jobs.SUCCEEDED)
            yield got


def test_a_job_finished_by_the_lock_holder_is_not_put_back_in_the_queue(
    pg_url: str, tmp_path: Path,
) -> None:
    uploads = _upload_order(_site_manifests(1))[:1]
    settings = make_settings(tmp_path, pg_url)
    database = Database.connect(pg_url)
    try:
        _store(database, settings, uploads)
        with psycopg.connect(_libpq(pg_url), autocommit=True, connect_timeout=5) as holder:
            holder.execute("SELECT pg_advisory_lock(hashtext(%s))", (SITES[0],))
            assert not _LosesTheRace(database, settings).run_once()
        with database.reading() as db:
            (job,) = db.scalars(select(Job))
        assert (job.status, job.attempts) == ("succeeded", 1)
    finally:
        database.dispose()
    trail = [e for e, ref, _, _ in _audit(pg_url) if ref == job.id]
    assert trail == ["job running", "job succeeded"]
