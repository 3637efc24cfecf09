"""Frame storage upkeep (issue 3 item 5): retention of raw frames, orphan clean-up, and
deleting a session with its files.

- **Retention** (``OBJMAP_FRAME_RETENTION_DAYS``, off by default): the ``session_files``
  rows of the RGB and depth frames of sessions that started more than N days ago are
  deleted; their blobs then go with the orphan clean-up. The map, its diffs and each
  session's depth grids (the perceive step's record) stay, so a replay of the site gives
  the same map; a snapshot of those sessions falls back to the evidence of an earlier
  session whose frames are still stored, or answers 404.
- **Orphans**: blobs no row points at, older than ``OBJMAP_ORPHAN_GRACE_SECONDS`` (an
  upload writes its blobs before its rows commit), are removed.
- Both run as one periodic task of the notification dispatcher (``app.runtime``), at most
  every ``OBJMAP_STORAGE_CLEANUP_SECONDS``.
- **Deleting a session** removes its rows (the database cascades), the blobs no other row
  points at, and queues a job for its site, which recomputes the map from the log without
  it (``app.services.processing`` finds the first stale position).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.blobs import BlobStore
from app.db import files, geometry, jobs
from app.db.database import Database
from app.db.ids import utcnow
from app.db.models import Job, SessionFile, SessionPerception, SessionRecord
from app.settings import Settings

log = logging.getLogger(__name__)

FRAME_KINDS = ("rgb", "depth")
MTIME_SLACK_S = 1.0


def expire_frames(database: Database, days: float, now: datetime | None = None) -> int:
    """Delete the frame rows of sessions started more than ``days`` ago; return how many."""
    cutoff = (now or utcnow()) - timedelta(days=days)
    old = select(SessionRecord.id).where(SessionRecord.started_at < cutoff)
    with database.writing() as db:
        result = db.execute(delete(SessionFile).where(
            SessionFile.kind.in_(FRAME_KINDS), SessionFile.session_id.in_(old)))
    removed = int(getattr(result, "rowcount", 0) or 0)
    if removed:
        log.info("retention: %d frame files of sessions before %s deleted", removed, cutoff)
    return removed


def remove_orphans(database: Database, blobs: BlobStore, grace_s: float,
                   now: float | None = None) -> int:
    with database.reading() as db:
        referenced = files.referenced_digests(db)
    removed = blobs.remove_orphans(referenced, older_than_s=grace_s, now=now)
    if removed:
        log.info("removed %d orphan blobs", removed)
    return removed


@dataclass
class StorageUpkeep:
    """The periodic task: retention, then orphans, at most every ``interval_s``."""

    settings: Settings
    interval_s: float | None = None
    _last: float = field(default=float("-inf"), init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False)

    def __call__(self, database: Database) -> dict[str, int]:
        interval = (self.interval_s if self.interval_s is not None
                    else self.settings.storage_cleanup_seconds)
        with self._lock:
            if time.monotonic() - self._last < interval:
                return {}
            self._last = time.monotonic()
        return run_upkeep(database, self.settings)


def run_upkeep(database: Database, settings: Settings) -> dict[str, int]:
    expired = 0
    if settings.frame_retention_days is not None:
        expired = expire_frames(database, settings.frame_retention_days)
    orphans = remove_orphans(database, BlobStore(settings.blob_dir),
                             settings.orphan_grace_seconds)
    return {"expired_files": expired, "orphan_blobs": orphans}


class SessionBusy(RuntimeError):
    """The session, or its site, is being processed."""


def _digests(db: Session, record: SessionRecord) -> dict[str, float]:
    """The session's blobs, each with when this session last wrote it (its upload; the
    perceive step for the depth grids, the geometric step for its blobs)."""
    uploaded = record.uploaded_at.timestamp()
    out = {d: uploaded for d in db.scalars(
        select(SessionFile.sha256).where(SessionFile.session_id == record.id))}
    perception = db.get(SessionPerception, record.id)
    if perception is not None and perception.depth_grids_sha256:
        out[perception.depth_grids_sha256] = perception.perceived_at.timestamp()
    shape = geometry.get(db, record.id)
    if shape is not None and shape.reconstruction_sha256:
        out[shape.reconstruction_sha256] = shape.reconstructed_at.timestamp()
    if shape is not None and shape.changes_sha256:
        out[shape.changes_sha256] = time.time()  # only this record points at it
    return out


def delete_session(database: Database, blobs: BlobStore, record: SessionRecord) -> Job:
    """Delete the session and its files; queue its site's map recomputation (the job)."""
    with database.writing() as db:
        current = db.get(SessionRecord, record.id)
        if current is None:
            raise KeyError(record.id)
        running = [j for j in jobs.open_for_site(db, record.site_id)
                   if j.status == jobs.RUNNING or j.session_id == record.id]
        if current.status == "queued" or running:
            raise SessionBusy(record.id)
        candidates = _digests(db, current)
        db.delete(current)
        db.flush()
        job = jobs.add(db, record.site_id, None)
    with database.reading() as db:
        referenced = files.referenced_digests(db)
    # a blob touched after this session's upload may be another upload's, in flight: the
    # orphan clean-up takes it later if nothing comes to point at it
    gone = []
    for digest, written in candidates.items():
        if digest in referenced:
            continue
        try:
            if blobs.path(digest).stat().st_mtime <= written + MTIME_SLACK_S:
                gone.append(digest)
        except FileNotFoundError:
            continue
    removed = blobs.delete(gone)
    log.info("deleted session %s and %d of its blobs; site %s queued (job %s)",
             record.id, removed, record.site_id, job.id)
    return job
