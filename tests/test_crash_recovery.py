"""A worker killed in the middle of a run leaves no half session, and the retry finishes it.

The real ``objmap serve`` runs as a subprocess on SQLite. A backlog of sessions is uploaded
over HTTP while its worker is off (so that one run covers all of it, whatever the speed of
the machine); then the server is restarted with its worker, SIGKILLed while the worker is
inside the second chunk of results (``processing.CHUNK_SESSIONS``), and the database is
inspected directly: results exist for a prefix of the time order, each of them whole, and
every other session is still ``queued``. A second start retries the interrupted job, and
the map it ends with equals the map that the same uploads give through the same app when
nothing interrupts the run.

The robot uploads its latest patrol first and then its backlog, so the job that the worker
claims (the oldest one) belongs to the last session in time order and stays ``running``
until the last chunk; the run adopts the site's other queued jobs, and each shows the
run's progress until the chunk holding its session is stored.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app import worker as app_worker
from app.api.app import create_app
from app.db.database import Database
from app.db.migrate import upgrade
from app.db.models import (
    Job,
    MovabilityRecord,
    ObjectRecord,
    ObjectStateRecord,
    SessionRecord,
    SessionResult,
)
from app.db.snapshots import load
from app.domain.map_state import ObjectState
from app.services.processing import CHUNK_SESSIONS
from app.settings import Settings
from app.simulator.scale import synthetic_sessions
from app.worker import Worker
from tests.servers import TOKEN, Server, servers

__all__ = ["servers"]  # the fixture

pytestmark = pytest.mark.slow

N_SESSIONS = CHUNK_SESSIONS + 8  # one whole chunk stored, the next one in flight at the kill
RUN_TIMEOUT = 45.0




def _upload_order() -> list[dict[str, Any]]:
    """The manifests: the latest patrol first, then the backlog in time order."""
    manifests = synthetic_sessions(N_SESSIONS, 500, 300, np.random.default_rng(2026),
                                   changes_per_session=6)
    return [manifests[-1], *manifests[:-1]]


def _upload(client: httpx.Client | TestClient, manifest: dict[str, Any]) -> str:
    r = client.post("/api/v1/sites/home/sessions", content=orjson.dumps(manifest),
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 202, r.text
    return str(r.json()["job"]["id"])


def _wait_all(client: httpx.Client, job_ids: list[str], server: Server) -> list[dict[str, Any]]:
    deadline = time.monotonic() + RUN_TIMEOUT
    while True:
        docs = [client.get(f"/api/v1/jobs/{j}").json() for j in job_ids]
        if all(d["status"] in ("succeeded", "failed") for d in docs):
            return docs
        if time.monotonic() > deadline:
            pending = [(d["id"], d["status"], d["progress"]) for d in docs
                       if d["status"] not in ("succeeded", "failed")]
            pytest.fail(f"{server.name}: jobs not finished after {RUN_TIMEOUT} s: {pending}\n"
                        f"{server.log_tail()}")
        time.sleep(0.1)


def _map(client: httpx.Client | TestClient) -> dict[str, Any]:
    return {
        "objects": client.get("/api/v1/sites/home/objects").json(),
        "movability": client.get("/api/v1/sites/home/movability").json(),
        "sessions": [(s["name"], s["started_at"], s["status"])
                     for s in client.get("/api/v1/sites/home/sessions").json()],
    }


def _check_no_half_session(url: str, *, jobs_follow: bool = True) -> dict[str, Any]:
    """Inspect the database of a killed worker; return what was stored.

    With ``jobs_follow``, also check that a session's job has succeeded exactly when the
    session is stored (not so after a recomputation: the jobs of the sessions that are
    replayed have succeeded before)."""
    database = Database.connect(url)
    try:
        with database.reading() as db:
            order = list(db.scalars(select(SessionRecord).where(SessionRecord.site_id == "home")
                                    .order_by(SessionRecord.started_at, SessionRecord.id)))
            stored = {r.session_id: r for r in db.scalars(select(SessionResult))}
            state_rows = dict(db.execute(select(ObjectStateRecord.session_id, func.count())
                                         .group_by(ObjectStateRecord.session_id)).all())
            mov_rows = dict(db.execute(select(MovabilityRecord.session_id, func.count())
                                       .group_by(MovabilityRecord.session_id)).all())
            objects = dict(db.execute(select(ObjectRecord.number,
                                             ObjectRecord.first_session_id)).all())
            job_rows = list(db.scalars(select(Job)))
    finally:
        database.dispose()

    # results exist for a prefix of the time order, numbered 0..k-1
    have = [s.id in stored for s in order]
    k = sum(have)
    assert have == [True] * k + [False] * (len(order) - k), have
    assert [stored[s.id].seq for s in order[:k]] == list(range(k))
    latest = None
    for s in order:
        if s.id in stored:
            state = load(stored[s.id].snapshot, stored[s.id].observers)
            observed = int(np.count_nonzero(state.state != ObjectState.UNKNOWN))
            assert s.status == "processed", (s.name, s.status)
            assert observed > 0
            assert state_rows.get(s.id, 0) == observed, s.name
            assert mov_rows.get(s.id, 0) == len(set(state.label.tolist())), s.name
            latest = state
        else:
            assert s.status == "queued", (s.name, s.status)
            assert state_rows.get(s.id, 0) == 0, s.name
            assert mov_rows.get(s.id, 0) == 0, s.name
    # every object row comes from a stored session, and they are exactly the map's objects
    assert all(first in stored for first in objects.values())
    assert set(objects) == (set(latest.number.tolist()) if latest is not None else set())
    # a session's job has succeeded iff the session is stored; the others wait or run
    by_session = {j.session_id: j for j in job_rows}
    for s in order:
        if not jobs_follow:
            break
        expected = ("succeeded",) if s.id in stored else ("queued", "running")
        assert by_session[s.id].status in expected, (s.name, by_session[s.id].status)
    return {"stored": k, "running": [j.id for j in job_rows if j.status == "running"]}


@contextmanager
def _home_site(root: Path) -> Iterator[tuple[TestClient, Database, Settings]]:
    """The app in this process (worker off) over a fresh SQLite file, with site ``home``."""
    url = f"sqlite:///{root / 'objmap.db'}"
    upgrade(url)
    settings = Settings(data_dir=root / "data", database_url=url, admin_token=TOKEN,
                        in_process_worker=False)
    database = Database.connect(url)
    try:
        with TestClient(create_app(settings, database),
                        headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            assert c.put("/api/v1/sites/home", json={"name": "Home"}).status_code == 201
            yield c, database, settings
    finally:
        database.dispose()


def _uninterrupted(root: Path, manifests: list[dict[str, Any]]) -> dict[str, Any]:
    """The same uploads through the same ASGI app in this process, then one worker run that
    nothing interrupts."""
    with _home_site(root) as (c, database, settings):
        job_ids = [_upload(c, m) for m in manifests]
        worker = Worker(database, settings)
        assert worker.run_once()
        assert not worker.run_once()
        docs = [c.get(f"/api/v1/jobs/{j}").json() for j in job_ids]
        assert [d["status"] for d in docs] == ["succeeded"] * N_SESSIONS, docs
        assert docs[0]["result"] == {"replayed_sessions": N_SESSIONS, "from_seq": 0}
        return _map(c)


def test_kill_during_processing_leaves_whole_sessions_and_the_retry_finishes(
    servers: Callable[[str], Server], tmp_path: Path,
) -> None:
    victim = servers("victim")
    victim.start(worker=False, wait=False)
    manifests = _upload_order()

    # the uploads, its worker off: every job waits in the queue
    victim.wait_ready()
    with victim.client() as c:
        assert c.put("/api/v1/sites/home", json={"name": "Home"}).status_code == 201
        job_ids = [_upload(c, m) for m in manifests]
        assert {c.get(f"/api/v1/jobs/{j}").json()["status"] for j in job_ids} == {"queued"}
    victim.stop()

    # with its worker: one run covers the whole backlog; kill it in its second chunk
    victim.start()
    first_chunk = CHUNK_SESSIONS / N_SESSIONS
    claimed = job_ids[0]
    seen: list[tuple[str, float]] = []
    with victim.client() as vc:
        deadline = time.monotonic() + RUN_TIMEOUT
        while True:
            job = vc.get(f"/api/v1/jobs/{claimed}").json()
            seen.append((job["status"], job["progress"]))
            if job["status"] == "running" and first_chunk - 1e-6 <= job["progress"] < 1.0:
                break
            if job["status"] in ("succeeded", "failed"):
                pytest.fail(f"the run ended before the kill: {seen[-5:]}")
            if time.monotonic() > deadline:
                pytest.fail(f"no progress after {RUN_TIMEOUT} s: {seen[-5:]}\n"
                            f"{victim.log_tail()}")
            time.sleep(0.02)
    assert victim.stop(signal.SIGKILL) == -signal.SIGKILL

    found = _check_no_half_session(victim.database_url)
    assert found["stored"] == CHUNK_SESSIONS, found  # the first chunk, not the second
    # the run had adopted every queued job of the site; those of the unstored sessions
    # (the claimed latest patrol and the backlog after the first chunk) are left running
    unstored = [claimed, *job_ids[CHUNK_SESSIONS + 1:]]
    assert sorted(found["running"]) == sorted(unstored), found

    # restart: the orphaned job is queued again and retried from the first session not
    # stored; meanwhile this process computes the map of an uninterrupted run
    victim.start(wait=False)
    reference_root = tmp_path / "reference"
    reference_root.mkdir()
    uninterrupted = _uninterrupted(reference_root, manifests)
    victim.wait_ready()
    with victim.client() as vc:
        docs = _wait_all(vc, job_ids, victim)
        assert [d["status"] for d in docs] == ["succeeded"] * N_SESSIONS, docs
        retried = docs[0]
        assert retried["attempts"] == 2, retried
        assert retried["result"] == {"replayed_sessions": N_SESSIONS - CHUNK_SESSIONS,
                                     "from_seq": CHUNK_SESSIONS}, retried
        recovered = _map(vc)
    victim.stop()
    assert len(recovered["objects"]) > 100
    assert all(status == "processed" for _, _, status in recovered["sessions"])
    assert recovered == uninterrupted


class Killed(BaseException):
    """Stands for SIGKILL in this process: nothing catches it, every open transaction rolls
    back."""


def test_kill_during_a_recomputation_leaves_no_session_marked_processed_without_its_map(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A late session makes the worker drop the results after it and recompute them; a
    crash in the middle leaves those sessions queued again, never `processed` without a map,
    and the next worker finishes the job."""
    manifests = synthetic_sessions(4, 200, 150, np.random.default_rng(11),
                                   changes_per_session=4)
    with _home_site(tmp_path) as (c, database, settings):
        url = settings.resolved_database_url
        for m in manifests[1:]:
            _upload(c, m)
        worker = Worker(database, settings)
        while worker.run_once():
            pass
        late = _upload(c, manifests[0])

        real = app_worker.process_site

        def dies_after_one_session(*args: Any, **kwargs: Any) -> Any:
            database_, site_id, params, progress, notify = args

            def then_die(fraction: float) -> None:
                progress(fraction)
                raise Killed

            return real(database_, site_id, params, then_die, notify, **kwargs)

        monkeypatch.setattr(app_worker, "process_site", dies_after_one_session)
        with pytest.raises(Killed):
            Worker(database, settings).run_once()
        monkeypatch.setattr(app_worker, "process_site", real)
        assert c.get(f"/api/v1/jobs/{late}").json()["status"] == "running"

        found = _check_no_half_session(url, jobs_follow=False)
        assert found == {"stored": 0, "running": [late]}

        restarted = Worker(database, settings)
        assert restarted.recover() == 1
        while restarted.run_once():
            pass
        job = c.get(f"/api/v1/jobs/{late}").json()
        assert (job["status"], job["attempts"]) == ("succeeded", 2), job
        assert _check_no_half_session(url)["stored"] == len(manifests)
