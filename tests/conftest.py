"""Shared fixtures: real SQLite and real PostgreSQL databases, and the ASGI app over HTTP.

PostgreSQL is the server at 127.0.0.1:5432 (trust auth). Each test that asks for it gets
a database with a unique name, dropped afterwards. Without a reachable server those tests
skip with a message, unless OBJMAP_REQUIRE_POSTGRES=1 (set by .ci/run), where they fail.
"""

from __future__ import annotations

import hashlib
import os
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import orjson
import pytest
from fastapi.testclient import TestClient

from app.api.app import create_app
from app.db import sites
from app.db.database import Database
from app.db.migrate import upgrade
from app.db.models import Job, SessionRecord, Site
from app.services import ingest
from app.settings import Settings

REPO = Path(__file__).resolve().parent.parent
ADMIN = "test-admin-token"
ADMIN_HEADERS = {"Authorization": f"Bearer {ADMIN}"}
PG_SERVER = os.environ.get("OBJMAP_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432")


def shared_dir() -> Path:
    return Path(os.environ.get("OBJMAP_SHARED_DIR", REPO.parent / "shared"))


def shared_data(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test with a clear message."""
    path = shared_dir().joinpath("data", *parts)
    if not path.exists():
        pytest.skip(f"../shared/data not found: {path} (set OBJMAP_SHARED_DIR)")
    return path


def _pg_admin_url() -> str:
    return PG_SERVER.replace("postgresql+psycopg://", "postgresql://") + "/postgres"


def _pg_execute(sql: str) -> None:
    import psycopg

    with psycopg.connect(_pg_admin_url(), autocommit=True, connect_timeout=3) as conn:
        conn.execute(sql)


@pytest.fixture(scope="session")
def postgres_available() -> bool:
    try:
        _pg_execute("SELECT 1")
        return True
    except Exception as exc:
        if os.environ.get("OBJMAP_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"PostgreSQL at {PG_SERVER} is required but unreachable: {exc}")
        return False


def new_database_url(kind: str, tmp_path: Path, postgres_available: bool) -> Iterator[str]:
    """Yield a fresh, empty database URL of ``kind`` and drop it afterwards."""
    if kind == "sqlite":
        yield f"sqlite:///{tmp_path / 'objmap.db'}"
        return
    if not postgres_available:
        pytest.skip(f"PostgreSQL not reachable at {PG_SERVER}")
    name = f"objmap_test_{uuid.uuid4().hex[:12]}"
    _pg_execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"{PG_SERVER}/{name}"
    finally:
        _pg_execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextmanager
def migrated_database(kind: str, tmp_path: Path, postgres_available: bool) -> Iterator[str]:
    """A fresh database of ``kind`` at the schema head, dropped when the block ends."""
    urls = new_database_url(kind, tmp_path, postgres_available)
    url = next(urls)
    try:
        upgrade(url)
        yield url
    finally:
        urls.close()


@contextmanager
def serve(data_dir: Path, url: str, **overrides: Any) -> Iterator[TestClient]:
    """The app over ``url`` with its worker, as a test client, for the block."""
    settings = make_settings(data_dir, url, **overrides)
    database = Database.connect(settings.resolved_database_url)
    try:
        with TestClient(create_app(settings, database)) as client:
            yield client
    finally:
        database.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path: Path,
                 postgres_available: bool) -> Iterator[str]:
    """An empty database on each backend."""
    yield from new_database_url(request.param, tmp_path, postgres_available)


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'objmap.db'}"


def make_settings(tmp_path: Path, url: str, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "data_dir": tmp_path / "data", "database_url": url, "admin_token": ADMIN,
        "worker_poll_seconds": 0.05,
    }
    values.update(overrides)
    return Settings(**values)


@pytest.fixture
def settings(tmp_path: Path, database_url: str) -> Settings:
    upgrade(database_url)
    return make_settings(tmp_path, database_url)


@pytest.fixture
def database(settings: Settings) -> Iterator[Database]:
    db = Database.connect(settings.resolved_database_url)
    yield db
    db.dispose()


@pytest.fixture
def client(settings: Settings, database: Database) -> Iterator[TestClient]:
    """Real HTTP through the ASGI app, with its in-process worker thread running."""
    with TestClient(create_app(settings, database)) as c:
        yield c


def wait_for_job(client: TestClient, job_id: str, timeout: float = 60.0) -> dict[str, Any]:
    """Poll a job until it has finished; fail the test after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/api/v1/jobs/{job_id}", headers=ADMIN_HEADERS).json()
        if job["status"] in ("succeeded", "failed"):
            return job
        if time.monotonic() > deadline:
            pytest.fail(f"job {job_id} still {job['status']} after {timeout} s")
        time.sleep(0.05)


@contextmanager
def site_database(tmp_path: Path, url: str, **overrides: Any
                  ) -> Iterator[tuple[Database, Site, Settings]]:
    """A database at ``url`` migrated to the head, with the site ``home``, and settings for
    a worker run by the test (no in-process one), for the block."""
    upgrade(url)
    settings = make_settings(tmp_path, url, in_process_worker=False, **overrides)
    database = Database.connect(url)
    try:
        with database.writing() as db:
            site = sites.create(db, "home", "Home", 0.3)
        yield database, site, settings
    finally:
        database.dispose()


def store_manifest(database: Database, site: Site, doc: dict[str, Any],
                   settings: Settings) -> tuple[SessionRecord, Job, bool]:
    """Upload a JSON manifest through the service's ingest path (no HTTP): the session,
    its job, and whether it was new."""
    raw = orjson.dumps(doc)
    digest = hashlib.sha256(raw).hexdigest()
    settings.upload_dir.mkdir(parents=True, exist_ok=True)
    path = settings.upload_dir / f"test-{digest}.json"
    path.write_bytes(raw)
    return ingest.store(database, site, ingest.stage(path, "application/json", settings),
                        sha256=digest, idempotency_key=None, settings=settings)
