"""A job ends in the transaction that stores its session: whoever reads the job the moment
the session is stored finds it succeeded *with* its result, never succeeded with none."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from app.db import jobs, sessions
from app.services import processing
from app.worker import Worker
from tests.conftest import site_database, store_manifest
from tests.factories import manifest

START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def test_job_succeeds_with_its_result_in_the_session_transaction(
        tmp_path: Path, database_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    with site_database(tmp_path, database_url) as (database, site, settings):
        job_ids = [store_manifest(database, site, manifest(
            objects=[("cup", [2.0, 0.0, 0.8])], name=f"p{i}", start=START + timedelta(days=i)),
            settings)[1].id for i in range(2)]

        seen: list[tuple[str, str, Any]] = []
        real_write = processing._write

        def write_then_look(*args: Any, **kwargs: Any) -> None:
            real_write(*args, **kwargs)  # committed: what a polling client can see now
            with database.reading() as db:
                for job_id in job_ids:
                    record = jobs.get(db, job_id)
                    assert record is not None
                    session = sessions.get(db, site.id, record.session_id)
                    assert session is not None
                    seen.append((session.status, record.status, record.result))

        monkeypatch.setattr(processing, "_write", write_then_look)
        assert Worker(database, settings).run_once()

    assert seen, "the worker stored no session"
    for session_status, job_status, result in seen:
        assert session_status == "processed"
        assert job_status == "succeeded"
        assert result is not None and result["replayed_sessions"] >= 1, result
        assert result["from_seq"] == 0

