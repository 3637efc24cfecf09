"""Session files (RGB, depth, clouds of a bundle): which blob holds each path, and the
worker's perceive record (app.services.perceive)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from app.db import geometry
from app.db.models import SessionFile, SessionPerception

KINDS = ("rgb", "depth", "cloud", "other")


@dataclass(frozen=True)
class StoredFile:
    """A bundle entry put in the blob store: ``path`` inside the bundle, its blob."""

    path: str
    sha256: str
    size: int
    kind: str


def add(db: Session, session_id: str, files: Iterable[StoredFile]) -> None:
    """The session's files, in the session's transaction (their blobs are already put)."""
    rows = [{"session_id": session_id, "path": f.path, "sha256": f.sha256, "size": f.size,
             "kind": f.kind} for f in files]
    if rows:
        db.execute(insert(SessionFile), rows)


def of_session(db: Session, session_id: str) -> dict[str, StoredFile]:
    """The session's files by path."""
    rows = db.scalars(select(SessionFile).where(SessionFile.session_id == session_id))
    return {r.path: StoredFile(r.path, r.sha256, r.size, r.kind) for r in rows}


def referenced_digests(db: Session) -> set[str]:
    """Every blob some row points at (for ``BlobStore.remove_orphans``)."""
    files = set(db.scalars(select(SessionFile.sha256).distinct()))
    grids = db.scalars(select(SessionPerception.depth_grids_sha256)
                       .where(SessionPerception.depth_grids_sha256.is_not(None)))
    return files | {g for g in grids if g is not None} | geometry.referenced_digests(db)


def perception(db: Session, session_id: str) -> SessionPerception | None:
    return db.get(SessionPerception, session_id)


def add_perception(db: Session, session_id: str, perceived_at: datetime,
                   depth_grids_sha256: str | None, summary: dict[str, Any]) -> None:
    db.add(SessionPerception(session_id=session_id, perceived_at=perceived_at,
                             depth_grids_sha256=depth_grids_sha256, summary=summary))
    db.flush()
