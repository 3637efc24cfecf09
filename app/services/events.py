"""The events the service emits, built from its documents and written to the outbox.

Each function runs inside the transaction of its cause (a processed session, a recorded
or answered alarm), so the event is committed exactly when the cause is.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.db import outbox
from app.db.models import Alarm, SessionRecord
from app.notify import events
from app.notify.events import EventSettings
from app.services import answers
from app.services.documents import alarm_doc, session_ref

CHANGE_TYPES = ("new", "missing", "moved")


def session_processed(db: Session, ctx: EventSettings, site_id: str, record: SessionRecord,
                      previous: SessionRecord | None, diff: dict[str, Any]) -> None:
    """``session.processed`` for every newly processed session, and ``changes.detected``
    when its diff against the previous session has new, missing or moved objects."""
    counts = diff["counts"]
    links = _session_links(ctx, site_id, record, previous)
    base = {
        "site": site_id, "session": session_ref(record),
        "previous_session": session_ref(previous) if previous else None,
        "counts": counts, "links": links,
    }
    outbox.emit(db, site_id, events.SESSION_PROCESSED, base, mqtt=ctx.mqtt)
    if previous is not None and any(counts.get(t, 0) for t in CHANGE_TYPES):
        # most surprising first, so that a payload cut to size keeps what matters
        changes = answers.ranked([c for c in diff["changes"] if c["type"] in CHANGE_TYPES],
                                 answers.belief(db, previous))
        outbox.emit(db, site_id, events.CHANGES_DETECTED, {**base, "changes": changes},
                    mqtt=ctx.mqtt)


def patrol_requested(db: Session, ctx: EventSettings, alarm: Alarm,
                     reference: SessionRecord | None) -> None:
    """An alarm was recorded: a robot integration may start a patrol."""
    outbox.emit(db, alarm.site_id, events.PATROL_REQUESTED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, None),
        "links": {"alarm": ctx.link(_alarm_path(alarm))},
    }, mqtt=ctx.mqtt)


def alarm_answered(db: Session, ctx: EventSettings, alarm: Alarm,
                   reference: SessionRecord | None, patrol: SessionRecord) -> None:
    outbox.emit(db, alarm.site_id, events.ALARM_ANSWERED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, patrol),
        "links": {"alarm": ctx.link(_alarm_path(alarm))},
    }, mqtt=ctx.mqtt)


def alarm_unanswered(db: Session, ctx: EventSettings, alarm: Alarm,
                     reference: SessionRecord | None) -> None:
    outbox.emit(db, alarm.site_id, events.ALARM_UNANSWERED, {
        "site": alarm.site_id, "alarm": alarm_doc(alarm, reference, None),
        "links": {"alarm": ctx.link(_alarm_path(alarm))},
    }, mqtt=ctx.mqtt)


def _alarm_path(alarm: Alarm) -> str:
    return f"/api/v1/sites/{alarm.site_id}/alarms/{alarm.id}"


def _session_links(ctx: EventSettings, site_id: str, record: SessionRecord,
                   previous: SessionRecord | None) -> dict[str, str]:
    site = f"/api/v1/sites/{site_id}"
    links = {"session": ctx.link(f"{site}/sessions/{record.id}")}
    if previous is not None:
        links["diff"] = ctx.link(f"{site}/diff?from={previous.id}&to={record.id}")
    return links
