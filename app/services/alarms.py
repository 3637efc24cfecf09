"""Alarms (CONTRACT.md "Alarms"): "the alarm fired — what happened?".

An alarm is answered by the diff from its reference session (the last finished session
that started before ``fired_at``) to the first session that starts after ``fired_at`` and
finishes. Both are looked up again when answering, since a late upload may change them.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from app.db import alarms, results, sessions, sites
from app.db.ids import utcnow
from app.db.models import Alarm, Site
from app.domain.diff import diff
from app.domain.map_state import MapState
from app.notify.events import EventSettings
from app.services import events
from app.services.diffs import first_after, reference_before
from app.services.documents import alarm_doc, diff_doc


def record(
    db: Session, site: Site, *, fired_at: datetime, source: str | None, kind: str | None,
    details: dict[str, Any] | None, idempotency_key: str | None,
    notify: EventSettings | None = None,
) -> tuple[Alarm, bool]:
    """Store the alarm (or find the one with the same key) and emit ``patrol.requested``;
    answer it at once if its patrol is already in."""
    notify = notify or EventSettings()
    sites.serialise_writes(db, site.id)
    if idempotency_key:
        existing = alarms.by_idempotency_key(db, site.id, idempotency_key)
        if existing is not None:
            return existing, False
    reference = reference_before(db, site.id, fired_at)
    alarm = alarms.add(
        db, site_id=site.id, fired_at=fired_at, source=source, kind=kind, details=details,
        idempotency_key=idempotency_key,
        reference_session_id=reference.id if reference else None,
    )
    events.patrol_requested(db, notify, alarm, reference)
    answer_waiting(db, site.id, notify)
    return alarm, True


def answer_waiting(db: Session, site_id: str, notify: EventSettings | None = None) -> int:
    """Answer every waiting alarm of the site whose patrol has finished, and emit
    ``alarm.answered`` for each."""
    notify = notify or EventSettings()
    site = sites.get(db, site_id)
    if site is None:
        return 0
    answered = 0
    for alarm in alarms.for_site(db, site_id):
        if alarm.status != alarms.WAITING:
            continue
        patrol = first_after(db, site_id, alarm.fired_at)
        if patrol is None:
            continue
        reference = reference_before(db, site_id, alarm.fired_at)
        after = results.snapshot(db, patrol.id)
        if after is None:
            continue
        before = results.snapshot(db, reference.id) if reference else MapState.empty()
        before = before if before is not None else MapState.empty()
        d = diff(before, after, site.move_threshold)
        answer = diff_doc(site_id, reference or patrol, patrol, d)
        if reference is None:
            answer["from"] = None
        alarm.reference_session_id = reference.id if reference else None
        alarm.answer_session_id = patrol.id
        alarm.answer = answer
        alarm.status = alarms.ANSWERED
        alarm.answered_at = utcnow()
        events.alarm_answered(db, notify, alarm, reference, patrol)
        answered += 1
    db.flush()
    return answered


def document(db: Session, alarm: Alarm) -> dict[str, Any]:
    ref = sessions.get(db, alarm.site_id, alarm.reference_session_id or "")
    ans = sessions.get(db, alarm.site_id, alarm.answer_session_id or "")
    return alarm_doc(alarm, ref, ans)
