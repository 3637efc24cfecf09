"""The worker: claims jobs from the database and brings their site's map up to date.

One site is processed by one worker at a time: on PostgreSQL a session-level advisory
lock per site, held on its own connection for the whole run; on SQLite (one process) an
in-process lock. Different sites proceed in parallel on as many workers as there are.
A worker that dies leaves its job ``running`` with an old heartbeat; the next worker puts
it back in the queue, and since results are written whole sessions at a time, the retry
starts from the first session that is not stored.
"""

from __future__ import annotations

import fcntl
import logging
import os
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import timedelta
from typing import Any

from sqlalchemy import text

from app.blobs import BlobStore
from app.db import jobs
from app.db.database import Database
from app.db.ids import new_id
from app.domain.lifting import LiftParams
from app.domain.map_update import MapParams
from app.memory import release_memory, tune_allocator
from app.notify.events import EventSettings
from app.perception.detector import Detector, shared_detector
from app.services import geometry, perceive
from app.services.geometry import GeometryRunner
from app.services.processing import Outcome, fail_session, process_site
from app.settings import Settings

log = logging.getLogger(__name__)

_local_locks: dict[str, threading.Lock] = {}
_held_files: dict[str, int] = {}


class WorkerBusy(RuntimeError):
    """Another process already runs the worker of this SQLite database."""


def hold_sqlite_worker_lock(database_path: str | None) -> None:
    """SQLite has one worker process: the first to start holds an exclusive lock on a file
    beside the database until it exits, and any other process refuses to start, rather
    than requeue the jobs the first one is running. Held once per process."""
    if not database_path or database_path == ":memory:":
        return
    path = f"{database_path}.worker-lock"
    with _local_guard:
        if path in _held_files:
            return
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise WorkerBusy(
                f"another process runs the worker of {database_path}; SQLite has one worker "
                "(use PostgreSQL for several)"
            ) from None
        _held_files[path] = fd
_local_guard = threading.Lock()


def job_result(perceived: dict[str, dict[str, Any]], shaped: dict[str, dict[str, Any]],
               outcome: Outcome) -> dict[str, Any]:
    """What a finished job reports, as the run stood when the job's session was stored
    (a run stores sessions in chunks): how many sessions it had recomputed by then and
    from which, the perception and reconstruction of the run's sessions, the geometric
    step of those stored so far, and all their warnings in one list."""
    result: dict[str, Any] = {"replayed_sessions": outcome.replayed,
                              "from_seq": outcome.from_seq}
    if perceived:
        result["perception"] = perceived
    if shaped:
        result["reconstruction"] = shaped
    if outcome.geometry:
        result["geometry"] = outcome.geometry
    warnings = [w for part in (perceived, shaped, outcome.geometry)
                for p in part.values() for w in p.get("warnings", [])]
    if warnings:
        result["warnings"] = warnings
    return result


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{new_id()[:6]}"


class Worker:
    """Runs jobs until told to stop; ``run_once`` does at most one."""

    def __init__(self, database: Database, settings: Settings,
                 params: MapParams | None = None) -> None:
        tune_allocator()  # big buffers from mappings, returned when freed (app.memory)
        self.database = database
        self.settings = settings
        self.params = params or MapParams()
        self.blobs = BlobStore(settings.blob_dir)
        self.name = worker_name()
        self.wake = threading.Event()
        self.stopping = threading.Event()

    def recover(self) -> int:
        """Requeue jobs of dead workers (all running ones, for the only worker of SQLite)."""
        with self.database.writing() as db:
            if self.database.is_postgres:
                return jobs.requeue_stale(
                    db, timedelta(seconds=self.settings.job_stale_seconds),
                    self.settings.job_max_attempts,
                )
            hold_sqlite_worker_lock(self.database.engine.url.database)
            return jobs.requeue_all_running(db)

    @contextmanager
    def site_lock(self, site_id: str) -> Iterator[bool]:
        if self.database.is_postgres:
            with self.database.engine.connect() as conn:
                got = bool(conn.execute(
                    text("SELECT pg_try_advisory_lock(hashtext(:s))"), {"s": site_id}
                ).scalar())
                conn.commit()
                try:
                    yield got
                finally:
                    if got:
                        conn.execute(text("SELECT pg_advisory_unlock(hashtext(:s))"),
                                     {"s": site_id})
                        conn.commit()
            return
        with _local_guard:
            lock = _local_locks.setdefault(site_id, threading.Lock())
        got = lock.acquire(blocking=False)
        try:
            yield got
        finally:
            if got:
                lock.release()

    def run_once(self) -> bool:
        """Claim one job and process its site. False when there was nothing to do."""
        busy: set[str] = set()
        while True:
            with self.database.writing() as db:
                if self.database.is_postgres:
                    jobs.requeue_stale(db, timedelta(seconds=self.settings.job_stale_seconds),
                                       self.settings.job_max_attempts)
                job = jobs.claim(db, self.name, busy)
                if job is None:
                    return False
                job_id, site_id = job.id, job.site_id
            with self.site_lock(site_id) as got:
                if not got:
                    with self.database.writing() as db:
                        jobs.release(db, job_id, self.name)
                    busy.add(site_id)
                    continue
                self._process(job_id, site_id)
                return True

    def _process(self, job_id: str, site_id: str) -> None:
        try:
            self._run_job(job_id, site_id)
        finally:
            release_memory()

    def _run_job(self, job_id: str, site_id: str) -> None:
        with self.database.writing() as db:
            jobs.adopt(db, site_id, self.name)

        def progress(fraction: float) -> None:
            with self.database.writing() as db:
                jobs.heartbeat(db, site_id, self.name, fraction)

        try:
            perceived = self._perceive(site_id, progress)
            release_memory()
            shaped = self._reconstruct(site_id, progress)
            release_memory()
            runner = (GeometryRunner(self.database, self.blobs, self._geometry_settings())
                      if self.settings.geometry else None)
            outcome = process_site(self.database, site_id, self.params, progress,
                                   EventSettings.from_settings(self.settings),
                                   blobs=self.blobs if self.settings.depth_visibility else None,
                                   geometry=runner,
                                   job_result=lambda o: job_result(perceived, shaped, o))
        except Exception as exc:
            log.exception("processing site %s failed (job %s)", site_id, job_id)
            with self.database.writing() as db:
                jobs.retry_or_fail(db, jobs.running_for(db, site_id, self.name),
                                   self.settings.job_max_attempts,
                                   f"{type(exc).__name__}: {exc}")
            return
        with self.database.writing() as db:
            # jobs whose sessions were already stored by an earlier run end here
            jobs.finish(db, jobs.running_for(db, site_id, self.name), jobs.SUCCEEDED,
                        result=job_result(perceived, shaped, outcome))

    def _detector(self) -> Detector | None:
        if self.settings.detector_model is None:
            return None
        return shared_detector(self.settings)

    def _perceive(self, site_id: str, progress: Callable[[float], None]
                  ) -> dict[str, dict[str, Any]]:
        """Detect and lift the site's new sessions (once each), with per-frame progress;
        a session that cannot be perceived fails alone, as a bad session does in the
        replay."""
        out: dict[str, dict[str, Any]] = {}
        for record in perceive.pending(self.database, site_id):
            try:
                out[record.id] = perceive.perceive_session(
                    self.database, self.blobs, record, self._detector, progress,
                    LiftParams(min_confidence=self.settings.lift_min_confidence),
                    depth_grids=self.settings.depth_visibility,
                    grid_budget_bytes=self.settings.depth_grid_budget_bytes)
            except Exception as exc:
                log.exception("perceiving session %s failed", record.id)
                fail_session(self.database, site_id, record.id,
                             f"{type(exc).__name__}: {exc}")
        return out

    def _geometry_settings(self) -> geometry.GeometrySettings:
        return geometry.GeometrySettings(voxel_size=self.settings.geometry_voxel_size,
                                         frame_stride=self.settings.geometry_frame_stride)

    def _reconstruct(self, site_id: str, progress: Callable[[float], None]
                     ) -> dict[str, dict[str, Any]]:
        """Reconstruct the site's new RGB-D sessions (once each), with per-frame progress."""
        if not self.settings.geometry:
            return {}
        step = self._geometry_settings()
        return {record.id: geometry.reconstruct_session(self.database, self.blobs, record,
                                                        step, progress)
                for record in geometry.pending(self.database, site_id)}

    def run_forever(self) -> None:
        self.recover()
        while not self.stopping.is_set():
            try:
                did = self.run_once()
            except Exception:
                log.exception("worker loop error")
                did = False
            if not did:
                self.wake.wait(self.settings.worker_poll_seconds)
                self.wake.clear()

    def start_thread(self) -> threading.Thread:
        thread = threading.Thread(target=self.run_forever, name="objmap-worker", daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        self.stopping.set()
        self.wake.set()
