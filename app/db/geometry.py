"""The geometric step's records (``SessionGeometry``): reconstructions and changes."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import SessionGeometry


def get(db: Session, session_id: str) -> SessionGeometry | None:
    return db.get(SessionGeometry, session_id)


def of_sessions(db: Session, session_ids: list[str]) -> dict[str, SessionGeometry]:
    """The records of these sessions that have one."""
    if not session_ids:
        return {}
    rows = db.scalars(select(SessionGeometry).where(SessionGeometry.session_id.in_(session_ids)))
    return {r.session_id: r for r in rows}


def add_reconstruction(db: Session, session_id: str, at: datetime, sha256: str | None,
                       summary: dict[str, Any]) -> None:
    db.add(SessionGeometry(session_id=session_id, reconstructed_at=at,
                           reconstruction_sha256=sha256, summary=summary))
    db.flush()


def set_changes(db: Session, session_id: str, reference_id: str | None,
                previous_id: str | None, sha256: str, changes: dict[str, Any]) -> None:
    row = db.get(SessionGeometry, session_id)
    if row is None:
        return
    row.reference_id, row.previous_id = reference_id, previous_id
    row.changes_sha256, row.changes = sha256, changes
    db.flush()


def referenced_digests(db: Session) -> set[str]:
    """The blobs the geometric records point at."""
    out: set[str] = set()
    for reconstruction, changes in db.execute(select(
            SessionGeometry.reconstruction_sha256, SessionGeometry.changes_sha256)):
        out.update(d for d in (reconstruction, changes) if d is not None)
    return out
