"""``DELETE /api/v1/sites/{site}/sessions/{id}`` while the site is being processed: 409.

The site is made busy the real way: the app's own in-process worker claims the site's job
and runs it, held inside ``process_site`` (after the perceive step, with the job
``running`` and the site lock taken) until the test lets it go. Meanwhile a delete of a
session processed earlier, of the session being processed, and of one uploaded after the
run started (still ``queued``) each answer 409 with a problem document and change
nothing: rows, files and blobs stay. Once the run has finished, the same delete answers
202 with the job that recomputes the map, and the session's rows and blobs are gone.
Runs on SQLite and PostgreSQL (the ``client`` fixture's parametrised database).
"""

from __future__ import annotations

import io
import json
import threading
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from sqlalchemy import func, select

from app.blobs import BlobStore
from app.db import files
from app.db.database import Database
from app.db.models import Base, Job
from app.services.processing import process_site
from app.settings import Settings
from tests.conftest import ADMIN_HEADERS, wait_for_job
from tests.factories import manifest

SITE = "busy-home"
API = f"/api/v1/sites/{SITE}"
START = datetime(2026, 12, 1, 8, tzinfo=UTC)
HOLD_TIMEOUT_S = 60.0
# every table whose rows belong to one session (the sessions table by its own id)
SESSION_TABLES = sorted(
    (t for t in Base.metadata.sorted_tables if "session_id" in t.c or t.name == "sessions"),
    key=lambda t: t.name,
)


def _png(seed: int) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="PNG", compress_level=1)
    return out.getvalue()


def _bundle(seed: int, start: datetime) -> bytes:
    """A three-frame zip bundle with one RGB PNG per frame (distinct per seed)."""
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8])], start=start, frames=3,
                   name=f"patrol {seed}")
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        for i, frame in enumerate(doc["frames"]):
            frame["rgb"] = f"rgb/{i:06d}.png"
            z.writestr(frame["rgb"], _png(seed * 100 + i))
        z.writestr("manifest.json", json.dumps(doc))
    return out.getvalue()


def _post(client: TestClient, seed: int, start: datetime) -> dict[str, Any]:
    r = client.post(f"{API}/sessions", content=_bundle(seed, start),
                    headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    return r.json()  # type: ignore[no-any-return]


@dataclass
class Held:
    """The worker held inside ``process_site`` until ``release`` is set."""

    entered: threading.Event
    release: threading.Event


@pytest.fixture
def held(monkeypatch: pytest.MonkeyPatch) -> Iterator[Held]:
    """Wrap the worker's ``process_site`` so that, once armed (``entered`` cleared), a run
    waits for ``release``; released at teardown so the worker can stop."""
    gate = Held(threading.Event(), threading.Event())
    gate.release.set()

    def holding(*args: Any, **kwargs: Any) -> Any:
        gate.entered.set()
        assert gate.release.wait(HOLD_TIMEOUT_S), "the test never released the worker"
        return process_site(*args, **kwargs)

    monkeypatch.setattr("app.worker.process_site", holding)
    yield gate
    gate.release.set()


def _snapshot(database: Database, blobs: BlobStore, session_id: str) -> dict[str, Any]:
    """The session's rows per table, its stored files and whether each blob exists."""
    with database.reading() as db:
        rows = {t.name: db.scalar(select(func.count()).select_from(t).where(
            (t.c.id if t.name == "sessions" else t.c.session_id) == session_id))
            for t in SESSION_TABLES}
        stored = {f.path: f.sha256 for f in files.of_session(db, session_id).values()}
        perception = files.perception(db, session_id)
    digests = set(stored.values())
    if perception is not None and perception.depth_grids_sha256:
        digests.add(perception.depth_grids_sha256)
    return {"rows": rows, "files": stored,
            "blobs": {d: blobs.exists(d) for d in sorted(digests)}}


def _site_jobs(database: Database) -> int:
    with database.reading() as db:
        return int(db.scalar(select(func.count()).select_from(Job).where(
            Job.site_id == SITE)) or 0)


def _assert_busy(r: Any, session_id: str) -> None:
    assert r.status_code == 409, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert {"type", "title", "status", "detail"} <= set(doc), doc
    assert doc["status"] == 409
    assert doc["type"].endswith("/busy"), doc
    assert session_id in doc["detail"] and "being processed" in doc["detail"], doc


@pytest.mark.parametrize("target", ["processed", "running", "queued"])
def test_delete_while_site_is_processed_is_409_then_succeeds(
    client: TestClient, settings: Settings, held: Held, target: str,
) -> None:
    database: Database = client.app.state.database  # type: ignore[attr-defined]
    blobs = BlobStore(settings.blob_dir)
    r = client.put(API, json={"name": "Home"}, headers=ADMIN_HEADERS)
    assert r.status_code == 201, r.text
    first = _post(client, 1, START)
    assert wait_for_job(client, first["job"]["id"])["status"] == "succeeded"

    held.release.clear()
    held.entered.clear()
    running = _post(client, 2, START + timedelta(days=1))
    assert held.entered.wait(HOLD_TIMEOUT_S), "the worker never started the site's run"
    assert client.get(f"/api/v1/jobs/{running['job']['id']}",
                      headers=ADMIN_HEADERS).json()["status"] == "running"
    queued = _post(client, 3, START + timedelta(days=2))
    assert client.get(f"/api/v1/jobs/{queued['job']['id']}",
                      headers=ADMIN_HEADERS).json()["status"] == "queued"
    victim = {"processed": first, "running": running, "queued": queued}[target]["session"]["id"]

    before = _snapshot(database, blobs, victim)
    assert before["rows"]["sessions"] == 1 and before["rows"]["frames"] == 3
    assert set(before["files"]) == {"manifest.json", *(f"rgb/{i:06d}.png" for i in range(3))}
    assert all(before["blobs"].values()), before
    jobs_before = _site_jobs(database)
    r = client.delete(f"{API}/sessions/{victim}", headers=ADMIN_HEADERS)
    _assert_busy(r, victim)
    assert _snapshot(database, blobs, victim) == before
    assert _site_jobs(database) == jobs_before
    assert client.get(f"{API}/sessions/{victim}", headers=ADMIN_HEADERS).status_code == 200

    held.release.set()
    for upload in (running, queued):
        assert wait_for_job(client, upload["job"]["id"])["status"] == "succeeded"
    before = _snapshot(database, blobs, victim)  # the perceive step may have added rows
    r = client.delete(f"{API}/sessions/{victim}", headers=ADMIN_HEADERS)
    assert r.status_code == 202, r.text
    assert r.headers["location"] == f"/api/v1/jobs/{r.json()['id']}"
    assert wait_for_job(client, r.json()["id"])["status"] == "succeeded"
    after = _snapshot(database, blobs, victim)
    assert not any(after["rows"].values()), after
    assert not after["files"]
    assert not any(blobs.exists(d) for d in before["blobs"]), before
    assert client.get(f"{API}/sessions/{victim}", headers=ADMIN_HEADERS).status_code == 404
    listed = [s["id"] for s in client.get(f"{API}/sessions", headers=ADMIN_HEADERS).json()]
    assert victim not in listed and len(listed) == 2
