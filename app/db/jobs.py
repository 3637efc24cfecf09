"""The job table: queued work claimed by workers, safe for several worker processes.

On PostgreSQL a claim takes the oldest queued job row with ``FOR UPDATE SKIP LOCKED``, so
two workers never take the same job; the site itself is guarded by an advisory lock held
for the whole processing (see ``app.worker``). On SQLite the write lock serialises claims.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import Job

QUEUED, RUNNING, SUCCEEDED, FAILED = "queued", "running", "succeeded", "failed"


def add(db: Session, site_id: str, session_id: str | None, kind: str = "process") -> Job:
    job = Job(
        id=new_id(), site_id=site_id, session_id=session_id, kind=kind, status=QUEUED,
        progress=0.0, error=None, attempts=0, worker_id=None, created_at=utcnow(),
        started_at=None, heartbeat_at=None, finished_at=None, result=None,
    )
    db.add(job)
    db.flush()
    return job


def get(db: Session, job_id: str) -> Job | None:
    return db.get(Job, job_id)


def for_session(db: Session, session_id: str) -> Job | None:
    return db.scalar(
        select(Job).where(Job.session_id == session_id).order_by(Job.created_at.desc()).limit(1)
    )


def claim(db: Session, worker_id: str, skip_sites: set[str]) -> Job | None:
    """Mark the oldest queued job of a site not in ``skip_sites`` as running, and return it."""
    query = select(Job).where(Job.status == QUEUED).order_by(Job.created_at, Job.id).limit(1)
    if skip_sites:
        query = query.where(Job.site_id.not_in(skip_sites))
    if db.get_bind().dialect.name == "postgresql":
        query = query.with_for_update(skip_locked=True)
    job = db.scalar(query)
    if job is None:
        return None
    now = utcnow()
    job.status, job.worker_id, job.started_at, job.heartbeat_at = RUNNING, worker_id, now, now
    job.attempts += 1
    db.flush()
    return job


def release(db: Session, job_id: str, worker_id: str) -> None:
    """Give a claimed job back to the queue (its site was busy elsewhere), unless the worker
    that holds the site finished it meanwhile: only a job still running for us goes back."""
    db.execute(
        update(Job).where(Job.id == job_id, Job.status == RUNNING, Job.worker_id == worker_id)
        .values(status=QUEUED, worker_id=None, attempts=Job.attempts - 1)
    )


def adopt(db: Session, site_id: str, worker_id: str) -> None:
    """Take every queued job of a site whose lock this worker holds: one run of the site
    processes all its pending sessions, so their jobs show it running and its progress."""
    now = utcnow()
    db.execute(
        update(Job).where(Job.site_id == site_id, Job.status == QUEUED)
        .values(status=RUNNING, worker_id=worker_id, started_at=now, heartbeat_at=now,
                attempts=Job.attempts + 1)
    )


def heartbeat(db: Session, site_id: str, worker_id: str, progress: float) -> None:
    """Progress of the jobs this worker runs for the site, and proof that it is alive."""
    db.execute(
        update(Job).where(Job.site_id == site_id, Job.worker_id == worker_id,
                          Job.status == RUNNING)
        .values(progress=progress, heartbeat_at=utcnow())
    )


def retry_or_fail(db: Session, job_ids: list[str], max_attempts: int, error: str) -> None:
    """After a failed run: jobs with attempts left go back to the queue, the rest fail."""
    for job in db.scalars(select(Job).where(Job.id.in_(job_ids))):
        if job.attempts >= max_attempts:
            job.status, job.error, job.finished_at = FAILED, error, utcnow()
        else:
            job.status, job.worker_id, job.error = QUEUED, None, error
    db.flush()


def running_for(db: Session, site_id: str, worker_id: str) -> list[str]:
    return list(db.scalars(select(Job.id).where(
        Job.site_id == site_id, Job.worker_id == worker_id, Job.status == RUNNING)))


def open_for_site(db: Session, site_id: str) -> list[Job]:
    return list(db.scalars(
        select(Job).where(Job.site_id == site_id, Job.status.in_((QUEUED, RUNNING)))
    ))


def finish(
    db: Session, job_ids: list[str], status: str, error: str | None = None,
    result: dict[str, Any] | None = None,
) -> None:
    if job_ids:
        db.execute(
            update(Job).where(Job.id.in_(job_ids)).values(
                status=status, error=error, progress=1.0 if status == SUCCEEDED else Job.progress,
                finished_at=utcnow(), result=result,
            )
        )


def requeue_stale(db: Session, older_than: timedelta, max_attempts: int,
                  now: datetime | None = None) -> int:
    """Jobs whose worker died (no heartbeat) go back to the queue, or fail after retries."""
    limit = (now or utcnow()) - older_than
    stale = list(db.scalars(
        select(Job).where(Job.status == RUNNING, Job.heartbeat_at < limit)
    ))
    for job in stale:
        if job.attempts >= max_attempts:
            job.status, job.error, job.finished_at = FAILED, "worker died too often", utcnow()
        else:
            job.status, job.worker_id = QUEUED, None
    db.flush()
    return len(stale)


def requeue_all_running(db: Session) -> int:
    """At start-up of the only worker (SQLite), every running job is an orphan."""
    result = db.execute(
        update(Job).where(Job.status == RUNNING).values(status=QUEUED, worker_id=None)
    )
    return int(result.rowcount)  # type: ignore[attr-defined]
