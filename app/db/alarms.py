"""Alarms: recorded at once, answered when the first patrol after them is processed."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import Alarm

WAITING, ANSWERED = "waiting", "answered"


def add(
    db: Session, *, site_id: str, fired_at: datetime, source: str | None, kind: str | None,
    details: dict[str, Any] | None, idempotency_key: str | None,
    reference_session_id: str | None,
) -> Alarm:
    alarm = Alarm(
        id=new_id(), site_id=site_id, fired_at=fired_at, source=source, kind=kind,
        details=details, status=WAITING, idempotency_key=idempotency_key,
        reference_session_id=reference_session_id, answer_session_id=None, answer=None,
        created_at=utcnow(), answered_at=None, unanswered_at=None,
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
