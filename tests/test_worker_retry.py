"""A run that fails (a transient error) puts its jobs back in the queue until the attempts
run out, so no session is left queued without a job."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app import worker as app_worker
from app.db import jobs
from app.worker import Worker
from tests.conftest import site_database, store_manifest
from tests.factories import manifest


def test_failed_run_is_retried_then_fails(tmp_path: Path, sqlite_url: str,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    with site_database(tmp_path, sqlite_url, job_max_attempts=2) as (database, site, settings):
        _, job, _ = store_manifest(database, site, manifest(objects=[("cup", [2.0, 0.0, 0.8])]),
                                   settings)
        real = app_worker.process_site

        def flaky(*args: Any, **kwargs: Any) -> Any:
            raise OSError("database is locked")

        monkeypatch.setattr(app_worker, "process_site", flaky)
        assert Worker(database, settings).run_once()
        with database.reading() as db:
            record = jobs.get(db, job.id)
            assert record is not None
            assert (record.status, record.attempts) == ("queued", 1)
            assert record.error == "OSError: database is locked"

        monkeypatch.setattr(app_worker, "process_site", real)
        assert Worker(database, settings).run_once()
        with database.reading() as db:
            record = jobs.get(db, job.id)
            assert record is not None and record.status == "succeeded"

        monkeypatch.setattr(app_worker, "process_site", flaky)
        _, job2, _ = store_manifest(database, site, manifest(
            objects=[("cup", [2.0, 0.0, 0.8])], name="second"), settings)
        worker = Worker(database, settings)
        while worker.run_once():
            pass
        with database.reading() as db:
            record = jobs.get(db, job2.id)
            assert record is not None
            assert (record.status, record.attempts) == ("failed", 2)
