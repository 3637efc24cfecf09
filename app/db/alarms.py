"""Alarms: recorded at once, answered when the first patrol after them is processed.

Statuses: ``waiting`` (no patrol has finished since it fired), ``unanswered`` (still no
patrol ``alarm_answer_timeout_seconds`` after it fired; ``alarm.unanswered`` was emitted
once), ``answered`` (the diff of its patrol is stored; a late patrol still answers an
unanswered alarm).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import Alarm, SessionRecord

WAITING, UNANSWERED, ANSWERED = "waiting", "unanswered", "answered"
OPEN = (WAITING, UNANSWERED)
"""Statuses of alarms that a finished patrol answers."""


def add(
    db: Session, *, site_id: str, fired_at: datetime, source: str | None, kind: str | None,
    details: dict[str, Any] | None, idempotency_key: str | None,
    reference_session_id: str | None, request_hash: str | None = None,
) -> Alarm:
    alarm = Alarm(
        id=new_id(), site_id=site_id, fired_at=fired_at, source=source, kind=kind,
        details=details, status=WAITING, idempotency_key=idempotency_key,
        reference_session_id=reference_session_id, answer_session_id=None, answer=None,
        created_at=utcnow(), answered_at=None, unanswered_at=None, request_hash=request_hash,
    )
    db.add(alarm)
    db.flush()
    return alarm


def get(db: Session, site_id: str, alarm_id: str) -> Alarm | None:
    alarm = db.get(Alarm, alarm_id)
    return alarm if alarm is not None and alarm.site_id == site_id else None


def by_idempotency_key(db: Session, site_id: str, key: str) -> Alarm | None:
    return db.scalar(select(Alarm).where(Alarm.site_id == site_id, Alarm.idempotency_key == key))


def for_site(db: Session, site_id: str) -> list[Alarm]:
    return list(db.scalars(
        select(Alarm).where(Alarm.site_id == site_id).order_by(Alarm.fired_at, Alarm.id)
    ))


def answered_since(db: Session, site_id: str, since: datetime) -> list[Alarm]:
    """The site's answered alarms whose patrol started at or after ``since``, or whose
    patrol is gone (deleted: ``answer_session_id`` set to NULL), oldest first."""
    return list(db.scalars(
        select(Alarm).outerjoin(SessionRecord, SessionRecord.id == Alarm.answer_session_id)
        .where(Alarm.site_id == site_id, Alarm.status == ANSWERED,
               or_(Alarm.answer_session_id.is_(None), SessionRecord.started_at >= since))
        .order_by(Alarm.fired_at, Alarm.id)
    ))


def open_for_site(db: Session, site_id: str) -> list[Alarm]:
    """The site's alarms that a finished patrol would answer, oldest first."""
    return list(db.scalars(
        select(Alarm).where(Alarm.site_id == site_id, Alarm.status.in_(OPEN))
        .order_by(Alarm.fired_at, Alarm.id)
    ))


def overdue(db: Session, cutoff: datetime, limit: int = 100) -> list[Alarm]:
    """Waiting alarms of every site that fired, and were recorded, before ``cutoff``."""
    return list(db.scalars(
        select(Alarm)
        .where(Alarm.status == WAITING, Alarm.fired_at <= cutoff, Alarm.created_at <= cutoff)
        .order_by(Alarm.fired_at, Alarm.id).limit(limit)
    ))


def mark_unanswered(db: Session, alarm: Alarm, when: datetime) -> bool:
    """Waiting → unanswered, unless another process (or the answer) got there first:
    the conditional update is what makes ``alarm.unanswered`` go out once."""
    result = db.execute(
        update(Alarm).where(Alarm.id == alarm.id, Alarm.status == WAITING)
        .values(status=UNANSWERED, unanswered_at=when)
        .execution_options(synchronize_session=False)
    )
    if not result.rowcount:  # type: ignore[attr-defined]
        return False
    db.refresh(alarm)
    return True
